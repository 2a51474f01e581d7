"""Task programs: scripted open-loop tool programs with parameters.

A goal is reachable by construction: it is the final state of the task's program,
with parameters drawn in PARAM_RANGES, run from an initial shape of the training
distribution (:mod:`softgpt_cli.sim.goals` makes and reads the goal banks). A
program doubles as a reference policy (:func:`scripted_policy`): with the goal's own
parameters it is the oracle, with DEFAULT_PARAMS the task's default program.
"""
from __future__ import annotations

import math

import numpy as np

from softgpt_cli import world
from softgpt_cli.errors import UserError
from softgpt_cli.sim.config import SimConfig

PROGRAM_VERSION = 2
"""Bump when a program changes, so old goal files are known to be stale (2: programs with parameters)."""

# Pose changes in action units at the default SimConfig scales (move 0.05, rotate 0.5 rad,
# gap 0.08 per unit); :func:`scripted_actions` rescales them for other recipes. Each program
# has parameters drawn from PARAM_RANGES for a goal bank; DEFAULT_PARAMS is the task's
# default program (the one made the single targets before goal banks).
_UP = 1.0
PARAM_RANGES: dict[str, dict[str, tuple[float, float]]] = {
    # rolling pin [roll, yaw, vertical]: press while rolling forward and back
    "rolling": {"depth": (0.6, 1.0), "roll": (0.4, 1.0), "yaw": (-0.6, 0.6)},
    # knife [dx, dy, dz]: move to the cut position on the way down, down to the floor, lift
    "cutting": {"depth": (0.75, 1.0), "x": (-0.6, 0.6), "z": (-0.6, 0.6)},
    # dual flats [translation, rotation, gap]: close on the pieces at a gather point, let go, lift
    "gathering": {"close": (0.6, 1.0), "x": (-0.6, 0.6), "z": (-0.6, 0.6), "yaw": (-0.5, 0.5)},
    # rolling ball [dx, dy, dz]: press at a point, trace a diamond of some radius, lift
    "shaping": {"depth": (0.5, 1.0), "radius": (0.4, 1.0), "x": (-0.4, 0.4), "z": (-0.4, 0.4)},
}
DEFAULT_PARAMS: dict[str, dict[str, float]] = {
    "rolling": {"depth": 1.0, "roll": 1.0, "yaw": 0.0},
    "cutting": {"depth": 1.0, "x": 0.0, "z": 0.0},
    "gathering": {"close": 1.0, "x": 0.0, "z": 0.0, "yaw": 0.0},
    "shaping": {"depth": 1.0, "radius": 1.0, "x": 0.0, "z": 0.0},
}


def program(task: str, params: dict[str, float] | None = None) -> list[tuple[float, ...]]:
    """The task's program (8 pose changes in action units at the default scales) for ``params``."""
    name = world.get_task(task).name
    p = {**DEFAULT_PARAMS[name], **(params or {})}
    if name == "rolling":
        d, L = -p["depth"], p["roll"]
        return [(0, p["yaw"], d), (0, 0, d), (L, 0, d), (-L, 0, d), (-L, 0, 0), (L, 0, 0), (L, 0, 0), (0, 0, _UP)]
    if name == "cutting":
        d = -p["depth"]
        return [(p["x"], d, p["z"])] + [(0, d, 0)] * 4 + [(0, 0, 0), (0, _UP, 0), (0, _UP, 0)]
    if name == "gathering":
        c = -p["close"]
        return [(p["x"], 0, p["z"], 0, p["yaw"], 0, c)] + [(0, 0, 0, 0, 0, 0, c)] * 3 + \
            [(0, 0, 0, 0, 0, 0, 1), (0, _UP, 0, 0, 0, 0, 0), (0, _UP, 0, 0, 0, 0, 0)]
    d, r = -p["depth"], p["radius"]
    return [(p["x"], d, p["z"]), (0, d, 0), (0, d, 0), (r, 0, 0), (-r, 0, r), (-r, 0, -r), (r, 0, -r), (0, _UP, 0)]


