"""Learning curves of the four variants, like the paper's learning-efficiency figure.

Reads finetune learning logs (one JSON row per episode), groups them by task
and variant, and draws the normalized incremental IoU against real episodes
(mean and a min-max band over seeds). The table gives the real episodes each
variant needs before its seed-mean curve first reaches a threshold, the ratio to
``sac``, and the area under the curve (the mean value over the episodes, the
sample-efficiency figure that does not hinge on one crossing).

A curve starts at its first episode acted after a gradient update: the warm-up
episodes before ``learning_starts`` act at random around the residual policy's program
and say nothing about learning. An episode's value varies by about +-0.3 from goal to
goal, so the curve is a centred mean of ``WINDOW`` episodes; the report shows how the
crossing moves with the window.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from softgpt_cli.errors import UserError

VARIANTS = ("sac", "s", "sr", "full")
LABELS = {"sac": "SAC", "s": "SoftGPT-s", "sr": "SoftGPT-sr", "full": "SoftGPT-full"}
METRIC = "norm_inc_iou"
WINDOW = 20
"""Episodes in a learning curve's centred moving mean (the table's and the plot's)."""


@dataclass(frozen=True)
class Curve:
    task: str
    variant: str
    seed: int
    episodes: np.ndarray  # (E,) 1-based real episode numbers, from the first learning one
    values: np.ndarray  # (E,) METRIC per episode
    path: str


def read_log(path: Path) -> list[dict]:
    rows = []
    for i, line in enumerate(path.read_text().splitlines()):
        if not line.strip():
            continue
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            raise UserError(f"{str(path)!r} line {i + 1} is not JSON; is it a finetune learning log?") from None
    return rows


def _meta_for(log_path: Path, rows: list[dict]) -> tuple[str, str, int]:
    """task, variant, seed: from the rows if present, else from the run layout task/variant/seedS."""
    first = rows[0] if rows else {}
    if all(k in first for k in ("task", "variant", "seed")):
        return first["task"], first["variant"], int(first["seed"])
    seed_dir, variant_dir, task_dir = log_path.parent, log_path.parent.parent, log_path.parent.parent.parent
    try:
        return task_dir.name, variant_dir.name, int(seed_dir.name.removeprefix("seed"))
    except ValueError:
        raise UserError(f"cannot tell task/variant/seed of {str(log_path)!r}; "
                        "put it under TASK/VARIANT/seedN/ or use logs that record them") from None


def collect(paths: list[Path]) -> list[Curve]:
    """Curves from log files or folders holding them (searched recursively)."""
    logs: list[Path] = []
    for p in paths:
        if not p.exists():
            raise UserError(f"{str(p)!r} does not exist")
        logs += sorted(p.rglob("*.log.jsonl")) if p.is_dir() else [p]
    if not logs:
        raise UserError(f"no finetune learning logs (*.log.jsonl) under {', '.join(map(str, paths))}")
    curves = []
    for lp in logs:
        rows = read_log(lp)
        if not rows:
            continue
        task, variant, seed = _meta_for(lp, rows)
        rows = rows[_first_learning(rows):]
        curves.append(Curve(task, variant, seed, np.array([r["episode"] + 1 for r in rows]),
                            np.array([r[METRIC] for r in rows], float), str(lp)))
    return curves


def _first_learning(rows: list[dict]) -> int:
    """Index of the first row acted after a gradient update (0 for logs without update counts)."""
    if "updates" not in rows[0]:
        return 0
    return next((i for i in range(1, len(rows)) if rows[i - 1]["updates"] > 0), 0)


