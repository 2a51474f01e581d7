"""Does planning with the world model shape dough? ``softgpt plan`` on the study's goal banks (issue #38).

Per task and seed: the planner (plan/mppi.py, the recipe's [plan] settings) on the first
``--goals`` test goals of the seed's bank (the cpu-study's banks: bank seed = seed, so the
study's policies and references stand beside it), with the oracle, the in-class ceiling, the
default program and random actions on the same episodes; ``--model persistence`` is the control
(a model that predicts no change), ``--policy-dir D`` seeds the samples with D/TASK/seedS/policy.pt
(evaluated alone beside the planner). One JSON line per (task, seed): normalized incremental IoU
of each, seconds of planning per real step and per episode, the one-step goal-distance error of
the model against persistence's, and the machine's load.

    .venv/bin/python benchmarks/plan_check.py --banks runs/lc/banks [--tasks rolling,...] [--seeds 0,1,2]
        [--goals 8] [--model shipped|persistence] [--policy-dir DIR --label full] [--recipe recipes/cpu-study.toml]
        [--work DIR] [--out docs/results/plan/plan_check.jsonl]

``--banks B`` holds B/seedS/TASK.h5 (made if missing, with ``softgpt make-goals --seed S``'s
settings). The work folder keeps each evaluation; a rerun skips the finished ones.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from jsonl import emit, read_lines, stamp  # noqa: E402


def report(lines: list[dict]) -> str:
    """Markdown: per task and row (label), the planner's normalized incremental IoU (mean over the seeds
    it has, per seed in brackets) beside the references on the same episodes, seconds per real step,
    and the one-step goal-distance error of the model against persistence's."""
    import numpy as np
    out = ["| task | planner | seeds | planner | policy alone | default | ceiling | oracle | random | s / step "
           "(load) | 1-step distance error, model / persistence |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    keyed = {}
    for r in lines:
        keyed[(r["task"], r["label"], r["seed"])] = r  # the last line of a (task, label, seed) counts
    for task in sorted({k[0] for k in keyed}):
        for label in sorted({k[1] for k in keyed if k[0] == task}):
            rows = [r for k, r in sorted(keyed.items()) if k[0] == task and k[1] == label]
            m = lambda name: np.mean([r["norm_inc_iou"][name] for r in rows]) if all(  # noqa: E731
                name in r["norm_inc_iou"] for r in rows) else float("nan")
            per = ", ".join(f"{r['norm_inc_iou']['planner']:.3f}" for r in rows)
            e = [r["one_step_distance_error"] for r in rows]
            err = f"{np.mean([x['model'] for x in e]):.5f} / {np.mean([x['persistence'] for x in e]):.5f}"
            secs = f"{np.mean([r['seconds_per_step'] for r in rows]):.2f} ({min(r['load'] for r in rows):.1f}-" \
                   f"{max(r['load'] for r in rows):.1f})"
            pol = f"{m('policy'):.3f}" if np.isfinite(m("policy")) else "-"
            out.append(f"| {task} | {label} | {','.join(str(r['seed']) for r in rows)} | {m('planner'):.3f} ({per}) | "
                       f"{pol} | {m('default'):.3f} | {m('ceiling'):.3f} | {m('oracle'):.3f} | {m('random'):.3f} | "
                       f"{secs} | {err} |")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--banks", type=Path)
    ap.add_argument("--tasks", default="rolling,cutting,gathering,shaping")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--goals", type=int, default=8, help="Test goals per seed (one episode each).")
    ap.add_argument("--model", default="shipped")
    ap.add_argument("--policy-dir", type=Path, help="Seed the planner with DIR/TASK/seedS/policy.pt.")
    ap.add_argument("--label", default=None, help="Name of this row [default: the model, or the policy dir's].")
    ap.add_argument("--recipe", default="recipes/cpu-study.toml")
    ap.add_argument("--envs", type=int, default=1)
    ap.add_argument("--work", type=Path, default=Path("runs/plan_check"))
    ap.add_argument("--out", type=Path)
    ap.add_argument("--set", dest="sets", action="append", default=[])
    ap.add_argument("--report", type=Path, help="Instead: print the markdown table of this JSONL file.")
    a = ap.parse_args()
    if a.report:
        print(report(read_lines(a.report)))
        return

    from softgpt_cli.common import Console
    from softgpt_cli.config import load_recipe
    from softgpt_cli.plan.run import plan
    from softgpt_cli.sim.banks import make_bank

    Console.quiet = True
    recipe = load_recipe(a.recipe, a.sets)
    label = a.label or (a.policy_dir.name if a.policy_dir else a.model)
    have = {(r["label"], r["task"], r["seed"]) for r in read_lines(a.out)} if a.out and a.out.exists() else set()
    for task in a.tasks.split(","):
        for s in (int(x) for x in a.seeds.split(",")):
            bank = a.banks / f"seed{s}" / f"{task}.h5"  # a bank there is used as it is (its test goals)
            if not bank.exists():
                make_bank(bank, task, recipe, seed=s, picture=False)
            out = a.work / label / task / f"seed{s}"
            done = out / f"{task}.json"
            policy = a.policy_dir / task / f"seed{s}" / "policy.pt" if a.policy_dir else None
            t0 = time.perf_counter()
            if done.exists() and (label, task, s) in have:
                print(f"{label} {task} seed {s}: in {a.out} already")
                continue
            if done.exists():  # finished, but its line was not written
                summary = json.loads(done.read_text())
            else:
                summary = plan(task, out, recipe, s, "cpu", model=a.model, policy=policy, goals=bank,
                               episodes=a.goals, envs=a.envs)
            p = summary["plan"]
            emit({
                "benchmark": "plan_check", "label": label, "task": task, "seed": s, "model": a.model,
                "policy": str(policy) if policy else None, "goals": summary["goals"],
                "norm_inc_iou": {k: round(v["mean"]["norm_inc_iou"], 4) for k, v in summary["results"].items()},
                "per_goal": {k: [round(x, 4) for x in v["per_episode"]["norm_inc_iou"]]
                             for k, v in summary["results"].items()},
                "seconds_per_step": p["seconds_per_step"], "seconds_per_episode": p["seconds_per_episode"],
                "one_step_distance_error": p["one_step_distance_error"], "plan": p["config"],
                "kept_policy_share": p.get("kept_policy_share"),
                **stamp(), "wall_s": round(time.perf_counter() - t0, 1)}, a.out)


if __name__ == "__main__":
    main()
