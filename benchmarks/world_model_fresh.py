"""Does the world model hold on data from explorers it never saw? (issue #36)

Measures SoftGPT models (``--model LABEL=PATH``, repeatable; ``shipped`` for models/) against
persistence on each data file (``--data``, repeatable: interaction files of explorers started anew
with other seeds, or the data run's own graph file with ``--split test``) with ``softgpt evaluate
--world-model``'s own code (evaluate/world_model.py): per Table 1 cell, overall, and per quarter of
each cell's episodes in recorded order (an explorer that has just begun against one that has
learned). One JSON line per (model, file): its gains, the file's explore seeds and contact samples
per cell, the machine's load. A (model, file contents, split) already in --out is skipped.

    .venv/bin/python benchmarks/world_model_fresh.py --model shipped=shipped --model d4=runs/wm/d4.pt \\
        --data runs/fresh/s2_250.h5 --data runs/fresh/s2_60.h5 [--split all|test] \\
        [--skeleton-model PATH] [--out docs/results/worldmodel/fresh.jsonl]
    .venv/bin/python benchmarks/world_model_fresh.py --report docs/results/worldmodel/fresh.jsonl

An interaction file is skeletonised in memory with the model's own skeleton model (the one its
graph files record, or ``--skeleton-model``), so a model is measured on the skeletons it reads.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from jsonl import emit, read_lines, stamp  # noqa: E402

GAINS = ("latent/1step_gain", "latent/4step_gain", "skeleton/1step_gain", "skeleton/4step_gain")


def _pct(v) -> str:
    return "n/a" if v is None else f"{100 * v:+.1f}%"


def _kind(r: dict, validation: str) -> str:
    """Which group a line's file belongs to in the summary: validation, the data run's test split,
    or fresh test explorers by contact steps per cell."""
    if r["data_name"] == validation:
        return f"validation: {validation}"
    if r["split"] == "test":
        return f"test split of {r['data_name']}"
    return f"fresh test, {min(m['frames/1step'] for m in r['cells'].values())} per cell"


def summary(lines: list[dict], validation: str = "s5_250.h5") -> str:
    """Markdown: each model's overall gains averaged over the files of each group (_kind), on the
    latest draw of every file (the data sha256 of the file's last line): a model measured on an
    older draw of a file is left out of that file's group."""
    keyed = {(r["label"], r["data_name"], r["split"]): r for r in lines}
    latest = {(r["data_name"], r["split"]): r["data_sha256"] for r in lines}
    groups: dict[tuple[str, str], list[dict]] = {}
    for (label, name, split), r in keyed.items():
        if r["data_sha256"] == latest[(name, split)]:
            groups.setdefault((_kind(r, validation), label), []).append(r)
    out = ["| data | model | files | " + " | ".join(g.replace("_gain", "") for g in GAINS) + " |",
           "|---" * (3 + len(GAINS)) + "|"]
    for (kind, label), rs in sorted(groups.items()):
        out.append(f"| {kind} | {label} | {len(rs)} | " + " | ".join(
            _pct(sum(r["overall"][g] for r in rs) / len(rs)) for g in GAINS) + " |")
    return "\n".join(out)


def report(lines: list[dict]) -> str:
    """Markdown: the summary by group of files; per file, each model's overall gains; then each model's
    gains per quarter of the cells' recorded episodes; then per cell, latent 1-step gain of each model."""
    keyed = {(r["label"], r["data_name"], r["split"]): r for r in lines}  # the last line counts
    files = sorted({(k[1], k[2]) for k in keyed})
    labels = sorted({k[0] for k in keyed})
    out = ["Mean over the files of each group (the latest draw of each file):", "", summary(lines), "",
           "| data | split | explore seed | contact steps per cell | model | " + " | ".join(
        g.replace("_gain", "") for g in GAINS) + " |", "|---" * (5 + len(GAINS)) + "|"]
    for name, split in files:
        for label in labels:
            r = keyed.get((label, name, split))
            if r is None:
                continue
            per_cell = [m["frames/1step"] for m in r["cells"].values()]
            out.append(f"| {name} | {split} | {','.join(map(str, r['explore_seeds'])) or '?'} | "
                       f"{min(per_cell)}-{max(per_cell)} | {label} | "
                       + " | ".join(_pct(r["overall"][g]) for g in GAINS) + " |")
    out += ["", "Latent 1-step gain per quarter of each cell's episodes, in the order the explorer recorded them "
            "(contact steps; persistence's 1-step latent error there, how much the dough changes per step):", "",
            "| data | split | model | quarter 1 | quarter 2 | quarter 3 | quarter 4 |", "|---|---|---|---|---|---|---|"]
    for name, split in files:
        for label in labels:
            r = keyed.get((label, name, split))
            if r is not None and r.get("by_quarter"):
                out.append(f"| {name} | {split} | {label} | " + " | ".join(
                    f"{_pct(q['latent/1step_gain'])} ({q['frames/1step']}"
                    + (f"; {q['latent/1step_persistence']:.4f}" if q.get("latent/1step_persistence") else "") + ")"
                    for q in r["by_quarter"]) + " |")
    out += ["", "Latent 1-step gain per cell:", ""]
    cells = sorted({c for r in keyed.values() for c in r["cells"]})
    cols = [(label, name, split) for name, split in files for label in labels if (label, name, split) in keyed]
    out += ["| cell | " + " | ".join(f"{n} ({s}) {lab}" for lab, n, s in cols) + " |", "|---" * (len(cols) + 1) + "|"]
    for c in cells:
        out.append(f"| {c} | " + " | ".join(_pct(keyed[k]["cells"].get(c, {}).get("latent/1step_gain"))
                                             for k in cols) + " |")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", action="append", default=[], help="LABEL=PATH (PATH 'shipped': models/)")
    ap.add_argument("--data", action="append", type=Path, default=[])
    ap.add_argument("--split", default="all", choices=("all", "test"))
    ap.add_argument("--skeleton-model", type=Path)
    ap.add_argument("--out", type=Path)
    ap.add_argument("--report", type=Path)
    a = ap.parse_args()
    if a.report:
        print(report(read_lines(a.report)))
        return
    from softgpt_cli import dataformat as fmt
    from softgpt_cli.config import load_recipe
    from softgpt_cli.evaluate.world_model import evaluate_world_model
    from softgpt_cli.worldmodel.shipped import explore_seeds, world_model_path
    done = {(r["label"], r["data_sha256"], r["split"], r["model_sha256"]) for r in read_lines(a.out)} \
        if a.out and a.out.exists() else set()
    shas = {data: fmt.file_sha256(data) for data in a.data}  # a remade file of the same name is new data
    recipe = load_recipe(None, [])
    for spec in a.model:
        label, _, path = spec.partition("=")
        model = world_model_path(path or label)
        sha = fmt.file_sha256(model)
        for data in a.data:
            if (label, shas[data], a.split, sha) in done:
                print(f"skip {label} on {data.name} ({a.split}): in {a.out}", file=sys.stderr)
                continue
            t0 = time.perf_counter()
            rep = evaluate_world_model(model, data, None, recipe, 0, "cpu", a.skeleton_model, split=a.split)
            emit({"label": label, "model": str(model), "model_sha256": sha, "data_name": data.name,
                  "data_sha256": rep["data_sha256"], "split": a.split,
                  "explore_seeds": sorted(explore_seeds([data])), "episodes": rep["episodes"],
                  "overall": rep["overall"], "cells": rep["cells"], "by_quarter": rep["by_quarter"],
                  "seconds": round(time.perf_counter() - t0, 1), **stamp()}, a.out)


if __name__ == "__main__":
    main()
