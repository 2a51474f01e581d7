#!/usr/bin/env python3
"""Seconds per goal of ``softgpt solve`` at its defaults (issue #46's target: at most 2 minutes a goal on
this 2-core machine at the cpu preset).

Per task, ``softgpt solve`` on the first --goals test goals of a program bank of cpu-study-2's (96 training
goals, so ``solve.init = "auto"`` starts from the goal reader's program, as the results tables do), in a
fresh output folder (nothing kept from before), at cpu-study-2's recipe and the solver's defaults plus any
--set. The figure per task is the wall time of the whole command (the reader's fit, the search, the replay
and the references) over its goals, and the solver's own seconds per goal from its results.

    python benchmarks/solve_time.py [--banks runs/solve-banks96/seed0] [--goals 1] [--tasks rolling,...]
                                    [--set solve.polish=8 ...] [--out FILE]

makes any missing bank first (softgpt make-goals, not timed) and prints one JSON line: per task
{wall_s_per_goal, solver_s_per_goal, episodes_per_goal}, the settings, the load before and after.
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
sys.path.insert(0, str(REPO))

from benchmarks.jsonl import emit, stamp  # noqa: E402

RECIPE = REPO / "recipes" / "cpu-study-2.toml"
SOFTGPT = [sys.executable, "-m", "softgpt_cli"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--banks", type=Path, default=REPO / "runs" / "solve-banks96" / "seed0")
    ap.add_argument("--seed", type=int, default=0, help="the banks' seed (cpu-study-2's bank seed)")
    ap.add_argument("--goals", type=int, default=1, help="test goals per task")
    ap.add_argument("--tasks", default="rolling,cutting,gathering,shaping")
    ap.add_argument("--set", action="append", default=[], dest="sets", help="recipe key=value for solve")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()

    sets = sum((["--set", kv] for kv in ["finetune.prior=default", "finetune.goal_input=embedding", *args.sets]), [])
    line = {"bench": "solve_time", "goals": args.goals, "banks": str(args.banks), "sets": args.sets,
            "cpus": os.cpu_count(), "load_before": stamp()["load"], "tasks": {}}
    for task in args.tasks.split(","):
        bank = args.banks / f"{task}.h5"
        if not bank.is_file():
            subprocess.run([*SOFTGPT, "make-goals", "--task", task, "--recipe", str(RECIPE), "--seed", str(args.seed),
                            "--set", "goals.train=96", "--set", f"goals.test={max(args.goals, 8)}", "-o",
                            str(args.banks), "--quiet"], check=True, cwd=REPO)
        with tempfile.TemporaryDirectory() as out:
            t = time.perf_counter()
            subprocess.run([*SOFTGPT, "solve", "--task", task, "--goals", str(bank), "--recipe", str(RECIPE),
                            "--seed", str(args.seed), "--episodes", str(args.goals), "--quiet", *sets, "-o", out],
                           check=True, cwd=REPO)
            wall = time.perf_counter() - t
            solve = json.loads((Path(out) / f"{task}.json").read_text())["solve"]
        line["tasks"][task] = {"wall_s_per_goal": round(wall / args.goals, 1),
                               "solver_s_per_goal": solve["seconds_per_goal"],
                               "episodes_per_goal": solve["episodes_per_goal"], "init": solve["config"]["init"],
                               "spread": solve["config"]["spread"]}
    emit({**line, **stamp()}, args.out)


if __name__ == "__main__":
    main()
