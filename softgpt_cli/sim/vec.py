"""B scenes stepping together: ``make_vec_env(task_or_cell, B, sim)``, a gymnasium VectorEnv.

B > 1 runs a pool of one-thread worker processes (gymnasium's AsyncVectorEnv, started with
"spawn": a forked Taichi runtime is not safe), one scene each; B = 1 runs the scene in this
process on all cores. Why processes and not a batched engine with a scene axis: README.md.

Seeding is per scene, as for one environment: ``reset(seed=[s_0, ..., s_{B-1}])`` starts
scene i exactly as ``DoughEnv.reset(seed=s_i)`` would. On the CPU the engine's results do not
depend on the thread count, so the same seeds give the same data whatever B (tested).
"""
from __future__ import annotations

import dataclasses
import functools

from softgpt_cli import world
from softgpt_cli.sim.config import SimConfig


def _make_scene(task_or_cell, sim: SimConfig, device: str, threads: int):
    from softgpt_cli.sim.env import DoughEnv
    from softgpt_cli.sim.goals import make_task_env

    sim = dataclasses.replace(sim, threads=threads)
    if isinstance(task_or_cell, str):
        return make_task_env(task_or_cell, sim, device)
    tool, shape = task_or_cell
    return DoughEnv(tool, shape, sim, target="initial", device=device)


def make_vec_env(task_or_cell, B: int, sim: SimConfig = SimConfig(), device: str = "cpu"):
    """``B`` scenes of a task (its target) or of a (tool, shape) cell (target "initial")."""
    import gymnasium

    if isinstance(task_or_cell, str):
        world.get_task(task_or_cell)
    else:
        world.check_pair(*task_or_cell)
    if B < 1:
        from softgpt_cli.errors import UserError

        raise UserError(f"--envs must be >= 1, got {B}")
    if B == 1:
        return gymnasium.vector.SyncVectorEnv([functools.partial(_make_scene, task_or_cell, sim, device,
                                                                 sim.threads)])
    fns = [functools.partial(_make_scene, task_or_cell, sim, device, 1) for _ in range(B)]
    return gymnasium.vector.AsyncVectorEnv(fns, context="spawn", daemon=True)
