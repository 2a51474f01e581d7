#!/usr/bin/env python3
"""Frames per second of B scenes on one device in one process (for scripts/gpu-check.sh).

Two figures: ``sim_frames_per_s``, B simulators stepped substep by substep in turn (on CUDA
the launches queue, so the scenes overlap on the card), and ``env_frames_per_s``, whole
frames (simulation, surface, metrics, reward) of B environments stepped one after another.

    python benchmarks/gpu_frames.py [--device cuda] [--scenes 64] [--preset paper] [--frames 2]

prints one JSON line.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--scenes", type=int, default=64)
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--frames", type=int, default=2, help="actions per scene")
    a = ap.parse_args()
    import numpy as np
    import taichi as ti

    from softgpt_cli.sim.config import SimConfig
    from softgpt_cli.sim.engine import MPMSimulator, init_taichi
    from softgpt_cli.sim.env import DoughEnv
    from softgpt_cli.sim.shapes import make_shape

    cfg = SimConfig.of_preset(a.preset)
    init_taichi(a.device)
    t0 = time.perf_counter()
    sims = []
    for i in range(a.scenes):
        s = MPMSimulator(cfg, "rolling-pin")
        x = make_shape("ball", cfg.n_particles, np.random.default_rng(i), True, floor_y=s.tool.floor_y)
        s.set_tool_pose(s.tool.initial_pose(x), np.array([0.0, -1.0, 0, 0, 0, 0]))
        s.reset(x)
        sims.append(s)
    for s in sims:
        s.substep()
    ti.sync()
    setup = time.perf_counter() - t0
    n_sub = a.frames * cfg.lqt_points * cfg.substeps
    t = time.perf_counter()
    for _ in range(n_sub):
        for s in sims:
            s.substep()
    ti.sync()
    sim_fps = a.scenes * a.frames / (time.perf_counter() - t)
    finite = all(np.isfinite(s.particles()).all() for s in sims)
    for s in sims:
        s.close()
    envs = [DoughEnv("rolling-pin", "ball", cfg, device=a.device) for _ in range(min(a.scenes, 8))]
    for i, e in enumerate(envs):
        e.reset(seed=i)
    t = time.perf_counter()
    for _ in range(a.frames):
        for e in envs:
            e.step(e.action_space.sample())
    env_fps = len(envs) * a.frames / (time.perf_counter() - t)
    print(json.dumps({"part": "taichi_frames", "device": a.device, "preset": a.preset, "scenes": a.scenes,
                      "particles": cfg.n_particles, "grid": cfg.grid,
                      "substeps_per_frame": cfg.lqt_points * cfg.substeps,
                      "sim_frames_per_s": round(sim_fps, 2), "env_frames_per_s": round(env_fps, 2),
                      "env_scenes": len(envs), "setup_s": round(setup, 1), "finite": finite,
                      "load": os.getloadavg()}))


if __name__ == "__main__":
    main()