def smooth(v: np.ndarray, window: int) -> np.ndarray:
    """Centred moving average over ``window`` episodes (fewer at the ends): unlike a trailing one it
    does not lag a rising curve, which would add the same delay to every variant's crossing and
    pull their ratio towards 1."""
    c = np.cumsum(np.insert(v, 0, 0.0))
    idx = np.arange(len(v))
    lo, hi = np.maximum(0, idx - window // 2), np.minimum(len(v), idx + window - window // 2)
    return (c[hi] - c[lo]) / (hi - lo)


def group(curves: list[Curve], task: str, variant: str, window: int = WINDOW):
    """Seed-aligned (episodes, mean, min, max) of one task and variant, or None."""
    cs = [c for c in curves if c.task == task and c.variant == variant]
    if not cs:
        return None
    n = min(len(c.values) for c in cs)
    vals = np.stack([smooth(c.values[:n], window) for c in cs])  # (seeds, n)
    return cs[0].episodes[:n], vals.mean(0), vals.min(0), vals.max(0), len(cs)


def episodes_to_threshold(curves: list[Curve], threshold: float, window: int = WINDOW,
                          variants: tuple[str, ...] = VARIANTS) -> dict:
    """{task: {variant: {"episodes": first episode reaching it or None, "stays_from": the episode from which
    it stays at or above it to the end (None: it ends below), "ratio_to_sac", "seeds", "final",
    "first_episode", "max_episodes", "auc", "auc_seeds" (each seed's), "auc_ratio_to_sac", "window"}}}
    for the curves' ``variants`` (a demos study's parts are named, e.g. "full+5demos")."""
    table: dict = {}
    for task in sorted({c.task for c in curves}):
        row = {}
        for v in variants:
            g = group(curves, task, v, window)
            if g is None:
                continue
            ep, mean, _, _, n_seeds = g
            hit = np.nonzero(mean >= threshold)[0]
            below = np.nonzero(mean < threshold)[0]  # it stays above from the episode after the last of these
            if len(below) and below[-1] == len(mean) - 1:
                stays = None
            else:
                stays = int(ep[below[-1] + 1] if len(below) else ep[0])
            n = len(ep)
            aucs = [float(c.values[:n].mean()) for c in curves if c.task == task and c.variant == v]
            row[v] = {"episodes": int(ep[hit[0]]) if len(hit) else None, "stays_from": stays, "seeds": n_seeds,
                      "final": float(mean[-1]), "max_episodes": int(ep[-1]), "first_episode": int(ep[0]),
                      "window": window,
                      "auc": float(np.mean(aucs)), "auc_seeds": [round(a, 4) for a in aucs]}
        base, base_auc = row.get("sac", {}).get("episodes"), row.get("sac", {}).get("auc")
        for v, r in row.items():
            r["ratio_to_sac"] = (r["episodes"] / base) if (base and r["episodes"]) else None
            r["auc_ratio_to_sac"] = r["auc"] / base_auc if base_auc else None
        table[task] = row
    return table


def plot(curves: list[Curve], path: Path, threshold: float, window: int = WINDOW) -> Path:
    """One panel per task: mean and min-max band over seeds of each variant."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = sorted({c.task for c in curves})
    fig, axes = plt.subplots(1, len(tasks), figsize=(4.5 * len(tasks), 3.4), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        for v in VARIANTS:
            g = group(curves, task, v, window)
            if g is None:
                continue
            ep, mean, lo, hi, n = g
            ax.plot(ep, mean, label=f"{LABELS[v]} ({n} seed{'s' * (n > 1)})")
            ax.fill_between(ep, lo, hi, alpha=0.2)
        ax.axhline(threshold, color="grey", lw=0.8, ls="--")
        ax.set_title(task)
        ax.set_xlabel("real episodes")
        ax.set_ylabel(f"normalized incremental IoU (moving avg {window})")
        ax.set_ylim(-0.02, 1.02)
        ax.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def table_markdown(table: dict, threshold: float) -> str:
    lines = [f"| task | variant | seeds | episodes to reach {threshold} | ratio to SAC | stays above from "
             f"| final (smoothed) | area under the curve (per seed) | ratio to SAC |",
             "|---|---|---|---|---|---|---|---|---|"]
    for task, row in table.items():
        for v, r in row.items():
            ep = r["episodes"] if r["episodes"] is not None else f"not within {r['max_episodes']}"
            ratio = f"{r['ratio_to_sac']:.2f}" if r["ratio_to_sac"] is not None else "-"
            auc_ratio = f"{r['auc_ratio_to_sac']:.2f}" if r.get("auc_ratio_to_sac") is not None else "-"
            per_seed = ", ".join(f"{a:.2f}" for a in r.get("auc_seeds", []))
            stays = r.get("stays_from") if r.get("stays_from") is not None else "-"
            lines.append(f"| {task} | {LABELS[v]} | {r['seeds']} | {ep} | {ratio} | {stays} | {r['final']:.3f} "
                         f"| {r.get('auc', float('nan')):.3f} ({per_seed}) | {auc_ratio} |")
    return "\n".join(lines)
