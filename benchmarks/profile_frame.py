#!/usr/bin/env python3
"""Where a recorded frame spends its time (issue #24): one scene at the cpu preset, in process.

A frame is one env step of task rolling (rolling pin on a ball, goal-bank target): the LQT
plan, ``lqt_points`` x ``substeps`` MPM substeps (timed per kernel: p2g, grid_op, g2p), the
tool pose updates between them, the particle read-back and blow-up check, the metrics against
the goal (tracker.measure: IoU, SDF and density losses) with the reward, and the surface
cloud (the observation). Each part is timed by wrapping its function, so the shares add up to
the frame minus Python glue. A second figure runs the same frames through ``make_vec_env``
with one worker process: the difference is the inter-process cost (actions in, observations
and infos out).

    python benchmarks/profile_frame.py [--frames 32] [--set KEY=VALUE ...]

prints one JSON line (ms per frame and per part, calls per frame, the load).
"""
from __future__ import annotations

import argparse
import collections
import json
import os
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=32)
    ap.add_argument("--set", dest="sets", action="append", default=[])
    a = ap.parse_args()
    import numpy as np

    from softgpt_cli.config import load_recipe
    from softgpt_cli.sim import env as env_mod, lqt
    from softgpt_cli.sim.engine import MPMSimulator, init_taichi
    from softgpt_cli.sim.goals import make_task_env
    from softgpt_cli.sim.metrics import Tracker

    recipe = load_recipe(None, a.sets)
    init_taichi("cpu", recipe.sim.deterministic, recipe.sim.threads)
    import tempfile
    from dataclasses import replace

    from softgpt_cli.sim.banks import make_bank
    from softgpt_cli.sim.config import GoalConfig
    tmp = tempfile.mkdtemp()
    os.environ["SOFTGPT_GOALS"] = tmp  # a small goal bank at these settings, for this run only
    make_bank(Path(tmp) / "rolling.h5", "rolling", replace(recipe, goals=GoalConfig(2, 1)), picture=False)
    spent, calls = collections.defaultdict(float), collections.Counter()

    def timed(owner, name, label=None):
        fn = getattr(owner, name)

        def wrapper(*args, **kw):
            t0 = time.perf_counter()
            try:
                return fn(*args, **kw)
            finally:
                spent[label or name] += time.perf_counter() - t0
                calls[label or name] += 1
        setattr(owner, name, wrapper)

    timed(MPMSimulator, "set_tool_pose", "tool_pose")
    timed(MPMSimulator, "particles", "read_back")
    timed(MPMSimulator, "velocities", "read_back")
    timed(lqt, "plan", "lqt")
    timed(Tracker, "measure", "metrics")
    timed(env_mod.DoughEnv, "_obs", "surface")
    timed(env_mod.DoughEnv, "step_pose", "frame")

    rng = np.random.default_rng(0)
    env = make_task_env("rolling", recipe.sim)
    env.reset(seed=0)
    engine = env.sim.engine  # Taichi kernels are wrapped on the instance (its class's are descriptors)
    for name in ("p2g", "grid_op", "g2p"):
        timed(engine, name, f"kernel/{name}")
    for _ in range(2):  # compile the kernels
        env.step(rng.uniform(-1, 1, env.action_space.shape))
    spent.clear(), calls.clear()
    frames, t0 = 0, time.perf_counter()
    while frames < a.frames:
        _, _, term, trunc, _ = env.step(rng.uniform(-1, 1, env.action_space.shape))
        frames += 1
        if term or trunc:
            env.reset(seed=frames)
    wall = time.perf_counter() - t0
    env.close()
    n = calls["frame"]
    substeps = calls["kernel/p2g"] / n
    parts = {k: round(1000 * v / n, 2) for k, v in sorted(spent.items(), key=lambda kv: -kv[1])}
    kernels_ms = sum(v for k, v in parts.items() if k.startswith("kernel/"))
    ipc = vec_frame_ms(recipe, a.frames)
    print(json.dumps({
        "benchmark": "profile_frame", "preset": recipe.sim.preset, "n_particles": recipe.sim.n_particles,
        "grid": recipe.sim.grid, "substeps_per_frame": substeps, "frames": n,
        "frame_ms": round(1000 * wall / frames, 2), "frames_per_s": round(frames / wall, 2),
        "ms_per_frame": parts, "kernels_share": round(kernels_ms / parts["frame"], 3),
        "us_per_substep": {k.split("/")[1]: round(1000 * v / substeps, 1) for k, v in parts.items()
                           if k.startswith("kernel/")},
        "vec_env_1_worker_frame_ms": round(ipc, 2), "ipc_ms": round(ipc - 1000 * wall / frames, 2),
        "load_1min": round(os.getloadavg()[0], 2), "cpus": os.cpu_count(),
        "date": time.strftime("%Y-%m-%d"),
    }))


def vec_frame_ms(recipe, frames: int) -> float:
    """ms per frame of the same task through make_vec_env with one worker (best of the steady frames)."""
    import numpy as np

    from softgpt_cli.sim.vec import make_vec_env
    vec = make_vec_env("rolling", 1, recipe.sim, "cpu")
    try:
        rng = np.random.default_rng(0)
        vec.reset(seed=0)
        for _ in range(2):
            vec.step(rng.uniform(-1, 1, (1, *vec.single_action_space.shape)).astype(np.float32))
        t0 = time.perf_counter()
        for i in range(frames):
            _, _, term, trunc, _ = vec.step(rng.uniform(-1, 1, (1, *vec.single_action_space.shape))
                                            .astype(np.float32))
            if term[0] or trunc[0]:  # no autoreset: start the next episode, as Scenes does
                vec.reset(seed=i + 1)
        return 1000 * (time.perf_counter() - t0) / frames
    finally:
        vec.close()


if __name__ == "__main__":
    main()
