"""Task targets: scripted tool programs, run in this simulator, and their target files.

A target is reachable by construction: it is the final state of a scripted
program (open-loop actions) run from the task's canonical initial shape. The
program doubles as a reference policy (:func:`scripted_policy`), which evaluation
runs on the same seeds as the learned policies.

Target files live in ``datasets/targets/{task}.h5`` (``SOFTGPT_TARGETS`` moves the
folder) and go through ``softgpt_cli.dataformat``; ``softgpt make-targets``
regenerates them.
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from softgpt_cli import world
from softgpt_cli.errors import UserError
from softgpt_cli.sim.config import SimConfig
from softgpt_cli.sim.target_files import load_target, target_path, targets_dir  # noqa: F401 (their home)

PROGRAM_VERSION = 1
"""Bump when a program changes, so old target files are known to be stale."""

# Actions at the default SimConfig scales (move 0.05, rotate 0.5 rad, gap 0.08 per action);
# :func:`scripted_actions` rescales them for other recipes.
_DOWN, _UP = -1.0, 1.0
PROGRAMS: dict[str, list[tuple[float, ...]]] = {
    # rolling pin [roll, yaw, vertical]: press down, rolling forward and back on the way.
    "rolling": [(0, 0, _DOWN), (0, 0, _DOWN), (1, 0, _DOWN), (-1, 0, _DOWN),
                (-1, 0, 0), (1, 0, 0), (1, 0, 0), (0, 0, _UP)],
    # knife [dx, dy, dz]: straight down through the centre to the floor, hold, lift.
    "cutting": [(0, _DOWN, 0)] * 5 + [(0, 0, 0), (0, _UP, 0), (0, _UP, 0)],
    # dual flats [translation, rotation, gap]: close on the pieces, let go, lift away.
    "gathering": [(0, 0, 0, 0, 0, 0, -1)] * 4 + [(0, 0, 0, 0, 0, 0, 1), (0, _UP, 0, 0, 0, 0, 0),
                                                  (0, _UP, 0, 0, 0, 0, 0)],
    # rolling ball [dx, dy, dz]: press down, trace a diamond around the centre, lift.
    "shaping": [(0, _DOWN, 0)] * 3 + [(1, 0, 0), (-1, 0, 1), (-1, 0, -1), (1, 0, -1), (0, _UP, 0)],
}


def _scales(tool: str, cfg: SimConfig) -> np.ndarray:
    return world.get_tool(tool).action_scale(cfg.move_scale, cfg.rotate_scale, cfg.gap_scale)


def scripted_actions(task: str, sim_cfg: SimConfig) -> list[np.ndarray]:
    """The task's program as actions for ``sim_cfg``'s action scales.

    The program's pose changes are kept: with smaller scales an action is split
    into several. The list may be shorter than the horizon (the rest is no-ops).
    """
    t = world.get_task(task)
    ref = _scales(t.tool, SimConfig())
    scale = _scales(t.tool, sim_cfg)
    out = []
    for a in PROGRAMS[t.name]:
        change = np.asarray(a, np.float64) * ref
        parts = max(1, math.ceil(float(np.max(np.abs(change / scale))) - 1e-9))
        out += [(change / scale / parts).astype(np.float32)] * parts
    if len(out) > sim_cfg.horizon:
        raise UserError(f"the {task} program needs {len(out)} actions but sim.horizon is {sim_cfg.horizon}; "
                        f"raise sim.horizon or the action scales (sim.move_scale, ...)")
    return out


class ScriptedPolicy:
    """The target program as a policy: ``act(obs, t)`` ignores ``obs`` (open loop)."""

    def __init__(self, task: str, sim_cfg: SimConfig):
        self.task = task
        self.actions = scripted_actions(task, sim_cfg)
        self.action_dim = world.get_tool(world.get_task(task).tool).action_dim

    def act(self, obs, t: int) -> np.ndarray:
        if t < len(self.actions):
            return self.actions[t].copy()
        return np.zeros(self.action_dim, np.float32)


def scripted_policy(task: str, sim_cfg: SimConfig) -> ScriptedPolicy:
    return ScriptedPolicy(task, sim_cfg)


def generation_config(sim_cfg: SimConfig) -> SimConfig:
    """The settings a target is made with: the recipe's, with the canonical (unrandomised) shape.

    On the CPU the result does not depend on the thread count, so the same settings
    and seed give the same file; on CUDA that needs sim.deterministic.
    """
    return dataclasses.replace(sim_cfg, randomize=False)


def run_program(task: str, sim_cfg: SimConfig, seed: int, device: str = "cpu") -> tuple[np.ndarray, list]:
    """Run the task's program for a whole episode; returns final particles and the frames."""
    from softgpt_cli.sim.env import DoughEnv

    t = world.get_task(task)
    cfg = dataclasses.replace(sim_cfg, yield_stress=t.yield_stress)
    env = DoughEnv(t.tool, t.shape, cfg, target="initial", device=device)
    policy = ScriptedPolicy(task, cfg)
    obs, info = env.reset(seed=seed)
    frames = [(env.particles(), env.pose())]
    for step in range(cfg.horizon):
        obs, _, terminated, truncated, info = env.step(policy.act(obs, step))
        if info["blowup"]:
            raise RuntimeError(f"the {task} program blew the simulation up at step {step}")
        frames.append((env.particles(), env.pose()))
    particles = env.particles()
    env.close()
    return particles, frames


def make_target_file(task: str, recipe, seed: int = 0, device: str = "cpu",
                     directory: Path | None = None, picture: bool = True) -> Path:
    """Run the program with ``recipe.sim`` and write the target file (and a PNG beside it)."""
    from softgpt_cli import dataformat as fmt
    from softgpt_cli.sim.metrics import mass_grid

    t = world.get_task(task)
    cfg = generation_config(recipe.sim)
    particles, frames = run_program(t.name, cfg, seed, device)
    program = {"version": PROGRAM_VERSION, "tool": t.tool, "shape": t.shape, "seed": seed,
               "actions": [a.tolist() for a in scripted_actions(t.name, cfg)],
               "sim": dataclasses.asdict(cfg)}
    path = target_path(t.name, directory)
    fmt.write_target(path, t.name, mass_grid(particles, cfg.grid), particles, program, recipe.to_json(), seed)
    if picture:
        from softgpt_cli.sim.render import render_sequence

        render_sequence(frames, t.tool, path.with_suffix(".png"), [f"{task} {i}" for i in range(len(frames))])
    return path
