"""Closed-loop goal probe (issue #45 item 2): which input tells a policy the next action on goals no program made.

Per task, on a bank of goals made by actions (``make-goals --source perturbed``): each training goal's
own actions are replayed from its start (its oracle), and at every step t a probe (ridge or RBF kernel
ridge, regularisation and bandwidth chosen by 5-fold cross-validation on the training goals' steps,
finetune/reader.py) learns the oracle's action a_t from a candidate input that compares the goal with

* the episode's start (open loop: what the goal reader reads today, plus the step t), or
* the state at step t (closed loop: the goal against the dough now, plus the tool pose and t).

Held-out: R^2 of the actions on the test goals' own oracle paths, and the probe's worth as a policy:
the probe acts on the test goals in the simulator, reading its input from the real state at every
step (closed loop) or from the start (open loop), scored by the final normalized incremental IoU
beside the replay oracle, the default program and random actions, in the same run. One JSON line per
task; ``--report FILE`` prints the markdown table of a JSONL file.

    .venv/bin/python benchmarks/closed_loop_probe.py --goals runs/cpu-study-3/goals --bank seed0.h5
        [--tasks cutting,...] [--recipe recipes/cpu-study-3.toml] [--out docs/results/anygoal/closed_loop_probe.jsonl]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from jsonl import emit, read_lines, stamp  # noqa: E402

import numpy as np

CANDIDATES = {  # name -> (what the goal is compared with, the goal inputs joined)
    "open loop: moments vs start": ("start", ("moments",)),
    "open loop: moments + views-diff 8x8 vs start": ("start", ("moments", "views-diff")),
    "closed loop: moments vs now": ("now", ("moments",)),
    "closed loop: views-diff 8x8 vs now": ("now", ("views-diff",)),
    "closed loop: moments + views-diff 8x8 vs now": ("now", ("moments", "views-diff")),
    "closed loop: E(g) - E(s) pooled": ("now", ("embedding",)),
    "closed loop: goal head: head(E(g)) - head(E(s))": ("now", ("head",)),
    "closed loop: goal head + E(g) - E(s) pooled": ("now", ("head", "embedding")),
    "closed loop: read program's a_t + E(g) - E(s) pooled": ("now", ("program", "embedding")),
}
"""The goal head's candidates (models/goal_head.md) read the metric's terms from latents alone, as thinking can.
"program" is the goal reader's program (read once per episode from the goal's mass moments against the
start, fitted on the training goals' parameters: evaluate.references.read_program's) at step t: a probe on
it can keep the program where a goal is a program's and correct it from the state where it is not."""
CELLS = 8


def features(kind: tuple, goal, particles: np.ndarray, points: np.ndarray, pose: np.ndarray, t: int, T: int,
             sim, perceive, cache: dict, program=None) -> np.ndarray:
    """A candidate's input at step t: the goal against ``particles`` (the start's or the state's), the
    step as one-hot, and (closed loop) the tool pose. ``program(goal)``: the read program's table (T + 1, A)."""
    from softgpt_cli.finetune.action_reader import pooled
    from softgpt_cli.finetune.goal_input import goal_features
    from softgpt_cli.sim.goals import goal_points
    against, inputs = kind
    parts = []
    for name in inputs:
        if name == "head":  # the goal head's terms of the goal's latent against the state's
            import torch
            key = ("head", goal.label)
            if key not in cache:
                cache[key] = perceive(goal_points(goal, sim))["eps"]
            with torch.no_grad():
                h = perceive.head(torch.as_tensor(np.stack([cache[key], perceive(points)["eps"]]))).numpy()
            parts.append((h[0] - h[1]) / perceive.head.y_std.numpy())  # in the terms' spread
        elif name == "embedding":
            if goal.label not in cache:
                cache[goal.label] = pooled(perceive(goal_points(goal, sim))["eps"], perceive.n_nodes)
            parts.append(cache[goal.label] - pooled(perceive(points)["eps"], perceive.n_nodes))
        elif name == "program":
            key = ("program", goal.label)
            if key not in cache:
                cache[key] = program(goal)
            parts.append(cache[key][min(t, T)])
        else:
            parts.append(goal_features(name, goal.particles, particles, sim.grid, CELLS))
    step = np.zeros(T, np.float32)
    step[min(t, T - 1)] = 1
    parts.append(step)
    if against == "now":
        parts.append(np.asarray(pose, np.float32))
    return np.concatenate(parts).astype(np.float64)


