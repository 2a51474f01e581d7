"""Training the visual model, and its checkpoint: one dict, one save, one load.

The trainer (``SkeletonTrainer.update``: one Adam step, returns a flat dict of
scalars) is separate from the loop (:func:`fit`), which runs the Chamfer
pre-training epochs, then the Point2Skeleton epochs, checkpointing after each
epoch and resuming from that checkpoint. Each epoch's frame order is drawn from
``(seed, epoch)``, so a resumed run repeats the uninterrupted one exactly on the CPU.
"""
from __future__ import annotations

from dataclasses import asdict
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from softgpt_cli import __version__
from softgpt_cli.checkpoint import load_checkpoint
from softgpt_cli.checkpoint import rng_state, save_checkpoint, set_rng_state
from softgpt_cli.errors import UserError
from softgpt_cli.skeleton.config import SkeletonConfig
from softgpt_cli.skeleton.losses import pretrain_loss, skeleton_loss
from softgpt_cli.skeleton.model import Point2Skeleton, SkeletonModelConfig

CHECKPOINT_KIND = "softgpt-skeleton-model"


def build_model(n_points: int, cfg: SkeletonConfig, seed: int, device: str = "cpu") -> Point2Skeleton:
    """A freshly initialised model (seeded) with encoder sizes chosen for ``n_points``."""
    torch.manual_seed(seed)
    return Point2Skeleton(SkeletonModelConfig.for_points(n_points, cfg.n_skeleton)).to(device)


class SkeletonTrainer:
    """Owns the model's optimiser; ``update`` is one step of either phase."""

    def __init__(self, model: Point2Skeleton, cfg: SkeletonConfig):
        self.model, self.cfg = model, cfg
        self.opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)

    def update(self, points: torch.Tensor, pretrain: bool) -> dict[str, float]:
        """One Adam step on a (B, P, 3) batch; returns the loss terms."""
        self.model.train()
        skeleton, radius, _, _ = self.model(points)
        if pretrain:
            loss, info = pretrain_loss(points, skeleton)
        else:
            loss, info = skeleton_loss(points, skeleton, radius, self.cfg.w_point2sphere,
                                       self.cfg.w_radius, self.cfg.w_thickness, self.cfg.axis_samples)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        return info


def epoch_order(n: int, epoch: int, seed: int, epoch_frames: int) -> np.ndarray:
    """Frame indices of one epoch: a permutation of all ``n`` (epoch_frames 0), or
    ``epoch_frames`` of them (whole permutations first, then a partial one)."""
    rng = np.random.default_rng([seed, epoch])
    if epoch_frames <= 0:
        return rng.permutation(n)
    reps = -(-epoch_frames // n)
    return np.concatenate([rng.permutation(n) for _ in range(reps)])[:epoch_frames]


def fit(points: np.ndarray, cfg: SkeletonConfig, seed: int = 0, device: str = "cpu",
        checkpoint: Path | None = None, run_info: dict | None = None,
        on_epoch: Callable[[int, int, dict], None] | None = None):
    """Train on ``points`` (N, P, 3) float32 clouds in the dough's units.

    With ``checkpoint``, a checkpoint is written there after every epoch and a
    run that finds one made with the same ``run_info`` continues from it.
    Returns the trainer and the per-epoch history (flat dicts of scalars).
    """
    n, p, _ = points.shape
    if n == 0:
        raise UserError("no training frames: the input file has no point clouds in its training split")
    total = cfg.pretrain_epochs + cfg.epochs
    trainer = SkeletonTrainer(build_model(p, cfg, seed, device), cfg)
    run = {"skeleton": asdict(cfg), "seed": seed, "n_frames": n, **(run_info or {})}
    start, history = 0, []
    if checkpoint is not None and checkpoint.exists():
        ck = read_checkpoint(checkpoint, device)
        if ck["run_config"] == run:
            trainer.model.load_state_dict(ck["model"])
            trainer.opt.load_state_dict(ck["optimizer"])
            set_rng_state(ck["rng"])
            start, history = ck["epoch"], ck["history"]
    x = torch.from_numpy(np.ascontiguousarray(points, dtype=np.float32))
    for epoch in range(start, total):
        order = epoch_order(n, epoch, seed, cfg.epoch_frames)
        pretrain = epoch < cfg.pretrain_epochs
        infos = [trainer.update(x[order[i:i + cfg.batch_size]].to(device), pretrain)
                 for i in range(0, len(order), cfg.batch_size)]
        history.append({"epoch": epoch + 1, "phase": "pretrain" if pretrain else "skeleton",
                        **{k: float(np.mean([d[k] for d in infos])) for k in infos[0]}})
        if checkpoint is not None:
            save_checkpoint(checkpoint, checkpoint_dict(trainer, epoch + 1, run, history))
        if on_epoch is not None:
            on_epoch(epoch + 1, total, history[-1])
    return trainer, history


# ---------------------------------------------------------------- checkpoint
def checkpoint_dict(trainer: SkeletonTrainer, epoch: int, run_config: dict, history: list) -> dict:
    """The one checkpoint dict: model config, weights, optimiser, epoch, RNG, run config."""
    return {
        "kind": CHECKPOINT_KIND,
        "softgpt_version": __version__,
        "model_config": trainer.model.config.to_dict(),
        "model": trainer.model.state_dict(),
        "optimizer": trainer.opt.state_dict(),
        "epoch": epoch,
        "epochs_total": trainer.cfg.pretrain_epochs + trainer.cfg.epochs,
        "rng": rng_state(),
        "run_config": run_config,
        "dataset_sha256": run_config.get("dataset_sha256", ""),
        "history": history,
    }


def read_checkpoint(path: str | Path, device: str = "cpu") -> dict:
    """The skeleton model's checkpoint dict at ``path`` (checkpoint.load_checkpoint, its kind checked)."""
    return load_checkpoint(path, "SoftGPT skeleton model checkpoint", kind=CHECKPOINT_KIND, device=device)


def model_from_checkpoint(ck: dict, device: str = "cpu") -> Point2Skeleton:
    """Rebuild the model from a checkpoint dict's config and weights, in eval mode."""
    model = Point2Skeleton(SkeletonModelConfig.from_dict(ck["model_config"])).to(device)
    model.load_state_dict(ck["model"])
    return model.eval()


def load_skeleton_model(path: str | Path, device: str = "cpu") -> Point2Skeleton:
    """The trained visual model saved at ``path``, on ``device``, in eval mode.

    Use ``model.skeletonise(points)`` with (B, P, 3) clouds in the dough's units.
    """
    return model_from_checkpoint(read_checkpoint(path, device), device)


def skeleton_record(model: Point2Skeleton) -> dict:
    """What rebuilds a Point2Skeleton without its file (a policy carries it): config and weights."""
    return {"config": model.config.to_dict(), "state": {k: v.cpu() for k, v in model.state_dict().items()}}


def skeleton_from_record(record: dict, device="cpu") -> Point2Skeleton:
    """The model :func:`skeleton_record` describes, in eval mode."""
    model = Point2Skeleton(SkeletonModelConfig.from_dict(record["config"]))
    model.load_state_dict(record["state"])
    return model.to(device).eval()
