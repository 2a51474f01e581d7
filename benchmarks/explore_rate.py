#!/usr/bin/env python3
"""Contact samples per second of the data recipe's explorer, with and without overlapped updates.

    python benchmarks/explore_rate.py [--cell knife/cuboid] [--episodes 96] [--rounds 2]
        [--envs 2] [--recipe recipes/data.toml] [--set explore.updates_per_step=2 ...]

Runs ``--episodes`` explorer episodes of one Table 1 cell with the recipe's sim and explore
settings on ``--envs`` scenes, once with ``explore.overlap_updates`` true (a round's SAC updates
on a learner thread while the scenes run the next round) and once false (the updates between
rounds, the scene workers waiting), alternating the order over ``--rounds`` rounds and keeping
the best of each (this machine is shared). Both start from the same seeds; their policies
differ after the first round, so the steps they record differ a little, and the speed figure
is steps per second. Prints one JSON line with the load before and after.
"""
import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np


def one_run(recipe, tool: str, shape: str, episodes: int, envs: int) -> dict:
    from softgpt_cli import dataformat as fmt
    from softgpt_cli.explore.run import Job, explore

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        path = explore(Path(tmp) / "d.h5", [Job(tool, shape, 0, episodes)], recipe, 0, "cpu", envs=envs)
        wall = time.perf_counter() - t0
        with fmt.open_dataset(path) as ds:
            contact = [np.asarray(ds.read(r, ("contact",))["contact"], bool) for r in ds.episodes(tool, shape)]
    steps, hits = sum(len(c) for c in contact), int(sum(c.sum() for c in contact))
    return {"wall_s": round(wall, 1), "steps": steps, "contact": hits,
            "steps_per_s": round(steps / wall, 3), "contact_per_s": round(hits / wall, 3)}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cell", default="knife/cuboid")
    ap.add_argument("--episodes", type=int, default=96)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--envs", type=int, default=2)
    ap.add_argument("--recipe", default=str(Path(__file__).resolve().parents[1] / "recipes" / "data.toml"))
    ap.add_argument("--set", dest="sets", action="append", default=[], help="recipe override, repeatable")
    a = ap.parse_args()
    from softgpt_cli.common import Console
    from softgpt_cli.config import load_recipe

    Console.quiet = True
    tool, shape = a.cell.split("/")
    load = [round(os.getloadavg()[0], 2)]
    runs = {"overlap": [], "serial": []}
    for r in range(a.rounds):
        order = ("overlap", "serial") if r % 2 == 0 else ("serial", "overlap")
        for mode in order:
            recipe = load_recipe(a.recipe, [*a.sets, f"explore.overlap_updates={str(mode == 'overlap').lower()}"])
            runs[mode].append(one_run(recipe, tool, shape, a.episodes, a.envs))
    load.append(round(os.getloadavg()[0], 2))
    best = {m: max(v, key=lambda x: x["steps_per_s"]) for m, v in runs.items()}
    print(json.dumps({
        "benchmark": "explore_rate", "cell": a.cell, "episodes": a.episodes, "envs": a.envs, "rounds": a.rounds,
        "recipe": Path(a.recipe).name, "sets": a.sets,
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, load {load[0]} before, {load[1]} after",
        "best": best, "runs": runs,
        "speedup_steps_per_s": round(best["overlap"]["steps_per_s"] / best["serial"]["steps_per_s"], 3),
    }))


if __name__ == "__main__":
    main()
