"""Maximum-exploration SAC settings."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class ExploreConfig:
    RANGES = {  # valid values, checked when a recipe is loaded (not a field: no annotation)
        "samples": "[0, inf)", "episodes": "[1, inf)", "scale": "(0, 1000]", "hidden": "[1, 65536]",
        "lr": "(0, 1]", "gamma": "[0, 1]", "tau": "(0, 1]", "batch_size": "[1, inf)",
        "buffer_size": "[1, inf)", "learning_starts": "[0, inf)", "updates_per_step": "[0, 1000]",
    }
    samples: int = 0
    """Stop a cell at this many contact samples (0: use episodes)."""
    episodes: int = 4
    """Episodes per cell when samples is 0."""
    keep_noncontact: bool = True
    """Keep steps without tool-dough contact in the file (they are counted separately)."""
    scale: float = 1.0
    """With --all: multiply Table 1's counts by this."""
    hidden: int = 256
    """Hidden width of actor and critics."""
    lr: float = 3e-4
    """Adam learning rate of actor and critics."""
    gamma: float = 0.9
    """Discount."""
    tau: float = 0.005
    """Target network Polyak factor."""
    batch_size: int = 64
    """SAC minibatch."""
    buffer_size: int = 100000
    """Replay buffer capacity (transitions)."""
    learning_starts: int = 16
    """Random actions before the first update."""
    updates_per_step: int = 4
    """Gradient steps per environment step (4: an explorer that learns within a few dozen episodes;
    benchmarks/explore_vs_random.py)."""
    record_particles: bool = False
    """Also store the full particle state of every frame."""
