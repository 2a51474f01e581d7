"""Where finetune meets the other stages' modules: simulator, goal banks, skeleton model files.

Kept in one place so the trainer and the evaluator's ``load_policy`` read
the env and the model files one way.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

GOAL_SURFACE_SEED = 0
"""Seed of the surface resampling of a goal (E(g) is encoded once per goal)."""


def init(device: str, sim_cfg) -> None:
    from softgpt_cli.sim.engine import init_taichi
    init_taichi(device, sim_cfg.deterministic, sim_cfg.threads)


def goals_path(task: str, goals: Path | None) -> Path:
    """The goal bank given, else the task's default file (datasets/targets or $SOFTGPT_TARGETS)."""
    from softgpt_cli.sim.targets import target_path
    return Path(goals) if goals is not None else target_path(task)


def make_env(task: str, sim_cfg, device: str, goals: Path | None = None, split: str = "train"):
    """The task's goal-conditioned env on ``split``'s goals of the bank (sim settings checked)."""
    from softgpt_cli.sim.goals import make_task_env
    return make_task_env(task, sim_cfg, device, goals=goals_path(task, goals), split=split)


def make_scenes(task: str, sim_cfg, device: str, goals: Path | None, split: str, B: int):
    """``B`` of the task's goal-conditioned envs in lockstep (sim.vec.Scenes) on ``split``'s goals."""
    from softgpt_cli.sim.vec import Scenes
    return Scenes(task, B, sim_cfg, device, goals=goals_path(task, goals), split=split)


def goal_points(goal, sim_cfg) -> np.ndarray:
    """Surface cloud (P, 3) of a goal's state, resampled like an observation."""
    from softgpt_cli.sim.surface import surface_points
    return surface_points(goal.particles, sim_cfg.surface_points, sim_cfg.alpha,
                          np.random.default_rng(GOAL_SURFACE_SEED))


def pose_fn(scenes):
    """The scenes' action -> next-pose mapping as a batched torch function (every scene's is the same)."""
    tool, scale = scenes.call("tool")[0], scenes.call("scale")[0]
    return tool.pose_fn(scale)


# ---------------------------------------------------------------- skeleton model files
def skeleton_record(model) -> dict:
    """What rebuilds a Point2Skeleton without its file: config and weights."""
    return {"config": model.config.to_dict(), "state": {k: v.cpu() for k, v in model.state_dict().items()}}


def skeleton_from_record(record: dict, device="cpu"):
    from softgpt_cli.skeleton.model import Point2Skeleton, SkeletonModelConfig
    model = Point2Skeleton(SkeletonModelConfig.from_dict(record["config"]))
    model.load_state_dict(record["state"])
    return model.to(device).eval()


def load_skeleton(path: Path, device="cpu"):
    """(model, record) of a skeleton model file written by the skeleton stage."""
    from softgpt_cli.skeleton.train import load_skeleton_model
    out = load_skeleton_model(path, device)
    model = out[0] if isinstance(out, tuple) else out
    return model.eval(), skeleton_record(model)
