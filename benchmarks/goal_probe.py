"""Goal probe (issue #35): how well each candidate goal input tells a task's goals apart.

Per task, on a goal bank's training goals (>= 96) and held-out test goals (>= 32): each
candidate goal input (finetune/goal_input.py, and E(g) pooled or per node) is read by a
linear probe (ridge) and a non-linear one (RBF kernel ridge; finetune/reader.py), each with its
regularisation (and bandwidth) chosen by 5-fold cross-validation on the training goals alone, to predict
the goal's program parameters (sim/programs.py). Prints held-out R^2 per parameter.

With ``--sensitivity 0.05,0.1,0.2``, how precisely a reader must read: each test goal's own
program run with its parameters perturbed by Gaussian noise of that share of each range (all
parameters at once per level, then each parameter alone at the middle level), clipped to the
ranges, beside the references. Where the dough's response is chaotic in a parameter, a small
reading error costs much of the score, which bounds what any goal input can be worth.

With ``--worth``, the probe's worth in the metric's own units: each test goal's program
run with the parameters the candidate's probe (the one cross-validation chose) reads from
its goal input, scored like a policy (normalized incremental IoU of the final state, the
goal's own start), beside the oracle, the in-class ceiling, the default program and random
actions on the same test goals, in the same run. One JSON line per task.

    .venv/bin/python benchmarks/goal_probe.py --goals runs/probe/goals [--tasks cutting,...]
        [--recipe recipes/cpu-study.toml] [--worth] [--envs 2] [--out docs/results/learn/goal_probe.jsonl]

Make the banks first, e.g. ``softgpt make-goals --task all --recipe recipes/cpu-study.toml
--set goals.train=96 --set goals.test=32 --seed 53 -o runs/probe/goals``.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from jsonl import emit, read_lines, stamp  # noqa: E402

import numpy as np

CANDIDATES = {  # name -> the goal input kinds it joins, each with its pooled cells (None: no grid)
    "E(g) pooled": [("embedding-pooled", None)],
    "E(g) nodes": [("embedding-nodes", None)],
    "occupancy 16^3": [("occupancy", 16)],
    "height 16x16": [("height", 16)],
    "height-diff 8x8": [("height-diff", 8)],
    "height-diff 16x16": [("height-diff", 16)],
    "views-diff 8x8": [("views-diff", 8)],
    "views-diff 16x16": [("views-diff", 16)],
    "views-diff 32x32": [("views-diff", 32)],
    "moments": [("moments", None)],
    "moments + views-diff 8x8": [("moments", None), ("views-diff", 8)],
    "profiles": [("profiles", None)],
    "moments + profiles": [("moments", None), ("profiles", None)],
}


# ---------------------------------------------------------------- features
def features(goals, kinds, sim, perceive) -> np.ndarray:
    """(N, d) standardisable features: the kinds' own features side by side."""
    return np.concatenate([_features(goals, kind, cells, sim, perceive) for kind, cells in kinds], 1)


def _features(goals, kind: str, cells, sim, perceive) -> np.ndarray:
    from softgpt_cli.finetune.goal_input import goal_features
    from softgpt_cli.sim.goals import goal_points
    from softgpt_cli.sim.metrics import mass_grid, occupancy
    rows = []
    for g in goals:
        if kind.startswith("embedding"):
            eps = perceive(goal_points(g, sim))["eps"]
            if kind == "embedding-pooled":
                x = eps.reshape(perceive.n_nodes, -1)
                eps = np.concatenate([x.mean(0), x.max(0)])
            rows.append(eps)
        elif kind == "occupancy":
            occ = occupancy(mass_grid(g.particles, sim.grid)).astype(np.float32)
            k = sim.grid // cells
            rows.append(occ.reshape(cells, k, cells, k, cells, k).mean((1, 3, 5)).ravel())
        else:
            rows.append(goal_features(kind, g.particles, g.initial_particles, sim.grid, cells))
    return np.stack(rows).astype(np.float64)