def oracle_paths(task, sim, bank_path, goals, envs: int) -> list[list[dict]]:
    """Per goal, the state before each of its own actions: particles, surface points, tool pose."""
    from softgpt_cli.evaluate.episodes import OraclePath
    from softgpt_cli.sim.vec import Scenes
    runs = [OraclePath(task, sim, g, particles=True) for g in goals]
    with Scenes(task, min(envs, len(runs)), sim, "cpu", goals=bank_path, split="test") as scenes:
        scenes.run(runs)
    return [r.states for r in runs]


def act_with(task, sim, bank_path, goals, probes: dict, envs: int, perceive, program=None) -> dict[str, list[float]]:
    """Each probe as a policy on ``goals``, its input read from the real state at every step (closed
    loop) or from the start (open loop): the final normalized incremental IoU per goal."""
    from softgpt_cli.sim.vec import Episode, Scenes

    class Act(Episode):
        reads = ("particles",)

        def __init__(self, name, goal):
            super().__init__(goal.seed, {"goal": goal})
            self.name, self.goal, self.kind, self.probe = name, goal, CANDIDATES[name], probes[name]
            self.cache, self.score = {}, None

        def start(self, obs, info, extra):
            self.first = self.now = (extra["particles"], obs["points"])

        def act(self, obs, t):
            particles, points = self.now if self.kind[0] == "now" else self.first
            x = features(self.kind, self.goal, particles, points, obs["pose"], t, sim.horizon, sim, perceive,
                         self.cache, program)
            return np.clip(self.probe.predict(x[None])[0], -1, 1).astype(np.float32)

        def record(self, obs, reward, terminated, truncated, info, extra):
            self.now, self.score = (extra["particles"], obs["points"]), float(info["norm_inc_iou"])
            return False
    runs = [Act(name, g) for name in probes for g in goals]
    with Scenes(task, min(envs, len(runs)), sim, "cpu", goals=bank_path, split="test") as scenes:
        scenes.run(runs)
    out: dict[str, list[float]] = {}
    for r in runs:
        out.setdefault(r.name, []).append(r.score)
    return out


def read_table(task, recipe, bank, seed: int):
    """goal -> the goal reader's program table (T + 1, A) (evaluate.references.reader_prior); None where
    the bank is too small to read."""
    from softgpt_cli.evaluate.references import reader_prior
    prior, goal_vector = reader_prior(task, recipe, bank, seed)
    return None if goal_vector is None else (lambda goal: prior.table_for(goal_vector(goal)))


