#!/usr/bin/env python3
"""Recorded frames per second of ``softgpt explore``, and where the time goes.

    python benchmarks/explore_throughput.py [--sizes default,paper] [--episodes 2]

Prints one JSON line. For each size it runs a warm-up episode (Taichi compiles),
then explores ``--episodes`` knife/ball episodes and splits the wall time into
simulation (the MPM substeps), surface extraction (alpha shape + resampling),
metrics, learning (SAC updates), writing (the episode parts) and the rest.
Target: everything outside simulation costs at most 25% of simulation time.
"""
import argparse
import json
import platform
import tempfile
import time
from collections import defaultdict
from pathlib import Path

TIMES = defaultdict(float)


def timed(owner, name, key):
    fn = getattr(owner, name)

    def wrapper(*a, **kw):
        t = time.perf_counter()
        try:
            return fn(*a, **kw)
        finally:
            TIMES[key] += time.perf_counter() - t

    setattr(owner, name, wrapper)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="default,paper")
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--paper-horizon", type=int, default=2, help="frames per episode at paper size")
    a = ap.parse_args()

    from softgpt_cli import dataformat as fmt
    from softgpt_cli.config import load_recipe
    from softgpt_cli.rl import sac
    from softgpt_cli.explore.run import Job, explore
    from softgpt_cli.sim import engine, env as env_mod, metrics

    timed(engine.MPMSimulator, "step_to", "simulation")
    timed(env_mod, "surface_points", "surface")
    timed(metrics.Tracker, "measure", "metrics")
    timed(sac.SAC, "update", "learning")
    timed(fmt.DatasetWriter, "write_episode", "writing")

    sizes = {"default": [], "paper": ["sim.preset=paper", "sim.lqt_points=50",
                                      f"sim.horizon={a.paper_horizon}", "sim.surface_points=1024"]}
    out = {"benchmark": "explore_throughput", "machine": f"{platform.machine()}, {__import__('os').cpu_count()} cores"}
    for size in a.sizes.split(","):
        # learning from the second step, so SAC's updates are part of the measured time
        recipe = load_recipe(None, sizes[size] + ["explore.learning_starts=2"])
        with tempfile.TemporaryDirectory() as tmp:
            explore(Path(tmp) / "warm.h5", [Job("knife", "ball", 0, 1)], recipe, 0, "cpu")
            TIMES.clear()
            t0 = time.perf_counter()
            path = explore(Path(tmp) / "d.h5", [Job("knife", "ball", 0, a.episodes)], recipe, 1, "cpu")
            wall = time.perf_counter() - t0
            with fmt.open_dataset(path) as ds:
                frames = ds.composition()[("knife", "ball")]["steps"]
        sim = TIMES["simulation"]
        outside = wall - sim
        out[size] = {
            "particles": recipe.sim.n_particles, "lqt_points": recipe.sim.lqt_points,
            "substeps_per_frame": recipe.sim.lqt_points * recipe.sim.substeps,
            "frames": frames, "frames_per_s": round(frames / wall, 3),
            "seconds": {k: round(v, 3) for k, v in {**TIMES, "wall": wall}.items()},
            "outside_simulation_share_of_sim": round(outside / sim, 3),
            "recording_and_writing_share_of_sim": round((TIMES["surface"] + TIMES["writing"]) / sim, 3),
        }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