# ---------------------------------------------------------------- worth
def run_programs(task, sim, bank_path, test, params_by_name: dict, residual: float, envs: int, seed: int):
    """normalized incremental IoU of the final state per test goal, per named program set and reference."""
    from softgpt_cli import seeds
    from softgpt_cli.evaluate.episodes import TestEpisode
    from softgpt_cli.evaluate.references import reference_policies
    from softgpt_cli.sim.programs import scripted_policy
    from softgpt_cli.sim.vec import Scenes
    from softgpt_cli.world import get_task, get_tool

    from softgpt_cli.finetune.prior import ActionPrior
    refs = reference_policies(get_tool(get_task(task).tool).action_dim, task, sim, seed,
                              ActionPrior(task, sim, residual))
    runs = []
    for i, g in enumerate(test):
        s = seeds.seed("evaluate", seed=seed, episode=i)
        for name, make in refs.items():
            runs.append(TestEpisode(name, make(g, s), s, g, False, episode=i))
        for name, params in params_by_name.items():
            runs.append(TestEpisode(name, scripted_policy(task, sim, params[i]).act, s, g, False, episode=i))
    with Scenes(task, min(envs, len(runs)), sim, "cpu", goals=bank_path, split="test") as scenes:
        scenes.run(runs)
    out: dict[str, list[float]] = {}
    for ep in runs:
        out.setdefault(ep.name, []).append(float(ep.result()["norm_inc_iou"][-1]))
    return out


def probe_task(task, recipe, bank_path, perceive, worth: bool, envs: int, seed: int, only=()) -> dict:
    from softgpt_cli.finetune.reader import GRIDS, Probe, cross_validated, r2
    from softgpt_cli.sim.goals import read_bank
    from softgpt_cli.sim.programs import PARAM_RANGES
    from softgpt_cli.world import get_task

    name = get_task(task).name
    bank = read_bank(bank_path, name, recipe.sim)
    train, test = bank.split("train"), [g for g in bank.split("test") if not g.imported]
    keys = list(PARAM_RANGES[name])
    Y = np.array([[g.params[k] for k in keys] for g in train])
    Yt = np.array([[g.params[k] for k in keys] for g in test])
    lo = np.array([PARAM_RANGES[name][k][0] for k in keys])
    hi = np.array([PARAM_RANGES[name][k][1] for k in keys])
    rng = np.random.default_rng(seed)
    result = {"task": name, "train_goals": len(train), "test_goals": len(test), "bank": str(bank_path),
              "bank_seed": bank.settings["seed"], "params": keys, "candidates": {}}
    chosen_params = {}
    t0 = time.perf_counter()
    for cand, kinds in CANDIDATES.items():
        if only and cand not in only:
            continue
        X = features(train, kinds, recipe.sim, perceive)
        Xt = features(test, kinds, recipe.sim, perceive)
        row, best = {"dim": int(X.shape[1])}, None
        for probe in GRIDS:
            hp, cv = cross_validated(probe, X, Y, rng)
            P = np.clip(Probe(probe, X, Y, **hp).predict(Xt), lo, hi)
            row[probe] = {"cv_r2": round(cv, 3), "hyper": hp,
                          "test_r2": {k: round(float(v), 3) for k, v in zip(keys, r2(Yt, P))}}
            if best is None or cv > best[0]:
                best = (cv, probe, P)
        row["chosen"] = best[1]
        chosen_params[cand] = [dict(zip(keys, map(float, p))) for p in best[2]]
        result["candidates"][cand] = row
    result["probe_seconds"] = round(time.perf_counter() - t0, 1)
    if worth:
        t0 = time.perf_counter()
        scores = run_programs(name, recipe.sim, bank_path, test, chosen_params, recipe.finetune.residual, envs, seed)
        result["worth"] = {k: {"mean": round(float(np.mean(v)), 4), "std": round(float(np.std(v)), 4)}
                           for k, v in scores.items()}
        result["worth_seconds"] = round(time.perf_counter() - t0, 1)
    return result


