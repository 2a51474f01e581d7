#!/usr/bin/env python3
"""Seconds per forward + backward of one episode through the differentiable twin (sim/diff.py).

Scene: the cpu preset (32^3 grid, 1,500 particles, 8 actions x 10 LQT points x 8 substeps =
640 substeps), a settled ball (DoughEnv reset), the knife pressing down, loss toward a goal
(diff_loss.GoalLoss, the score's 10 density + 10 SDF + contact). The first episode includes
Taichi's compile (offline-cached on disk afterwards); the figure is the best of --rounds after it.

    python benchmarks/grad_step.py [--tool knife] [--rounds 3] [--f32] [--out FILE]

prints one JSON line: s_per_episode (forward + backward), forward_s, compile_s, fields_mb (the
twin's fields: every substep's state and gradient), peak_rss_mb, load.
"""
from __future__ import annotations

import argparse
import resource
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from benchmarks.jsonl import emit, stamp  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tool", default="knife")
    ap.add_argument("--shape", default="ball")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--f32", action="store_true", help="float32 twin (default float64)")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()

    import numpy as np
    import taichi as ti
    import torch
    from softgpt_cli.sim import diff
    from softgpt_cli.sim.config import SimConfig
    from softgpt_cli.sim.diff_loss import GoalLoss
    from softgpt_cli.sim.env import DoughEnv
    from softgpt_cli.sim.metrics import Target

    cfg = SimConfig.of_preset("cpu")
    env = DoughEnv(args.tool, args.shape, cfg)
    env.reset(seed=0)
    start = diff.start_of(env)
    goal = Target.from_particles(start.x * np.array([1.2, 0.6, 1.2], np.float32)
                                 + np.array([-0.1, 0.0, -0.1], np.float32), cfg.grid)
    loss = GoalLoss(goal, env.tool)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-0.5, 0.5, (cfg.horizon, env.tool.action_dim))
    t = time.perf_counter()
    sim = diff.make_twin(cfg, args.tool, dtype=ti.f32 if args.f32 else ti.f64)
    diff.loss_and_grad(sim, start, actions, loss)
    compile_s = time.perf_counter() - t
    best, best_fwd = float("inf"), float("inf")
    for _ in range(args.rounds):
        t = time.perf_counter()
        with torch.no_grad():
            diff.episode(sim, start, torch.as_tensor(actions))
        best_fwd = min(best_fwd, time.perf_counter() - t)
        t = time.perf_counter()
        value, grad = diff.loss_and_grad(sim, start, actions, loss)
        best = min(best, time.perf_counter() - t)
    emit({"benchmark": "grad_step", "tool": args.tool, "particles": cfg.n_particles, "grid": cfg.grid,
          "substeps": sim.S, "dtype": "f32" if args.f32 else "f64", "s_per_episode": round(best, 3),
          "forward_s": round(best_fwd, 3), "compile_s": round(compile_s - best, 1),
          "fields_mb": round(sim.nbytes() / 2 ** 20, 1),
          "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
          "loss": round(value, 4), "grad_norm": round(float(np.linalg.norm(grad)), 4),
          "threads": ti.lang.impl.current_cfg().cpu_max_num_threads, **stamp()}, args.out)


if __name__ == "__main__":
    main()
