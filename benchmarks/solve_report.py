"""The solver's results as markdown: per results folder (one per solver setting) and task, the solver's score
beside the references on the same goals, its cost in simulated episodes and seconds, and the load.

    .venv/bin/python benchmarks/solve_report.py docs/results/solve/perturbed [docs/results/solve/shapes ...]

Reads each ``SETTING/TASK.json`` (or ``SETTING/SHAPE_TASK.json``) that ``softgpt solve`` wrote. A folder of
bank seeds (``seedS/TASK.json``, scripts/solve-program.sh) gets a second table: per task, the mean over its seeds.
A folder of evaluate's or plan's results on imported shapes (``ROW/*.json``, scripts/solve-shapes.sh with
BESIDE=1) gets one table: per row (the planner, a policy) and shape, its mean over the episodes on that shape.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

REFS = ("oracle", "ceiling", "default", "random")
NAMES = {"program": "read program", "prior": "prior (each policy's action reader alone)"}


def how(cfg: dict) -> str:
    """A setting in words: the method and start, with a measured first spread and a polish where used."""
    words = f"{cfg['method']} from {cfg['init']}"
    if cfg.get("spread") == "measured":
        words += ", measured spread"
    if cfg.get("keep"):
        words += f", {cfg['keep']} elites kept"
    if cfg.get("polish"):
        words += f", {cfg['polish']} Adam steps after"
    return words


def rows(folder: Path) -> list[str]:
    out = ["| setting | goals | solver | " + " | ".join(REFS) + " | episodes per goal | s per goal | s per iteration "
           "| load |", "|---|---|---|" + "---|" * len(REFS) + "---|---|---|---|"]
    for f in sorted(folder.glob("*/*.json")):
        d = json.loads(f.read_text())
        res, s = d["results"], d["solve"]
        sol = res["solver"]["per_episode"]["norm_inc_iou"]
        per_it = np.mean([g["seconds_per_iteration"] for g in s["goals"].values()])
        refs = [f"{res[k]['mean']['norm_inc_iou']:.3f}" if k in res else "absent" for k in REFS]
        out.append(f"| {f.parent.name} ({how(s['config'])}) | {f.stem}: "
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


def beside(folder: Path) -> list[str]:
    """Per row (the sub-folder and file: the planner, each policy) and imported shape, the mean normalized
    incremental IoU of its episodes on that shape, and of the references that ran beside it."""
    table: dict[str, dict[str, list]] = {}
    for f in sorted(folder.glob("*/*.json")):
        d = json.loads(f.read_text())
        shapes = [g.split("(")[-1].rstrip(")").removesuffix(".obj") for g in d["goals"]]
        row = f.parent.name if f.parent.name == "planner" else f"{f.parent.name} {f.stem.rsplit('_', 1)[0]}"
        for actor, res in d["results"].items():
            name = row if actor in ("planner", "policy") else NAMES.get(actor, actor)
            for shape, x in zip(shapes, res["per_episode"]["norm_inc_iou"]):
                table.setdefault(name, {}).setdefault(shape, []).append(x)
    shapes = sorted({k for r in table.values() for k in r})
    out = ["| row | " + " | ".join(shapes) + " | episodes |", "|---|" + "---|" * (len(shapes) + 1)]
    for name, r in table.items():
        cells = [f"{np.mean(r[k]):.3f}" if k in r else "-" for k in shapes]
        out.append(f"| {name} | " + " | ".join(cells) + f" | {sum(len(v) for v in r.values())} |")
    return out


def main() -> None:
    for folder in map(Path, sys.argv[1:]):
        print(f"**{folder}**\n")
        if folder.name.endswith("-beside"):
            print("\n".join(beside(folder)) + "\n")
            continue
        print("\n".join(rows(folder)) + "\n")
        if any(folder.glob("seed*/*.json")):
            print("\n".join(by_task(folder)) + "\n")


if __name__ == "__main__":
    main()
