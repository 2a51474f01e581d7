"""``report.md`` of a pipeline run: data, skeletons, world model, curves, metrics, timings."""
from __future__ import annotations

import json
import os
import platform
import shutil
from pathlib import Path

from softgpt_cli import __version__
from softgpt_cli import dataformat as fmt
from softgpt_cli.checkpoint import atomic_write
from softgpt_cli.evaluate import curves as cv
from softgpt_cli.world import SHAPES, TABLE1, TOOLS


def _table1(data: Path) -> str:
    with fmt.open_dataset(data, "interaction") as ds:
        comp = ds.composition()
    lines = ["| shape \\ tool | " + " | ".join(TOOLS) + " |", "|---" * (len(TOOLS) + 1) + "|"]
    for s in SHAPES:
        row = []
        for t in TOOLS:
            if (t, s) not in TABLE1:
                row.append("-")
            else:
                c = comp.get((t, s), {"contact": 0, "episodes": 0, "steps": 0})
                row.append(f"{c['contact']} / {TABLE1[(t, s)]} ({c['episodes']} ep, {c['steps']} steps)")
        lines.append(f"| {s} | " + " | ".join(row) + " |")
    total = sum(c["contact"] for c in comp.values())
    return "\n".join(lines) + f"\n\nContact samples recorded / the paper's count; {total} in all (paper: 57366)."


def _skeleton_quality(graphs: Path) -> str:
    with fmt.open_dataset(graphs, "graph") as ds:
        q = json.loads(ds.attrs.get("skeleton_quality", "{}"))
    if not q:
        return "(not recorded)"
    return "\n".join(f"- {k}: {v:.5f}" if isinstance(v, float) else f"- {k}: {v}" for k, v in q.items())


def _world_model(model: Path) -> str:
    mpath = model.with_suffix(".metrics.json")
    if not mpath.exists():
        return "(no metrics file)"
    m = json.loads(mpath.read_text())
    flat = _flatten(m)
    lines = ["| metric | value |", "|---|---|"] + [f"| {k} | {v:.5g} |" if isinstance(v, float) else f"| {k} | {v} |"
                                                 for k, v in flat.items()]
    return "\n".join(lines)


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}/"))
        elif isinstance(v, (int, float, str, bool)) or v is None:
            out[f"{prefix}{k}"] = v
    return out


def _final_metrics(results: dict) -> str:
    lines = ["| task | policy | seeds | IoU | norm. inc. IoU | SDF loss | density loss |", "|---|---|---|---|---|---|---|"]
    by: dict = {}
    refs: dict = {}
    for (task, variant, seed), summ in results.items():
        for name, res in summ["results"].items():
            if name == "policy":
                by.setdefault((task, cv.LABELS.get(variant, variant)), []).append(res["mean"])
            else:
                refs[(task, name)] = res["mean"]
    import numpy as np
    rows = list(by.items()) + [((t, f"{n} (reference)"), [m]) for (t, n), m in refs.items()]
    for (task, name), ms in rows:
        vals = [f"{np.mean([m[k] for m in ms]):.4f}" for k in ("iou", "norm_inc_iou", "sdf_loss", "density_loss")]
        lines.append(f"| {task} | {name} | {len(ms)} | " + " | ".join(vals) + " |")
    return "\n".join(lines)


def _verdict(table: dict) -> str:
    out = []
    for task, row in table.items():
        full, sac = row.get("full", {}), row.get("sac", {})
        if not full or not sac:
            continue
        fe, se = full.get("episodes"), sac.get("episodes")
        if fe is not None and se is not None:
            word = "fewer" if fe < se else ("as many" if fe == se else "more")
            out.append(f"- {task}: SoftGPT-full reached the threshold after {fe} real episodes, SAC after {se}: "
                       f"{word} ({fe / se:.2f}x).")
        elif fe is not None:
            out.append(f"- {task}: SoftGPT-full reached the threshold after {fe} real episodes; SAC did not "
                       f"within {sac['max_episodes']}.")
        elif se is not None:
            out.append(f"- {task}: SAC reached the threshold after {se} real episodes; SoftGPT-full did not "
                       f"within {full['max_episodes']}.")
        else:
            out.append(f"- {task}: neither SoftGPT-full nor SAC reached the threshold within "
                       f"{full['max_episodes']} episodes (final smoothed: full {full['final']:.3f}, "
                       f"SAC {sac['final']:.3f}).")
    return "\n".join(out) or "- (needs both the sac and full variants)"


def write_report(path: Path, pipe, data: Path, graphs: Path, model: Path, results: dict) -> Path:
    """Assemble report.md and its figures from the run's files."""
    d = path.parent
    figs = d / "figures"
    figs.mkdir(exist_ok=True)
    r = pipe.recipe
    thr = r.evaluate.threshold
    table = {}
    if r.run.tasks:
        curves = cv.collect([d / "finetune"])
        cv.plot(curves, figs / "learning_curves.png", thr)
        table = cv.episodes_to_threshold(curves, thr)
        learning = f"""![learning curves](figures/learning_curves.png)

{cv.table_markdown(table, thr)}

Did SoftGPT-full need fewer real episodes than SAC?

{_verdict(table)}"""
    else:
        learning = "(none: this recipe's run.tasks is empty, so nothing was finetuned)"
    snaps = []
    for (task, variant, seed), summ in results.items():
        if summ.get("snapshots") and Path(summ["snapshots"]).exists():
            dst = figs / f"snapshots_{task}_{variant}_seed{seed}.png"
            shutil.copyfile(summ["snapshots"], dst)
            snaps.append(dst)
    stages = pipe.manifest["stages"]
    timing = ["| stage | seconds (of the attempt that finished it: time before a stop or kill is not counted) |",
              "|---|---|"] + [f"| {k} | {v['seconds']:.1f} |" for k, v in stages.items()]
    timing.append(f"| **total** | **{sum(v['seconds'] for v in stages.values()):.1f}** |")
    text = f"""# SoftGPT run report: recipe `{r.name}`

softgpt {__version__}, seed {pipe.seed}, device {pipe.device}, machine: {platform.machine()},
{os.cpu_count()} CPU cores, Python {platform.python_version()}. Recipe hash
`{r.section_hash('sim', 'explore', 'skeleton', 'pretrain', 'finetune', 'evaluate', 'run')}`.

## 1. Exploration dataset (Table 1 layout)

{_table1(data)}

## 2. Skeleton quality (validation episodes, dough units)

{_skeleton_quality(graphs)}

## 3. World model against persistence (held-out episodes, contact frames)

{_world_model(model)}

## 4. Learning curves

{learning}

## 5. Final metrics (test seeds disjoint from training; mean over test episodes and seeds)

{_final_metrics(results) if results else "(none: this recipe's run.tasks is empty, so nothing was evaluated)"}

{chr(10).join(f'![{p.stem}](figures/{p.name})' for p in snaps)}

## 6. Time per stage

{chr(10).join(timing)}
"""
    atomic_write(path, text)
    atomic_write(d / "learning_curves.json", json.dumps(table, indent=1))
    return path
