#!/usr/bin/env python3
"""Does the maximum-exploration agent explore? SAC against uniform random actions.

    python benchmarks/explore_vs_random.py [--episodes 24] [--last 8] [--cell knife/ball]

Both agents run the same episode seeds for the same number of steps; the figure
is the mean shape loss (10 density + 10 SDF) of each episode's final state
against its own initial state, over the last ``--last`` episodes (the trained
explorer's, and random's on the same seeds). Prints one JSON line.
"""
import argparse
import json
import platform
import tempfile
import time
from pathlib import Path

import numpy as np


def final_shape_losses(path, tool, shape, last):
    from softgpt_cli import dataformat as fmt
    with fmt.open_dataset(path) as ds:
        refs = ds.episodes(tool, shape)[-last:]
        return [10 * ds.episode_attrs(r)["final_density_loss"] + 10 * ds.episode_attrs(r)["final_sdf_loss"]
                for r in refs]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=24)
    ap.add_argument("--last", type=int, default=8)
    ap.add_argument("--cell", default="knife/ball")
    ap.add_argument("--set", dest="sets", action="append", default=[])
    a = ap.parse_args()
    from softgpt_cli.config import load_recipe
    from softgpt_cli.explore.run import Job, explore

    tool, shape = a.cell.split("/")
    out = {"benchmark": "explore_vs_random", "machine": f"{platform.machine()}, {__import__('os').cpu_count()} cores",
           "cell": a.cell, "episodes": a.episodes, "last": a.last}
    with tempfile.TemporaryDirectory() as tmp:
        for name, extra in (("sac", []), ("random", [f"explore.learning_starts={10**9}"])):
            recipe = load_recipe(None, a.sets + extra)
            t0 = time.perf_counter()
            path = explore(Path(tmp) / f"{name}.h5", [Job(tool, shape, 0, a.episodes)], recipe, 0, "cpu")
            losses = final_shape_losses(path, tool, shape, a.last)
            out[name] = {"mean_final_shape_loss": float(np.mean(losses)), "std": float(np.std(losses)),
                         "seconds": round(time.perf_counter() - t0, 1)}
    out["ratio_sac_to_random"] = out["sac"]["mean_final_shape_loss"] / max(out["random"]["mean_final_shape_loss"], 1e-12)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
