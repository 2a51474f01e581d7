#!/usr/bin/env python3
"""Recorded frames per second: today's default settings against the new default, B scenes.

A frame is everything one agent action costs: the MPM substeps, the surface cloud, the
metrics and the reward, with episode resets (and the new default's settling) counted in.
Task rolling (rolling pin on a ball, its target), random actions, sim.horizon actions
per episode. Configurations, each in a fresh process, in alternating rounds, best of each:

    today       the code at --today (default: the commit before the resolution-consistent
                presets) with its defaults: 64^3, 3000 particles, 10 x 19 substeps of 1e-4 s
    new B=1     this tree's default (cpu preset), one scene on all cores
    new B=2, 4  make_vec_env: B one-thread worker processes

    python benchmarks/env_throughput.py [--rounds 2] [--episodes 2] [--today REV]

prints one JSON line (frames_per_s per configuration, speedup = best new / today, the load).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TODAY = "b729077"
"""The last commit with the old defaults (64^3 grid, 3000 particles, dt 1e-4 x 19 substeps)."""

WORKER = r"""
import json, sys, time
import numpy as np
B, episodes, new = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3] == "new"
from softgpt_cli.sim.config import SimConfig
sim = SimConfig()
if new:
    from softgpt_cli.sim.vec import make_vec_env
    env = make_vec_env("rolling", B, sim)
    step = lambda a: env.step(a)
    reset = lambda s: env.reset(seed=[s * B + i for i in range(B)])
    adim = env.single_action_space.shape[0]
else:
    from softgpt_cli.sim.env import make_task_env  # where today's revision keeps it
    env = make_task_env("rolling", sim)
    step = lambda a: env.step(a[0])
    reset = lambda s: env.reset(seed=s)
    adim = env.action_space.shape[0]
rng = np.random.default_rng(0)
def episode(s):
    reset(s)
    for _ in range(sim.horizon):
        step(rng.uniform(-1, 1, (B, adim)).astype(np.float32))
episode(1000)  # compile and warm up
t = time.perf_counter()
for e in range(episodes):
    episode(e)
dt = time.perf_counter() - t
print(json.dumps({"frames": episodes * B * sim.horizon, "seconds": dt, "grid": sim.grid,
                  "particles": sim.n_particles,
                  "substeps_per_frame": sim.lqt_points * sim.substeps}))
env.close()
"""


def run(src: Path, B: int, episodes: int, new: bool, targets: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(src), ENABLE_TAICHI_HEADER_PRINT="0", TI_LOG_LEVEL="error")
    if new:
        env["SOFTGPT_GOALS"] = str(targets)
    out = subprocess.run([sys.executable, "-c", WORKER, str(B), str(episodes), "new" if new else "today"],
                         env=env, capture_output=True, text=True, cwd=src)
    if out.returncode:
        sys.exit(out.stderr[-3000:])
    r = json.loads(out.stdout.strip().splitlines()[-1])
    r["frames_per_s"] = r["frames"] / r["seconds"]
    return r


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--episodes", type=int, default=2, help="timed episodes per scene per measurement")
    ap.add_argument("--today", default=TODAY, help="git revision of today's code")
    ap.add_argument("--envs", default="1,2,4", help="B values of the new default")
    a = ap.parse_args()
    sys.path.insert(0, str(REPO))
    from softgpt_cli.sim.config import SimConfig, particles_per_cell

    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        old = Path(tmp) / "today"
        old.mkdir()
        tar = subprocess.run(["git", "-C", str(REPO), "archive", a.today], check=True, capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(old)], input=tar, check=True)
        targets = Path(tmp) / "targets"  # a small rolling goal bank at the new default (none is committed)
        from dataclasses import replace
        from softgpt_cli.config import load_recipe
        from softgpt_cli.console import Console
        from softgpt_cli.sim.banks import make_bank
        from softgpt_cli.sim.config import GoalConfig
        Console.quiet = True
        recipe = load_recipe(None, [])
        make_bank(targets / "rolling.h5", "rolling", replace(recipe, goals=GoalConfig(2, 1)), picture=False)
        configs = [("today_B1", old, 1, False)] + [(f"new_B{b}", REPO, int(b), True) for b in a.envs.split(",")]
        rounds: dict[str, list] = {name: [] for name, *_ in configs}
        info = {}
        for r in range(a.rounds):
            for name, src, B, new in configs:
                res = run(src, B, a.episodes, new, targets)
                rounds[name].append(round(res["frames_per_s"], 3))
                info[name] = {k: res[k] for k in ("grid", "particles", "substeps_per_frame")}
                print(f"round {r + 1} {name}: {res['frames_per_s']:.2f} frames/s", file=sys.stderr, flush=True)
    best = {k: max(v) for k, v in rounds.items()}
    new_best = max(v for k, v in best.items() if k != "today_B1")
    today_ppc = 3000 / (4 / 3 * 3.14159265 * 0.1 ** 3 * 64 ** 3)
    print(json.dumps({
        "task": "rolling", "frames_per_s": best, "rounds": rounds, "sizes": info,
        "ball_particles_per_cell": {"today": round(today_ppc, 2),
                                    "new": round(particles_per_cell(SimConfig(), "ball"), 2)},
        "speedup_best_new_over_today": round(new_best / best["today_B1"], 2),
        "speedup_new_B1_over_today": round(best["new_B1"] / best["today_B1"], 2) if "new_B1" in best else None,
        "cores": os.cpu_count(), "load_before": load0, "load_after": os.getloadavg(),
        "today_rev": a.today, "when_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }))


if __name__ == "__main__":
    main()
