#!/usr/bin/env python3
"""Does the maximum-exploration agent explore? SAC against uniform random actions, over seeds.

    python benchmarks/explore_vs_random.py [--episodes 100] [--last 20] [--seeds 3]
        [--cell knife/ball] [--work DIR] [--set sim.n_particles=500 ...]

For each seed, both agents run the same episode seeds of one Table 1 cell with the
same recipe (random: the explorer with learning switched off, so the same start
pose and the same reward). Two figures per agent and seed:

- shape change: the mean shape loss (10 density + 10 SDF) of an episode's final state
  against its own initial state, over the last ``--last`` episodes;
- contact share: the share of *all* recorded steps (every episode) whose step touched
  the dough (what ``dataset info`` counts as samples);
- episode length: recorded steps per episode (an episode ends early once the tool has left
  the dough for ``explore.release_steps`` steps, so a longer one stayed in contact longer).

Prints one JSON line: per agent the mean and standard deviation over seeds of both,
the per-seed ratios of shape change (SAC / random) with their mean and spread, the
sizes, the wall time and the machine load.
"""
import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np


def episode_figures(path, tool, shape, last):
    """(final shape losses of the last ``last`` episodes, contact steps, all steps, episodes)."""
    from softgpt_cli import dataformat as fmt
    with fmt.open_dataset(path) as ds:
        refs = ds.episodes(tool, shape)
        losses = [10 * ds.episode_attrs(r)["final_density_loss"] + 10 * ds.episode_attrs(r)["final_sdf_loss"]
                  for r in refs[-last:]]
        contact = [np.asarray(ds.read(r, ("contact",))["contact"], bool) for r in refs]
    return losses, int(sum(c.sum() for c in contact)), int(sum(len(c) for c in contact)), len(refs)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=100, help="episodes per agent and seed")
    ap.add_argument("--last", type=int, default=20, help="episodes at the end whose shape change counts")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--cell", default="knife/ball")
    ap.add_argument("--set", dest="sets", action="append", default=[], help="recipe override, repeatable")
    ap.add_argument("--work", type=Path, help="keep the datasets here (a rerun resumes them)")
    a = ap.parse_args()
    from softgpt_cli.common import Console
    from softgpt_cli.config import load_recipe
    from softgpt_cli.explore.run import Job, explore

    Console.quiet = True
    tool, shape = a.cell.split("/")
    per = {"sac": [], "random": []}
    t_start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        if a.work is not None:
            a.work.mkdir(parents=True, exist_ok=True)
            tmp = a.work
        for seed in range(a.seeds):
            for name, extra in (("sac", []), ("random", [f"explore.learning_starts={10**9}"])):
                recipe = load_recipe(None, a.sets + extra)
                t0 = time.perf_counter()
                path = explore(Path(tmp) / f"{name}{seed}.h5", [Job(tool, shape, 0, a.episodes)], recipe, seed, "cpu")
                losses, n_contact, n_steps, n_eps = episode_figures(path, tool, shape, a.last)
                per[name].append({"shape_change": float(np.mean(losses)), "contact_share": n_contact / max(n_steps, 1),
                                  "episode_length": n_steps / max(n_eps, 1), "steps": n_steps,
                                  "seconds": round(time.perf_counter() - t0, 1)})
    out = {"benchmark": "explore_vs_random", "cell": a.cell, "episodes": a.episodes, "last": a.last,
           "seeds": a.seeds, "sets": a.sets,
           "machine": f"{platform.machine()}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}"}
    for name, rows in per.items():
        out[name] = {k: {"mean": float(np.mean([r[k] for r in rows])), "std": float(np.std([r[k] for r in rows]))}
                     for k in ("shape_change", "contact_share", "episode_length")}
        out[name]["per_seed"] = rows
    ratios = [s["shape_change"] / max(r["shape_change"], 1e-12) for s, r in zip(per["sac"], per["random"])]
    out["shape_change_ratio"] = {"per_seed": ratios, "mean": float(np.mean(ratios)), "std": float(np.std(ratios))}
    out["targets"] = {"shape_change_ratio": 1.5, "sac_contact_share": 0.7}
    out["wall_s"] = round(time.perf_counter() - t_start, 1)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
