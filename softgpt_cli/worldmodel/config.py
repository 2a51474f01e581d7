"""SoftGPT's model config and its pre-training settings (which hold it as ``pretrain.model``)."""
from __future__ import annotations

from dataclasses import dataclass, field

from softgpt_cli.world import TOOLS


AUGMENTATIONS = ("none", "d4", "rotate")
"""Symmetries of the scene a training window may be moved by (``pretrain.augment``): "d4" the eight
that map the simulator's grid, floor and square tool workspace onto themselves exactly (rotations by
multiples of 90 degrees about the vertical axis through the workspace's centre, each with or without
the mirror x -> 1 - x); "rotate" any angle, with or without the mirror (the grid is then only
approximately symmetric, and a tool near a workspace corner may land outside the workspace)."""


def tool_features(n_tools: int) -> int:
    """Features per manipulator node: position, quaternion, gap, plate side, one-hot of ``n_tools``."""
    return 3 + 4 + 1 + 1 + n_tools


@dataclass(frozen=True)
class SoftGPTConfig:
    RANGES = {  # valid values, checked when a recipe is loaded (not a field: no annotation)
        "hidden": "[1, 65536]", "layers": "[1, 1024]", "heads": "[1, 1024]", "window": "[2, 100000]",
        "n_object_nodes": "[1, 100000]", "object_features": "[4, 4]", "tool_features": "[0, 100000]",
        "tool_nodes": "[0, 1024]", "pose_dim": "[0, 1024]", "n_tools": "[0, 1024]", "decoder_hidden": "[1, 65536]",
        "dropout": "[0, 1)",
    }
    hidden: int = 32
    """Hidden size of both graph layers, the latent state and the transformer (paper: 32)."""
    layers: int = 12
    """Transformer blocks (paper: 12)."""
    heads: int = 4
    """Attention heads (paper: 4)."""
    window: int = 16
    """Longest sequence of graphs the transformer sees (learned positions)."""
    n_object_nodes: int = 30
    """K: skeletal nodes per object subgraph (paper: 30)."""
    object_features: int = 4
    """Per object node: position (3) and radius (1)."""
    tool_features: int = 0
    """Per manipulator node: position, quaternion, gap, plate side, one-hot tool type (0: from n_tools)."""
    tool_nodes: int = 0
    """Manipulator node slots (dual flats: two plates; 0: the most any registered tool has)."""
    pose_dim: int = 0
    """Dmax of the poses the verbs take (zero-padded; 0: the longest registered pose)."""
    n_tools: int = 0
    """Tool types in the one-hot encoding (world.TOOL_INDEX order; 0: the registered tools)."""
    decoder_hidden: int = 32
    """Hidden width of the anti-collapse skeleton decoder (one small MLP shared by the nodes)."""
    dropout: float = 0.0
    """Dropout in the GPT-2 blocks (attention weights, both residual branches) while training."""
    residual_decoder: bool = True
    """Decode a predicted latent as the change from the real state it was predicted from: the real
    skeleton plus decoder(prediction) - decoder(E(s_t)), so a state that does not change decodes to
    itself exactly (no decoder floor). False: decoder(prediction) alone (checkpoints written before
    this field load with False)."""

    def __post_init__(self):
        # The tool-dependent sizes default to the registry at construction (a checkpoint stores them).
        resolved = {"n_tools": self.n_tools or len(TOOLS)}
        resolved["tool_features"] = self.tool_features or tool_features(resolved["n_tools"])
        resolved["tool_nodes"] = self.tool_nodes or max(t.n_nodes for t in TOOLS.values())
        resolved["pose_dim"] = self.pose_dim or max(t.pose_dim for t in TOOLS.values())
        for k, v in resolved.items():
            object.__setattr__(self, k, v)




@dataclass(frozen=True)
class PretrainConfig:
    RANGES = {  # valid values, checked when a recipe is loaded (not a field: no annotation)
        "steps": "[1, inf)", "batch_size": "[1, inf)", "lr": "(0, 1]", "weight_decay": "[0, 1]",
        "warmup": "[0, inf)", "grad_clip": "(0, inf)", "valid_every": "[1, inf)", "aux_weight": "[0, inf)",
        "node_weight": "[0, inf)", "rollout_horizon": "[1, 10000]", "valid_fraction": "(0, 1)",
        "test_fraction": "(0, 1)",
        "checkpoint_every": "[1, inf)", "eval_episodes": "[1, inf)",
        "threads": "[0, 1024]",
    }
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
    valid_fraction: float = 0.15
    """Share of episodes in the validation split (early stopping, the best step; seeded, by episode)."""
    test_fraction: float = 0.2
    """Share of episodes in the test split (the reported metrics only; the file's own seeded split)."""
    checkpoint_every: int = 100
    """Write the resumable checkpoint every this many steps (and at the end)."""
    eval_episodes: int = 64
    """Episodes (at most) of the validation and of the test split that are evaluated."""
    keep_best: bool = True
    """Keep the weights of the validation with the lowest held-out 1-step latent error relative to
    persistence (contact steps) and end the run with them: the checkpoint's ``model`` and the
    reported metrics are those weights (``best_step`` says when). False: the last step's weights."""
    augment: str = "none"
    """Symmetries each training window is moved by, drawn afresh per window: one of AUGMENTATIONS
    (above). Dough and tool move together, so the physics holds (the data augmentation the paper's
    discussion names; graph.scene_symmetry). Validation and test windows are never moved."""
    threads: int = 1
    """CPU threads for torch (0: torch's default, all cores). One thread is ~35% slower on an
    idle 2-core machine but 20x faster when other jobs share it (the model's ops are tiny)."""
    model: SoftGPTConfig = field(default_factory=SoftGPTConfig)
    """The model's sizes (pretrain.model.hidden, .layers, .heads, .window = L, the frames per
    training window, .dropout while training); n_object_nodes is taken from the graph data."""

    def __post_init__(self):
        from softgpt_cli.errors import UserError
        if self.augment not in AUGMENTATIONS:
            raise UserError(f"pretrain.augment must be one of {', '.join(AUGMENTATIONS)}, got {self.augment!r}")


@dataclass(frozen=True)
class GoalHeadConfig:
    RANGES = {"episodes": "[10, 1000000]", "cells": "[1, 1024]", "hidden": "[1, 65536]", "steps": "[1, 10000000]",
              "lr": "(0, 1]", "batch_size": "[1, 1000000]", "moments_weight": "[0, inf)",
              "noises": "[0, 2]"}
    episodes: int = 160
    """Episodes simulated per task for the head's data (``softgpt goal-head``): each from its own start,
    the task's program with its parameters drawn and Gaussian noise of one of ``noises`` on every step;
    every frame is a state. Split by episode: 70% training, 15% validation (the kept step), 15% test."""
    noises: tuple[float, ...] = (0.0, 0.3, 0.6, 1.0)
    """The action noise (sd, action units) of the episodes, in turn: the program's own states and states
    far from any program."""
    cells: int = 8
    """The mass views' resolution: each of the three views (sums along y, z and x of the metric's mass
    grid) is average-pooled to cells x cells."""
    hidden: int = 256
    """Width of the head's two hidden layers."""
    steps: int = 4000
    """Adam steps (the validation step with the lowest error is kept)."""
    lr: float = 1e-3
    """Adam's learning rate."""
    batch_size: int = 256
    """States per step."""
    moments_weight: float = 1.0
    """Weight of the moments (centroid and covariance) beside the views in the goal distance, each
    block the mean of its terms' squared differences in units of the terms' spread over the data."""
