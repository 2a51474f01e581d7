"""Point2Skeleton visual model settings."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class SkeletonConfig:
    n_skeleton: int = 30
    """K: skeletal points per frame."""
    epochs: int = 6
    """Training epochs after the Chamfer pre-training phase."""
    pretrain_epochs: int = 2
    """Chamfer pre-training epochs."""
    batch_size: int = 32
    """Frames per minibatch."""
    lr: float = 1e-3
    """Adam learning rate."""
    valid_fraction: float = 0.2
    """Share of episodes held out for validation (seeded split)."""
