"""The solver's results as markdown: per results folder (one per solver setting) and task, the solver's score
beside the references on the same goals, its cost in simulated episodes and seconds, and the load.

    .venv/bin/python benchmarks/solve_report.py docs/results/solve/perturbed [docs/results/solve/shapes ...]

Reads each ``SETTING/TASK.json`` (or ``SETTING/SHAPE_TASK.json``) that ``softgpt solve`` wrote. A folder of
bank seeds (``seedS/TASK.json``, scripts/solve-program.sh) gets a second table: per task, the mean over its seeds.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

REFS = ("oracle", "ceiling", "default", "random")


def rows(folder: Path) -> list[str]:
    out = ["| setting | goals | solver | " + " | ".join(REFS) + " | episodes per goal | s per goal | s per iteration "
           "| load |", "|---|---|---|" + "---|" * len(REFS) + "---|---|---|---|"]
    for f in sorted(folder.glob("*/*.json")):
        d = json.loads(f.read_text())
        res, s = d["results"], d["solve"]
        sol = res["solver"]["per_episode"]["norm_inc_iou"]
        per_it = np.mean([g["seconds_per_iteration"] for g in s["goals"].values()])
        refs = [f"{res[k]['mean']['norm_inc_iou']:.3f}" if k in res else "absent" for k in REFS]
        out.append(f"| {f.parent.name} ({s['config']['method']} from {s['config']['init']}) | {f.stem}: "
                   f"{len(sol)} | **{np.mean(sol):.3f}** ({', '.join(f'{x:.2f}' for x in sol)}) | "
                   + " | ".join(refs) + f" | {s['episodes_per_goal']} | {s['seconds_per_goal']:.0f} | {per_it:.2f} | "
                   f"{s['load'][0]:.1f} |")
    return out


def by_task(folder: Path) -> list[str]:
    """Per task of a folder of bank seeds: the solver's mean over the seeds (each seed's mean in brackets) beside
    the references' means, and the goals it is over."""
    found = {}
    for f in sorted(folder.glob("seed*/*.json")):
        found.setdefault(f.stem, []).append((f.parent.name, json.loads(f.read_text())["results"]))
    out = ["| task | bank seeds | goals | solver | " + " | ".join(REFS) + " |",
           "|---|---|---|---|" + "---|" * len(REFS)]
    for task, runs in sorted(found.items()):
        per = [np.mean(r["solver"]["per_episode"]["norm_inc_iou"]) for _, r in runs]
        refs = [f"{np.mean([r[k]['mean']['norm_inc_iou'] for _, r in runs]):.3f}" if all(k in r for _, r in runs)
                else "absent" for k in REFS]
        goals = sum(len(r["solver"]["per_episode"]["norm_inc_iou"]) for _, r in runs)
        seeds = ", ".join(s.removeprefix("seed") for s, _ in runs)
        out.append(f"| {task} | {seeds} | {goals} | **{np.mean(per):.3f}** ({', '.join(f'{x:.3f}' for x in per)}) | "
                   + " | ".join(refs) + " |")
    return out


def main() -> None:
    for folder in map(Path, sys.argv[1:]):
        print(f"**{folder}**\n")
        print("\n".join(rows(folder)) + "\n")
        if any(folder.glob("seed*/*.json")):
            print("\n".join(by_task(folder)) + "\n")


if __name__ == "__main__":
    main()