def draw_params(task: str, rng: np.random.Generator) -> dict[str, float]:
    """Program parameters drawn uniformly within the task's PARAM_RANGES."""
    return {k: float(rng.uniform(lo, hi)) for k, (lo, hi) in PARAM_RANGES[world.get_task(task).name].items()}


def _scales(tool: str, cfg: SimConfig) -> np.ndarray:
    return world.get_tool(tool).action_scale(cfg.move_scale, cfg.rotate_scale, cfg.gap_scale)


def scripted_actions(task: str, sim_cfg: SimConfig, params: dict | None = None) -> list[np.ndarray]:
    """The task's program (with ``params``, default: DEFAULT_PARAMS) as actions for ``sim_cfg``'s scales.

    The program's pose changes are kept: with smaller scales an action is split
    into several. The list may be shorter than the horizon (the rest is no-ops).
    """
    t = world.get_task(task)
    ref = _scales(t.tool, SimConfig())
    scale = _scales(t.tool, sim_cfg)
    out = []
    for a in program(t.name, params):
        change = np.asarray(a, np.float64) * ref
        parts = max(1, math.ceil(float(np.max(np.abs(change / scale))) - 1e-9))
        out += [(change / scale / parts).astype(np.float32)] * parts
    if len(out) > sim_cfg.horizon:
        raise UserError(f"the {task} program needs {len(out)} actions but sim.horizon is {sim_cfg.horizon}; "
                        f"raise sim.horizon or the action scales (sim.move_scale, ...)")
    return out


def program_table(task: str, sim_cfg: SimConfig, params: dict | None = None, rows: int | None = None) -> np.ndarray:
    """The task's program (:func:`scripted_actions`) as a (rows, A) table, no-ops after its end
    (rows: default ``sim_cfg.horizon``)."""
    acts = scripted_actions(task, sim_cfg, params)
    return padded(acts, sim_cfg.horizon if rows is None else rows, world.get_tool(world.get_task(task).tool).action_dim)


def padded(actions, rows: int, action_dim: int) -> np.ndarray:
    """A list of actions as a (rows, action_dim) float32 table: cut at ``rows``, no-ops after its end."""
    table = np.zeros((rows, action_dim), np.float32)
    acts = np.asarray(actions, np.float32).reshape(-1, action_dim)[:rows]
    table[:len(acts)] = acts
    return table


def perturbed_actions(actions: list[np.ndarray], rng: np.random.Generator, noise: float,
                      share: float = 1.0) -> list[np.ndarray]:
    """``actions`` (a program's) with Gaussian noise of standard deviation ``noise`` added, step by step
    and per dimension, on a ``share`` of the steps (each drawn independently), clipped to [-1, 1]: the
    actions of a goal no program makes (goals.source = "perturbed")."""
    out = []
    for a in actions:
        hit = rng.random() < share
        z = rng.normal(0.0, noise, a.shape)  # drawn either way: a step's noise does not depend on the others'
        out.append(np.clip(a + z * hit, -1, 1).astype(np.float32))
    return out


class ActionPolicy:
    """A fixed action sequence as an open-loop policy: ``act(obs, t)`` is row t, a no-op after the end."""

    def __init__(self, actions, action_dim: int):
        self.actions = [np.asarray(a, np.float32) for a in actions]
        self.action_dim = action_dim

    def act(self, obs, t: int) -> np.ndarray:
        if t < len(self.actions):
            return self.actions[t].copy()
        return np.zeros(self.action_dim, np.float32)


class ScriptedPolicy(ActionPolicy):
    """The target program as a policy: ``act(obs, t)`` ignores ``obs`` (open loop)."""

    def __init__(self, task: str, sim_cfg: SimConfig, params: dict | None = None):
        self.task = task
        super().__init__(scripted_actions(task, sim_cfg, params),
                         world.get_tool(world.get_task(task).tool).action_dim)


def scripted_policy(task: str, sim_cfg: SimConfig, params: dict | None = None) -> ScriptedPolicy:
    return ScriptedPolicy(task, sim_cfg, params)


