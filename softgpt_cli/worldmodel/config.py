"""SoftGPT pre-training settings (model sizes live in the model's own config)."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class PretrainConfig:
    RANGES = {  # valid values, checked when a recipe is loaded (not a field: no annotation)
        "hidden": "[1, 65536]", "layers": "[1, 1024]", "heads": "[1, 1024]", "window": "[2, 100000]",
        "steps": "[1, inf)", "batch_size": "[1, inf)", "lr": "(0, 1]", "weight_decay": "[0, 1]",
        "warmup": "[0, inf)", "grad_clip": "(0, inf)", "valid_every": "[1, inf)", "aux_weight": "[0, inf)",
        "node_weight": "[0, inf)", "rollout_horizon": "[1, 10000]", "valid_fraction": "[0, 1)",
        "checkpoint_every": "[1, inf)", "eval_episodes": "[1, inf)", "dropout": "[0, 1)",
        "threads": "[0, 1024]",
    }
    hidden: int = 32
    """Hidden size of the graph encoder and the transformer."""
    layers: int = 12
    """Transformer blocks."""
    heads: int = 4
    """Attention heads."""
    window: int = 16
    """L: frames per training window."""
    steps: int = 400
    """Optimiser steps."""
    batch_size: int = 32
    """Windows per minibatch."""
    lr: float = 3e-3
    """Peak AdamW learning rate."""
    weight_decay: float = 0.01
    """AdamW weight decay."""
    warmup: int = 40
    """Linear warm-up steps before cosine decay."""
    grad_clip: float = 1.0
    """Gradient norm clip."""
    valid_every: int = 100
    """Validate every this many steps."""
    aux_weight: float = 1.0
    """Weight of the skeleton-decoder loss that keeps embeddings from collapsing."""
    node_weight: float = 1.0
    """Weight of the node-matched term beside Chamfer in the decoder loss (0: Chamfer only)."""
    rollout_horizon: int = 4
    """H for the open-loop rollout metric."""
    valid_fraction: float = 0.2
    """Share of episodes held out (seeded split)."""
    checkpoint_every: int = 100
    """Write the resumable checkpoint every this many steps (and at the end)."""
    eval_episodes: int = 64
    """Held-out episodes (at most) for validation loss and rollout metrics."""
    dropout: float = 0.0
    """Dropout in the transformer blocks while training (SoftGPTConfig.dropout)."""
    keep_best: bool = True
    """Keep the weights of the validation with the lowest held-out 1-step latent error relative to
    persistence (contact steps) and end the run with them: the checkpoint's ``model`` and the
    reported metrics are those weights (``best_step`` says when). False: the last step's weights."""
    threads: int = 1
    """CPU threads for torch (0: torch's default, all cores). One thread is ~35% slower on an
    idle 2-core machine but 20x faster when other jobs share it (the model's ops are tiny)."""
