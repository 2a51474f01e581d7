"""Checkpoints: one dict per file, written atomically, shared by every stage.

A checkpoint dict holds the model config, weights, optimiser, step, run config,
RNG states and the sha256 of the data it came from (see datasets/FORMAT.md).
"""
from __future__ import annotations

import os
from pathlib import Path


def save_checkpoint(path: str | Path, ckpt: dict) -> Path:
    """torch.save to a temp file, then os.replace: a kill leaves the old checkpoint or the new."""
    import torch

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(ckpt, tmp)
    os.replace(tmp, path)
    return path
