"""Maximum-exploration SAC settings (the SAC fields themselves are ``rl.config.SACConfig``'s)."""
from __future__ import annotations

from dataclasses import dataclass

from softgpt_cli.rl.config import SACConfig


@dataclass(frozen=True)
class ExploreConfig(SACConfig):
    RANGES = {**SACConfig.RANGES,  # valid values, checked when a recipe is loaded (not a field)
              "samples": "[0, inf)", "episodes": "[1, inf)", "scale": "(0, 1000]", "updates_per_step": "[0, 1000]"}
    samples: int = 0
    """Stop a cell at this many contact samples (0: use episodes)."""
    episodes: int = 4
    """Episodes per cell when samples is 0."""
    keep_noncontact: bool = True
    """Keep steps without tool-dough contact in the file (they are counted separately)."""
    scale: float = 1.0
    """With --all: multiply Table 1's counts by this."""
    updates_per_step: int = 4
    """Gradient steps per environment step (4: an explorer that learns within a few dozen episodes;
    benchmarks/explore_vs_random.py)."""
    record_particles: bool = False
    """Also store the full particle state of every frame."""
