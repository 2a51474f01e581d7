"""Goal-oriented SAC with thinking (paper section II-B)."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class FinetuneConfig:
    episodes: int = 10
    """Real training episodes."""
    variant: str = "full"
    """full | sac | s | sr (the paper's learning-efficiency figure)."""
    hidden: int = 256
    """Hidden width of actor, critics and reward model."""
    lr: float = 3e-4
    """Adam learning rate."""
    gamma: float = 0.9
    """Discount."""
    tau: float = 0.005
    """Target network Polyak factor."""
    batch_size: int = 64
    """Minibatch."""
    buffer_size: int = 100000
    """Replay capacity."""
    learning_starts: int = 16
    """Random actions before the first update."""
    update_every: int = 250
    """Actor, critic and reward model update interval, in env steps (paper: 250)."""
    updates_per_interval: int = 250
    """Gradient steps at each update (one per env step since the last, as in SAC)."""
    softgpt_every: int = 500
    """SoftGPT update interval, in env steps (paper: 500)."""
    softgpt_updates: int = 20
    """SoftGPT gradient steps per SoftGPT update."""
    think_horizon: int = 3
    """H: imagined steps per thinking rollout."""
    lam: float = 0.5
    """lambda: weight of imagined value against the real Q, and its discount."""
