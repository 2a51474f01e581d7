"""Point2Skeleton visual model settings (the encoder's sizes follow from P; see model.py)."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class SkeletonConfig:
    RANGES = {  # valid values, checked when a recipe is loaded (not a field: no annotation)
        "n_skeleton": "[2, 1024]", "epochs": "[0, inf)", "pretrain_epochs": "[0, inf)",
        "batch_size": "[1, inf)", "lr": "(0, 1]", "valid_fraction": "[0, 1)", "epoch_frames": "[0, inf)",
        "w_point2sphere": "[0, inf)", "w_radius": "[0, inf)", "batch_frames": "[1, inf)",
    }
    n_skeleton: int = 30
    """K: skeletal points per frame."""
    epochs: int = 3
    """Training epochs after the Chamfer pre-training phase (see README: on flattened
    dough, longer training with the paper's losses inflates the radii)."""
    pretrain_epochs: int = 1
    """Chamfer pre-training epochs."""
    batch_size: int = 16
    """Frames per minibatch."""
    lr: float = 1e-3
    """Adam learning rate."""
    valid_fraction: float = 0.2
    """Share of episodes held out for validation (seeded split)."""
    epoch_frames: int = 640
    """Frames per epoch, drawn afresh each epoch (seeded; with repeats when the file has
    fewer); 0 = one pass over all training frames. Consecutive frames are near-duplicates,
    so a capped epoch loses little and keeps training time independent of the file's size."""
    w_point2sphere: float = 0.3
    """Weight of the point-to-sphere loss (paper: 0.3)."""
    w_radius: float = 0.4
    """Weight of the radius regulariser -mean(r) (paper: 0.4)."""
    batch_frames: int = 16
    """Frames per inference batch when writing the graphs."""
