"""The settings every SAC agent has; explore's and finetune's configs extend them."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class SACConfig:
    RANGES = {  # valid values, checked when a recipe is loaded (not a field: no annotation)
        "hidden": "[1, 65536]", "lr": "(0, 1]", "gamma": "[0, 1]", "tau": "(0, 1]", "batch_size": "[1, inf)",
        "buffer_size": "[1, inf)", "learning_starts": "[0, inf)", "round_episodes": "[1, 100000]",
    }
    hidden: int = 256
    """Hidden width of actor and critics (and of finetune's reward model)."""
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
    round_episodes: int = 2
    """R: episodes collected per round, all acting with the policy as at the round's start, the
    round's updates run after it in episode order (rl/rounds.py). The data then does not depend on
    how many scenes run in parallel (--envs); R = 1 is the freshest policy, R >= --envs keeps every
    scene busy. The explorer overlaps a round's updates with the next round (explore.overlap_updates)."""
