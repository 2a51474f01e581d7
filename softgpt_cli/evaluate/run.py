"""Evaluate policies on a task: metrics per episode, references, snapshots, a results file.

Every evaluation runs three policies on the same fresh test seeds (disjoint
from training seeds): the policy under test, the scripted target program (the
program that made the target, so the best one can expect) and uniformly random
actions (the floor). Results go to ``{task}.json`` (summary) and ``{task}.h5``
(kind ``evaluation``, per-step metrics), plus ``{task}_snapshots.png``.
"""
from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Callable

import numpy as np

from softgpt_cli import dataformat as fmt
from softgpt_cli.checkpoint import atomic_write
from softgpt_cli.common import Console, watch_steps
from softgpt_cli.config import Recipe
from softgpt_cli.errors import UserError
from softgpt_cli.world import get_task

METRICS = ("iou", "norm_inc_iou", "sdf_loss", "density_loss")
SNAPSHOT_FRAMES = 5


def run_episode(env, act: Callable[[dict, int], np.ndarray], seed: int, keep_frames: bool) -> dict:
    """One test episode; per-step metric arrays (T+1) and rewards (T), frames if asked."""
    obs, info = env.reset(seed=seed)
    rows = [info]
    rewards, frames = [], [(env.particles(), obs["pose"])] if keep_frames else []
    for t in range(env.max_steps):
        obs, r, terminated, truncated, info = env.step(act(obs, t))
        if info.get("blowup", False):
            break
        rows.append(info)
        rewards.append(r)
        if keep_frames:
            frames.append((env.particles(), obs["pose"]))
        if terminated or truncated:
            break
    out = {m: np.array([row[m] for row in rows], np.float32) for m in METRICS}
    out["reward"] = np.array(rewards, np.float32)
    out["frames"] = frames
    return out


def summarise(episodes: list[dict]) -> dict:
    """Final-state metrics per episode, with mean and standard deviation."""
    final = {m: [float(e[m][-1]) for e in episodes] for m in METRICS}
    final["return"] = [float(e["reward"].sum()) for e in episodes]
    return {"per_episode": final,
            "mean": {k: float(np.mean(v)) for k, v in final.items()},
            "std": {k: float(np.std(v)) for k, v in final.items()}}


def reference_policies(env, task: str, sim_cfg, seed: int) -> dict[str, Callable]:
    """The scripted target program and uniform random actions."""
    from softgpt_cli.sim.targets import scripted_policy

    program = scripted_policy(task, sim_cfg)
    rng = np.random.default_rng(seed)
    return {"scripted": lambda obs, t: program.act(obs, t),
            "random": lambda obs, t: rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)}


