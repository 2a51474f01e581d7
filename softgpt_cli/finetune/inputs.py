"""Where finetune meets the other stages' modules: simulator, targets, skeleton model files.

Kept in one place so the trainer and the evaluator's ``load_policy`` read
the env and the model files one way.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from softgpt_cli.errors import UserError

GOAL_SURFACE_SEED = 0
"""Seed of the surface resampling of the target (E(g) is encoded once per run)."""


def init(device: str, sim_cfg) -> None:
    from softgpt_cli.sim.engine import init_taichi
    init_taichi(device, sim_cfg.deterministic, sim_cfg.threads)


def make_env(task: str, sim_cfg, device: str):
    from softgpt_cli.sim.env import make_task_env
    return make_task_env(task, sim_cfg, device)


def goal_points(env, task: str, sim_cfg) -> np.ndarray:
    """Surface cloud (P, 3) of the task target, resampled like an observation."""
    from softgpt_cli.sim.surface import surface_points
    if env.target is None:  # the env knows its target once reset
        env.reset(seed=GOAL_SURFACE_SEED)
    particles = env.target.particles
    if particles is None:
        raise UserError(f"the {task} target holds no particles, so its goal cannot be encoded; "
                        f"remake it with softgpt make-targets")
    return surface_points(particles, sim_cfg.surface_points, sim_cfg.alpha, np.random.default_rng(GOAL_SURFACE_SEED))


def pose_fn(env):
    """The env's action -> next-pose mapping as a batched torch function."""
    return env.tool.pose_fn(env.scale)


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
