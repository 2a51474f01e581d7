"""Goal-oriented SAC with thinking (paper section II-B); the SAC fields are ``rl.config.SACConfig``'s.

Defaults are sized for a 2-core CPU, where an episode is only ``sim.horizon`` = 8
agent steps; ``recipes/paper.toml`` restores the paper's 250 / 500-step schedule.
"""
from __future__ import annotations

from dataclasses import dataclass

from softgpt_cli.rl.config import SACConfig


@dataclass(frozen=True)
class FinetuneConfig(SACConfig):
    episodes: int = 10
    """Real training episodes."""
    variant: str = "full"
    """full | sac | s | sr (the paper's learning-efficiency figure)."""
    update_every: int = 8
    """Actor, critic and reward model update interval, in env steps (paper: 250)."""
    updates_per_interval: int = 8
    """Gradient steps at each update (one per env step since the last, as in SAC)."""
    softgpt_every: int = 16
    """SoftGPT update interval, in env steps (paper: 500)."""
    softgpt_updates: int = 8
    """SoftGPT gradient steps per SoftGPT update."""
    think_horizon: int = 3
    """H: imagined steps per thinking rollout."""
    lam: float = 0.5
    """lambda: weight of imagined value against the real Q, and its discount."""
    softgpt_lr: float = 3e-4
    """Adam learning rate of the world model while finetuning (sr from scratch, full fine-tuned)."""
    softgpt_batch_size: int = 16
    """Windows of real episodes per SoftGPT gradient step."""
    torch_threads: int = 1
    """CPU threads for torch while finetuning (0: torch's default); its networks are small,
    and more threads than free cores slow every update many times over."""