def probe_task(task, recipe, bank_path, perceive, envs: int, seed: int, worth: bool, only=()) -> dict:
    from softgpt_cli.evaluate.episodes import TestEpisode
    from softgpt_cli.evaluate.references import read_program, reference_policies
    from softgpt_cli.finetune.prior import ActionPrior
    from softgpt_cli.finetune.reader import Probe, cross_validated, r2
    from softgpt_cli.sim.goals import read_bank
    from softgpt_cli.sim.vec import Scenes
    from softgpt_cli.world import get_task, get_tool

    name = get_task(task).name
    sim = recipe.sim
    bank = read_bank(bank_path, name, sim)
    train, test = bank.split("train"), [g for g in bank.split("test") if not g.imported]
    T = sim.horizon
    t0 = time.perf_counter()
    paths = {"train": oracle_paths(name, sim, bank_path, train, envs), "test": oracle_paths(name, sim, bank_path,
                                                                                              test, envs)}
    Y = {sp: np.stack([s["action"] for path in paths[sp] for s in path]).astype(np.float64) for sp in paths}
    rng = np.random.default_rng(seed)
    res = {"task": name, "bank": str(bank_path), "bank_seed": bank.settings["seed"], "source":
           bank.settings.get("source"), "noise": bank.settings.get("noise"), "train_goals": len(train),
           "test_goals": len(test), "candidates": {}}
    probes, program = {}, read_table(name, recipe, bank, seed)
    for cand, kind in CANDIDATES.items():
        if only and cand not in only:
            continue
        if "program" in kind[1] and program is None:
            continue
        X = {}
        for sp, goals in (("train", train), ("test", test)):
            cache: dict = {}
            X[sp] = np.stack([features(kind, g, (path[0] if kind[0] == "start" else s)["particles"],
                                       (path[0] if kind[0] == "start" else s)["points"], s["pose"], t, T, sim,
                                       perceive, cache, program)
                              for g, path in zip(goals, paths[sp]) for t, s in enumerate(path)])
        row, best = {"dim": int(X["train"].shape[1])}, None
        for kindname in ("linear", "kernel"):
            hp, cv = cross_validated(kindname, X["train"], Y["train"], rng)
            probe = Probe(kindname, X["train"], Y["train"], **hp)
            held = r2(Y["test"], np.clip(probe.predict(X["test"]), -1, 1))
            row[kindname] = {"cv_r2": round(cv, 3), "hyper": hp, "test_r2": round(float(held.mean()), 3),
                             "test_r2_per_dim": [round(float(v), 3) for v in held]}
            if best is None or cv > best[0]:
                best = (cv, kindname, probe)
        row["chosen"] = best[1]
        probes[cand] = best[2]
        res["candidates"][cand] = row
    res["probe_seconds"] = round(time.perf_counter() - t0, 1)
    if worth:
        t0 = time.perf_counter()
        scores = act_with(name, sim, bank_path, test, probes, envs, perceive, program)
        A = get_tool(get_task(name).tool).action_dim
        refs = reference_policies(A, name, sim, seed, ActionPrior(name, sim, 0.0))
        read = read_program(name, recipe, bank, seed, A)
        if read is not None:
            refs["program"] = read
        runs = [TestEpisode(k, refs[k](g, g.seed), g.seed, g, False, episode=i)
                for k in refs if k in ("oracle", "default", "random", "program") for i, g in enumerate(test)]
        with Scenes(name, min(envs, len(runs)), sim, "cpu", goals=bank_path, split="test") as scenes:
            scenes.run(runs)
        for r in runs:
            scores.setdefault(r.name, []).append(float(r.result()["norm_inc_iou"][-1]))
        res["worth"] = {k: {"mean": round(float(np.mean(v)), 4), "std": round(float(np.std(v)), 4)}
                        for k, v in scores.items()}
        res["worth_seconds"] = round(time.perf_counter() - t0, 1)
    return res


def report(lines: list[dict]) -> str:
    out = []
    for d in lines:
        out += [f"**{d['task']}** ({d['train_goals']} training and {d['test_goals']} test goals, {d['source']} "
                f"sigma {d['noise']}, bank seed {d['bank_seed']}): the oracle's next action from each input",
                "", "| input | numbers | probe (by CV) | held-out R^2 of a_t | worth as a policy |",
                "|---|---|---|---|---|"]
        worth = d.get("worth", {})
        for cand, row in d["candidates"].items():
            w = worth.get(cand, {}).get("mean")
            out.append(f"| {cand} | {row['dim']} | {row['chosen']} | {row[row['chosen']]['test_r2']:.2f} | "
                       f"{'-' if w is None else f'{w:.3f}'} |")
        if worth:
            out += ["", "References on the same test goals: " + ", ".join(
                f"{k} {worth[k]['mean']:.3f}" for k in ("oracle", "program", "default", "random") if k in worth)
                + " (program: the goal reader's program alone)."]
        out.append("")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--goals", type=Path, help="Folder of TASK/BANK (a run's goals/) or of TASK.h5 banks.")
    ap.add_argument("--bank", default="", help="The bank's file name inside TASK/ (e.g. seed0.h5); "
                    "empty: GOALS/TASK.h5.")
    ap.add_argument("--tasks", default="rolling,cutting,gathering,shaping")
    ap.add_argument("--recipe", default="recipes/cpu-study-3.toml")
    ap.add_argument("--worth", action="store_true", help="Also act with each probe in the simulator.")
    ap.add_argument("--envs", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--only", default="", help="Comma-separated candidate names [default: all].")
    ap.add_argument("--out", type=Path)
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
    perceive = Perception.of_model(shipped_model())[0]
    from softgpt_cli.worldmodel.goal_head import load_goal_head
    perceive.head = load_goal_head(shipped_model())[0]
    for task in a.tasks.split(","):
        bank = a.goals / task / a.bank if a.bank else a.goals / f"{task}.h5"
        only = [c for c in a.only.split(",") if c]
        emit({**probe_task(task, recipe, bank, perceive, a.envs, a.seed, a.worth, only), **stamp()}, a.out)


if __name__ == "__main__":
    main()