def evaluate(task: str, policy_path: Path | None, out_dir: Path, recipe: Recipe, seed: int,
             device: str, episodes: int | None = None, references: bool = True) -> dict:
    """Evaluate ``policy_path`` (and the references) on ``task``; returns the summary."""
    get_task(task)
    n = episodes or recipe.evaluate.episodes
    seeds = [recipe.evaluate.seed_offset + seed * 1000 + i for i in range(n)]
    policies: dict[str, Callable] = {}
    parents = []
    meta = {}
    if policy_path is not None:
        from softgpt_cli.finetune.policy import load_policy
        policy = load_policy(policy_path, device)  # before Taichi starts: a wrong file is refused at once
        if getattr(policy, "task", task) != task:
            raise UserError(f"{str(policy_path)!r} is a policy for {policy.task!r}, not {task!r}")
        sim_cfg = getattr(policy, "sim", recipe.sim)
        policies["policy"] = lambda obs, t: policy.act(obs, t)
        parents = [policy_path]
        meta = {"variant": getattr(policy, "variant", None)}
    else:
        sim_cfg = recipe.sim
    from softgpt_cli.sim.engine import init_taichi
    from softgpt_cli.sim.env import make_task_env
    from softgpt_cli.sim.render import render_sequence
    init_taichi(device, recipe.sim.deterministic, recipe.sim.threads)
    env = make_task_env(task, sim_cfg, device)
    if references or not policies:
        policies.update(reference_policies(env, task, sim_cfg, seed))
    out_dir.mkdir(parents=True, exist_ok=True)
    results, all_eps, t0 = {}, {}, time.perf_counter()
    with Console.progress() as progress:  # step-level, over every policy's test episodes
        bar = progress.add_task(f"evaluate {task}", total=len(policies) * n * env.max_steps)
        watch_steps(env, lambda info: progress.advance(bar))
        for k, (name, act) in enumerate(policies.items()):
            all_eps[name] = []
            for i, s in enumerate(seeds):
                Console.progress_note(k * n + i, len(policies) * n, "test episodes")
                all_eps[name].append(run_episode(env, act, s, keep_frames=(i == 0)))
                progress.update(bar, completed=(k * n + i + 1) * env.max_steps)  # episodes may end early
            results[name] = summarise(all_eps[name])
    summary = {"task": task, "policy": str(policy_path) if policy_path else None, **meta,
               "parents": fmt.parent_record(parents), "seeds": seeds, "episodes": n,
               "results": results, "seconds": round(time.perf_counter() - t0, 2)}
    frames_by_policy = {k: v[0]["frames"] for k, v in all_eps.items()}
    snapshots = out_dir / f"{task}_snapshots.png"
    _snapshots(render_sequence, frames_by_policy, get_task(task).tool, snapshots, task)
    summary["snapshots"] = str(snapshots)
    _write_results(out_dir, task, summary, all_eps, recipe, seed, parents)  # the JSON last: it marks done
    return summary


def _write_results(out_dir, task, summary, all_eps, recipe, seed, parents) -> None:
    """The summary as JSON (atomically) and every step's metrics as an evaluation file."""
    import os
    h5 = out_dir / f"{task}.h5"
    w = fmt.DatasetWriter(h5, "evaluation", recipe.to_json(), seed, fmt.parent_record(parents),
                          {"task": task, "seeds": summary["seeds"]}, overwrite=True)
    for name, eps in all_eps.items():
        for s, e in zip(summary["seeds"], eps):
            w.write_episode(task, name, {k: e[k] for k in (*METRICS, "reward")}, {"seed": s})
    w.finalize()
    js = out_dir / f"{task}.json"
    atomic_write(js, json.dumps(summary, indent=1))


def _snapshots(render_sequence, frames_by_policy: dict, tool: str, path: Path, task: str) -> None:
    """One row of sequential snapshots per policy, like the paper's snapshots figure."""
    from PIL import Image

    rows = []
    for name, frames in frames_by_policy.items():
        idx = np.linspace(0, len(frames) - 1, min(SNAPSHOT_FRAMES, len(frames))).round().astype(int)
        row_path = path.with_name(f".{path.stem}_{name}.png")
        render_sequence([frames[i] for i in idx], tool, row_path, [f"{name} t={i}" for i in idx])
        rows.append(Image.open(row_path).convert("RGB"))
        row_path.unlink()
    width = max(r.width for r in rows)
    canvas = Image.new("RGB", (width, sum(r.height for r in rows)), "white")
    y = 0
    for r in rows:
        canvas.paste(r, (0, y))
        y += r.height
    canvas.save(path)


def print_table(summary: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"{summary['task']}: final state over {summary['episodes']} test episodes (mean ± std)")
    table.add_column("policy")
    for m in (*METRICS, "return"):
        table.add_column(m, justify="right")
    for name, res in summary["results"].items():
        table.add_row(name, *[f"{res['mean'][m]:.3f} ± {res['std'][m]:.3f}" for m in (*METRICS, "return")])
    con = Console()
    con.width = min(con.width, 100)
    con.print(table)


def newest_policy(task: str, root: Path = Path("runs")) -> Path | None:
    """The newest finetuned policy for ``task`` under the default run folder (full preferred)."""
    found = sorted(root.glob(f"**/finetune/{task}/*/*/policy.pt"), key=lambda p: p.stat().st_mtime)
    full = [p for p in found if p.parent.parent.name == "full"]
    return (full or found or [None])[-1]
