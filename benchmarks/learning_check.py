"""Does a policy learn? SAC on each task beside the oracle, the default program and random actions.

Per task and seed: a goal bank at the recipe's sim settings (bank seed = the seed, so
every seed has its own training goals and its own fresh test goals), ``--episodes``
real episodes of ``softgpt finetune --variant sac`` on the training goals, then
``softgpt evaluate`` on ``--test-goals`` test goals with the three references.
Prints one JSON line per task: normalized incremental IoU (final state) of the
policy, the oracle, the default program and random, mean and std over seeds, the
targets of issue #16 (policy >= 3x random; policy >= half the oracle) and the time
spent per phase.

    .venv/bin/python benchmarks/learning_check.py [--tasks rolling,cutting,gathering,shaping] [--episodes 100]
        [--seeds 3] [--train-goals 16] [--test-goals 16] [--model shipped|untrained|softgpt.pt
        --skeleton-model graphs.skel.pt] [--recipe recipes/cpu-study.toml] [--lever NAME --out FILE.jsonl]
        [--work DIR] [--set KEY=VALUE ...]

Perception (skeleton model and encoder) is frozen while finetuning: the shipped models by
default (``--model shipped``), ``untrained`` for freshly initialised ones, or the models of
a run (``runs/quick/models/softgpt.pt`` and ``runs/quick/data/graphs.skel.pt``); the JSON says
which. ``--recipe`` starts from a recipe's settings (recipes/cpu-study.toml: the cpu-study's
banks and finetune settings, so its sac parts are this check's default row). ``--banks`` shares
banks between levers run side by side (waited for while make-goals makes them). The work folder
keeps banks, policies and results, so a rerun resumes where it stopped; with ``--out``, a
(task, seeds) whose line for this lever and settings is in the file already is not run again
(a later session continues a committed file). The evaluation has the
in-class ceiling beside the oracle, the default program and random actions.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from jsonl import emit, read_lines, stamp  # noqa: E402
from softgpt_cli.evaluate.references import REFERENCES  # noqa: E402 (light: no heavy import at module level)


def wait_for(bank: Path, task: str, recipe) -> Path:
    """A shared bank (--banks), waited for until another process (make-goals) has finished it."""
    from softgpt_cli.errors import UserError
    from softgpt_cli.sim.goals import read_bank
    while True:
        try:
            read_bank(bank, task, recipe.sim)
            return bank
        except (UserError, OSError):  # not there yet, or unfinished: make-goals is on it
            time.sleep(20)


def check_task(task: str, recipe, seeds: list[int], episodes: int, test_goals: int, model: Path, skel: Path,
               work: Path, banks: Path | None = None) -> dict:
    from softgpt_cli.evaluate.run import evaluate
    from softgpt_cli.finetune.run import finetune
    from softgpt_cli.sim.banks import make_bank

    secs = {"goals": 0.0, "finetune": 0.0, "evaluate": 0.0}
    scores: dict[str, list[float]] = {k: [] for k in ("policy", *REFERENCES)}
    train_first, train_last = [], []
    for s in seeds:
        d = work / task / f"seed{s}"
        t0 = time.perf_counter()
        bank = wait_for(banks / f"seed{s}" / f"{task}.h5", task, recipe) if banks else \
            make_bank(d / "goals.h5", task, recipe, seed=s, picture=False)
        t1 = time.perf_counter()
        policy = finetune(task, "sac", model, skel, d / "policy.pt", recipe, seed=s, episodes=episodes, goals=bank)
        t2 = time.perf_counter()
        done = d / "results" / f"{task}.json"  # a finished evaluation of this policy is kept
        if done.exists() and done.stat().st_mtime > policy.stat().st_mtime:
            summary = json.loads(done.read_text())
        else:
            summary = evaluate(task, policy, d / "results", recipe, seed=s, device="cpu", episodes=test_goals,
                               goals=bank)
        secs["goals"] += t1 - t0
        secs["finetune"] += t2 - t1
        secs["evaluate"] += time.perf_counter() - t2
        for name in summary["results"]:  # the policy, the references and, on a reader prior, "prior"
            scores.setdefault(name, []).append(summary["results"][name]["mean"]["norm_inc_iou"])
        rows = [json.loads(x) for x in (d / "policy.log.jsonl").read_text().splitlines() if x.strip()]
        k = max(1, len(rows) // 5)  # first and last fifth of the training episodes
        train_first.append(float(np.mean([r["norm_inc_iou"] for r in rows[:k]])))
        train_last.append(float(np.mean([r["norm_inc_iou"] for r in rows[-k:]])))
    mean = {k: float(np.mean(v)) for k, v in scores.items()}
    return {
        "task": task,
        "norm_inc_iou": {k: {"mean": round(mean[k], 4), "std": round(float(np.std(v)), 4),
                             "per_seed": [round(x, 4) for x in v]} for k, v in scores.items()},
        "training_norm_inc_iou": {"first_fifth": round(float(np.mean(train_first)), 4),
                                  "last_fifth": round(float(np.mean(train_last)), 4)},
        "policy_over_random": round(mean["policy"] / mean["random"], 2) if mean["random"] > 1e-6 else None,
        "policy_over_oracle": round(mean["policy"] / mean["oracle"], 3) if mean["oracle"] > 1e-6 else None,
        # issue #35's measure: the share of the gap between the default program and the in-class ceiling
        "gap_captured": round((mean["policy"] - mean["default"]) / (mean["ceiling"] - mean["default"]), 3)
        if mean["ceiling"] - mean["default"] > 1e-6 else None,
        "targets": {"3x_random": mean["policy"] >= 3 * mean["random"],
                    "half_oracle": mean["policy"] >= 0.5 * mean["oracle"],
                    "oracle_at_least_0.9": mean["oracle"] >= 0.9},
        "seconds": {k: round(v, 1) for k, v in secs.items()},
        "seconds_per_unit": {"goal": round(secs["goals"] / (len(seeds) * (recipe.goals.train + recipe.goals.test)), 2),
                             "training_episode": round(secs["finetune"] / (len(seeds) * episodes), 2),
                             "test_episode": round(secs["evaluate"] / (len(seeds) * test_goals * 4), 2)},
    }


def report(lines: list[dict], studies=()) -> str:
    """Markdown: per task, each lever's test score (mean over the seeds it has, per seed in brackets)
    beside the references on the same goals and the share of the default-to-ceiling gap it captures;
    ``studies``: study parts folders (docs/results/cpu-study/parts: the first study's policy; -2: the chosen
    combination on the new model) whose sac parts are set beside, with their own references."""
    by: dict = {}
    for r in lines:
        for i, sd in enumerate(r["seeds"]):
            cell = by.setdefault((r["task"], r["lever"]), {})
            cell[sd] = {k: v["per_seed"][i] for k, v in r["norm_inc_iou"].items()}
    for study in studies:  # a study's sac: the policy; its references from its own parts
        name = f"{study.parent.name} sac"
        for task in {r["task"] for r in lines}:
            for sd in range(3):
                f = study / task / "sac" / f"seed{sd}" / "evaluation.json"
                ref = study / task / "references" / f"seed{sd}" / "evaluation.json"
                if f.is_file():
                    pol = json.loads(f.read_text())["results"]["policy"]["mean"]["norm_inc_iou"]
                    refs = json.loads(ref.read_text())["results"] if ref.is_file() else {}
                    by.setdefault((task, name), {})[sd] = {
                        "policy": pol, **{k: v["mean"]["norm_inc_iou"] for k, v in refs.items()}}
    out = ["| task | lever | seeds | policy | default | ceiling | oracle | read program alone | gap captured |",
           "|---|---|---|---|---|---|---|---|---|"]
    for task in sorted({t for t, _ in by}):
        shared: dict = {}  # the default program, the oracle and the default prior's ceiling, per seed
        for (t, lever), cell in by.items():
            for sd, v in cell.items():
                if t == task and "prior" not in v:
                    for k in ("default", "oracle", "ceiling"):
                        if k in v:
                            shared.setdefault(k, {})[sd] = v[k]
        for (t, lever), cell in sorted(by.items(), key=lambda kv: kv[0][1]):
            if t != task:
                continue
            seeds = sorted(cell)  # the first study's sac lacks the default prior's ceiling beyond seed 0: gap "-"
            own = lambda k: float(np.mean([cell[sd].get(k, shared.get(k, {}).get(sd, np.nan))  # noqa: E731
                                           for sd in seeds]))
            pol, d, c = own("policy"), own("default"), own("ceiling")  # a reader prior's ceiling is its own
            gap = (pol - d) / (c - d) if c - d > 1e-6 else float("nan")
            per = ", ".join(f"{cell[sd]['policy']:.3f}" for sd in seeds)
            prior = f"{own('prior'):.3f}" if all("prior" in cell[sd] for sd in seeds) else "-"
            f = lambda x, p=3: "-" if not np.isfinite(x) else f"{x:.{p}f}"  # noqa: E731
            out.append(f"| {task} | {lever} | {','.join(map(str, seeds))} | {pol:.3f} ({per}) | {f(d)} | {f(c)} | "
                       f"{f(own('oracle'))} | {prior} | {f(gap, 2)} |")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", default="rolling,cutting,gathering,shaping")
    ap.add_argument("--episodes", type=int, default=100, help="Real training episodes per seed.")
    ap.add_argument("--seeds", type=int, default=3, help="Seeds 0 .. N-1 (a rerun with more seeds reuses the "
                                                           "finished ones in --work).")
    ap.add_argument("--train-goals", type=int, default=16)
    ap.add_argument("--test-goals", type=int, default=16, help="Fresh test goals per seed (one episode each).")
    ap.add_argument("--model", default="shipped", help="SoftGPT checkpoint whose encoder is the frozen perception "
                                                       "(shipped: the one in models/; untrained: fresh).")
    ap.add_argument("--recipe", help="Recipe to start from (then --train-goals/--test-goals, then --set).")
    ap.add_argument("--lever", default="default", help="Name of this row in the JSON (what --set changes).")
    ap.add_argument("--out", type=Path, help="Append each task's JSON line to this file too.")
    ap.add_argument("--skeleton-model", type=Path, help="Point2Skeleton model file (with --model).")
    ap.add_argument("--banks", type=Path, help="Folder of the goal banks, BANKS/seedS/TASK.h5, shared between "
                                                "levers (softgpt make-goals --seed S -o BANKS/seedS makes them) "
                                                "[default: one per seed in the work folder].")
    ap.add_argument("--by-seed", action="store_true", help="One JSON line per (task, seed), seed by seed, instead "
                                                            "of one per task over the seeds.")
    ap.add_argument("--work", type=Path, help="Work folder (resumable) [default: a temporary one].")
    ap.add_argument("--set", dest="sets", action="append", default=[])
    ap.add_argument("--report", type=Path, help="Instead: print the markdown table of this JSONL file "
                                                 "(with --study PARTS: that study's sac beside).")
    ap.add_argument("--study", type=Path, action="append", default=[],
                    help="With --report: a study's parts folder, its sac parts beside (repeatable).")
    a = ap.parse_args()
    if a.report:
        print(report(read_lines(a.report), a.study))
        return

    import torch
    from softgpt_cli.common import Console
    from softgpt_cli.config import load_recipe
    from softgpt_cli.world import get_task

    Console.quiet = True
    recipe = load_recipe(a.recipe, a.sets)
    recipe = replace(recipe, goals=replace(recipe.goals, train=a.train_goals, test=a.test_goals))  # its source too
    tasks = [get_task(t).name for t in a.tasks.split(",")]
    tmp = None
    work = a.work
    if work is None:
        tmp = tempfile.TemporaryDirectory()
        work = Path(tmp.name)
    work.mkdir(parents=True, exist_ok=True)
    if a.model == "untrained":
        sys.path.insert(0, str(Path(__file__).parent))
        from finetune_cost import make_models  # untrained default-size models, saved by their modules
        model, skel = make_models(work, recipe)
        perception = "untrained"
    else:
        model, skel, perception = (None if a.model == "shipped" else Path(a.model)), a.skeleton_model, a.model
    if recipe.finetune.threads > 0:
        torch.set_num_threads(recipe.finetune.threads)
    sim = recipe.sim
    runs = [(t, [sd]) for sd in range(a.seeds) for t in tasks] if a.by_seed else [(t, list(range(a.seeds)))
                                                                                 for t in tasks]
    done = set()
    if a.out and a.out.exists():  # lines already written for this lever and settings: not run again
        for r in read_lines(a.out):
            if r.get("lever") == a.lever and r.get("set") == a.sets and r.get("train_goals") == a.train_goals:
                done.add((r["task"], tuple(r["seeds"])))
    for task, seeds in runs:
        if (task, tuple(seeds)) in done:
            print(f"{a.lever} {task} seeds {seeds}: in {a.out} already", file=sys.stderr)
            continue
        t0 = time.perf_counter()
        out = check_task(task, recipe, seeds, a.episodes, a.test_goals, model, skel, work, a.banks)
        emit({"benchmark": "learning_check", "lever": a.lever, **out, "variant": "sac",
                          "episodes": a.episodes, "recipe": a.recipe,
                          "seeds": seeds, "train_goals": a.train_goals, "test_goals": a.test_goals,
                          "perception": perception,
                          "sizes": {"n_particles": sim.n_particles, "grid": sim.grid, "lqt_points": sim.lqt_points,
                                    "substeps": sim.substeps, "dt": sim.dt, "horizon": sim.horizon},
                          "finetune": {"alpha0": recipe.finetune.alpha0,
                                       "target_entropy": recipe.finetune.target_entropy,
                                       "plain_updates_per_step": recipe.finetune.plain_updates_per_step,
                                       "policy_input": recipe.finetune.policy_input,
                                       "residual": recipe.finetune.residual,
                                       "goal_input": recipe.finetune.goal_input,
                                       "relabel": recipe.finetune.relabel},
                          "set": a.sets, **stamp(), "wall_s": round(time.perf_counter() - t0, 1)}, a.out)
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main()