def sensitivity(task, recipe, bank_path, levels: list[float], envs: int, seed: int) -> dict:
    """Worth of each test goal's own program under reading noise (module docstring), one JSON line."""
    from softgpt_cli.sim.goals import read_bank
    from softgpt_cli.sim.programs import PARAM_RANGES
    from softgpt_cli.world import get_task

    name = get_task(task).name
    bank = read_bank(bank_path, name, recipe.sim)
    test = [g for g in bank.split("test") if not g.imported]
    ranges = PARAM_RANGES[name]
    rng = np.random.default_rng(seed)

    def noisy(level: float, only: str | None = None) -> list[dict]:
        out = []
        for g in test:
            z = rng.standard_normal(len(ranges))
            out.append({k: float(np.clip(g.params[k] + (level * (hi - lo) * z[j] if only in (None, k) else 0.0),
                                         lo, hi)) for j, (k, (lo, hi)) in enumerate(ranges.items())})
        return out

    sets = {f"noise {lv:g}": noisy(lv) for lv in levels}
    mid = levels[len(levels) // 2]
    sets.update({f"noise {mid:g} on {k} alone": noisy(mid, k) for k in ranges})
    t0 = time.perf_counter()
    scores = run_programs(name, recipe.sim, bank_path, test, sets, recipe.finetune.residual, envs, seed)
    worth = {k: {"mean": round(float(np.mean(v)), 4), "std": round(float(np.std(v)), 4)} for k, v in scores.items()}
    return {"task": name, "test_goals": len(test), "bank": str(bank_path), "bank_seed": bank.settings["seed"],
            "levels": levels, "sensitivity": worth, "seconds": round(time.perf_counter() - t0, 1)}


def report(lines: list[dict]) -> str:
    """Markdown tables of probe lines: held-out R^2 per parameter (the probe cross-validation chose), and
    the worth of each candidate beside the references, per task."""
    out = []
    for d in lines:
        if "sensitivity" in d:
            sens = d["sensitivity"]
            out += [f"**{d['task']}** ({d['test_goals']} test goals, bank seed {d['bank_seed']}): the goal's own "
                    "program with its parameters read with noise (sd as a share of each range)", "",
                    "| parameters | worth |", "|---|---|"]
            out += [f"| {k} | {v['mean']:.3f} +- {v['std']:.3f} |" for k, v in sens.items()] + [""]
            continue
        keys = d["params"]
        out += [f"**{d['task']}** ({d['train_goals']} training and {d['test_goals']} test goals, bank seed "
                f"{d['bank_seed']}): held-out R^2 per parameter",
                "", "| goal input | numbers | probe (by CV) | " + " | ".join(keys) + " | worth |",
                "|---|---|---|" + "---|" * len(keys) + "---|"]
        worth = d.get("worth", {})
        for cand, row in d["candidates"].items():
            r2s = row[row["chosen"]]["test_r2"]
            w = worth.get(cand, {}).get("mean")
            out.append(f"| {cand} | {row['dim']} | {row['chosen']} | " + " | ".join(f"{r2s[k]:.2f}" for k in keys)
                       + f" | {'-' if w is None else f'{w:.3f}'} |")
        if worth:
            refs = ", ".join(f"{k} {worth[k]['mean']:.3f}" for k in ("oracle", "ceiling", "default", "random")
                             if k in worth)
            out += ["", f"References on the same test goals: {refs}."]
        out.append("")
    return "\n".join(out)


def noise_levels(text: str) -> list[float]:
    """--sensitivity's value: comma-separated shares of each parameter's range, each in (0, 1]."""
    try:
        levels = [float(x) for x in text.split(",")]
    except ValueError:
        levels = []
    if not levels or not all(0 < x <= 1 for x in levels):
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of noise levels in (0, 1]")
    return levels


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--goals", type=Path, help="Folder of the TASK.h5 goal banks.")
    ap.add_argument("--tasks", default="rolling,cutting,gathering,shaping")
    ap.add_argument("--recipe", default="recipes/cpu-study.toml")
    ap.add_argument("--worth", action="store_true", help="Also run the programs with the probes' parameters.")
    ap.add_argument("--sensitivity", type=noise_levels, default=[],
                    help="Instead of the probe: comma-separated noise levels, each in (0, 1].")
    ap.add_argument("--envs", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0, help="Cross-validation folds and evaluation episode seeds.")
    ap.add_argument("--only", default="", help="Comma-separated candidate names [default: all of CANDIDATES].")
    ap.add_argument("--out", type=Path, help="Append each task's JSON line to this file too.")
    ap.add_argument("--report", type=Path, help="Instead: print the markdown tables of this JSONL file.")
    a = ap.parse_args()
    if a.report:
        print(report(read_lines(a.report)))
        return

    import torch
    from softgpt_cli.common import Console
    from softgpt_cli.config import load_recipe
    from softgpt_cli.finetune.latent import Perception
    from softgpt_cli.sim.engine import init_taichi
    from softgpt_cli.worldmodel.shipped import shipped_model

    Console.quiet = True
    torch.set_num_threads(1)
    recipe = load_recipe(a.recipe, [])
    init_taichi("cpu", recipe.sim.deterministic, recipe.sim.threads)
    if a.sensitivity:  # the programs alone: no goal input to perceive
        for task in a.tasks.split(","):
            emit({**sensitivity(task, recipe, a.goals / f"{task}.h5", a.sensitivity, a.envs, a.seed), **stamp()},
                 a.out)
        return
    perceive = Perception.of_model(shipped_model())[0]
    for task in a.tasks.split(","):
        res = probe_task(task, recipe, a.goals / f"{task}.h5", perceive, a.worth, a.envs, a.seed,
                         [c for c in a.only.split(",") if c])
        emit({**res, **stamp()}, a.out)


if __name__ == "__main__":
    main()
