"""Solutions: each goal's optimised action sequence, found once and kept (``softgpt solve``, and the
"solver" reference of ``evaluate`` with ``evaluate.solver``).

Per goal, from the goal's own start, the start sequence (``solve.init``: the default program, the
goal reader's program, or the zero-shot planner's actions; "auto" is made one of the first two for the
bank by :func:`resolved`, as is the "auto" first spread) is optimised by ``solve.method`` (Adam
through the differentiable twin, solve/grad.py, or CEM on the simulator, solve/cem.py). Each goal's
result (actions, loss or score curve, seconds) is written to one JSON per goal as soon as it is
found, so a killed solve continues with the next goal.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import time
from pathlib import Path

import numpy as np

from softgpt_cli.errors import UserError


def solve_key(task: str, recipe, goal, init: np.ndarray, spread=None) -> str:
    """What a goal's solution depends on: the solver's and sim's settings, the goal, the start and (when
    measured) CEM's first spread."""
    d = {"task": task, "solve": recipe.section_hash("solve"), "sim": recipe.section_hash("sim"),
         "goal": hashlib.sha256(np.ascontiguousarray(goal.particles)).hexdigest(),
         "start": hashlib.sha256(np.ascontiguousarray(goal.initial_particles)).hexdigest(),
         "init": hashlib.sha256(np.ascontiguousarray(init, np.float32)).hexdigest()}
    if isinstance(spread, np.ndarray):
        d["spread"] = hashlib.sha256(np.ascontiguousarray(spread, np.float32)).hexdigest()
    blob = json.dumps(d, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _folds_can_fit(n: int) -> bool:
    """Whether ``n`` training goals leave each of the measured spread's held-out folds (finetune/reader.py's
    FOLDS, the largest held out) a goal reader's fit (MIN_GOALS)."""
    from softgpt_cli.finetune.reader import FOLDS, MIN_GOALS
    return n - -(-n // FOLDS) >= MIN_GOALS


def resolved(recipe, bank):
    """The recipe with ``solve.init = "auto"`` and ``solve.spread = "auto"`` made concrete for ``bank``, with a
    log line where the bank is too small: init "reader" where the bank holds enough training goals to fit the
    goal reader (its cross-validation's), else "default"; spread "measured" where the start is the reader's
    and each of its held-out folds leaves a reader enough goals (first_spread), else "fixed". Any other value
    is kept as it is."""
    cfg = recipe.solve
    if "auto" not in (cfg.init, cfg.spread):
        return recipe
    from softgpt_cli.common import log
    from softgpt_cli.finetune.reader import FOLDS, MIN_GOALS
    n = len(bank.split("train"))
    init = cfg.init
    if init == "auto":
        init = "reader" if n >= MIN_GOALS else "default"
        if init == "default":
            log(f"solve.init = 'auto': {str(bank.path)!r} holds {n} training goals, fewer than the goal reader "
                f"needs ({MIN_GOALS}), so the solver starts from the default program")
    spread = cfg.spread
    if spread == "auto":
        spread = "measured" if init == "reader" and _folds_can_fit(n) else "fixed"
        if spread == "fixed" and init == "reader":
            log(f"solve.spread = 'auto': {str(bank.path)!r} holds {n} training goals, too few to hold some out "
                f"of the goal reader's fit ({MIN_GOALS} a fit over {FOLDS} folds), so CEM's first spread is "
                f"solve.noise")
    return dataclasses.replace(recipe, solve=dataclasses.replace(cfg, init=init, spread=spread))


def start_actions(task: str, recipe, bank, goals: list, seed: int, device: str) -> dict[str, np.ndarray]:
    """The sequence (T, A) each goal's optimisation starts from (``solve.init``), by goal label."""
    init = recipe.solve.init
    if init == "default":
        return _default_tables(task, recipe, goals)
    if init == "reader":
        return _read_tables(task, recipe, bank, None, goals, seed)
    return _planned(task, recipe, bank, goals, seed, device)


def _default_tables(task, recipe, goals) -> dict[str, np.ndarray]:
    from softgpt_cli.sim.programs import program_table
    table = program_table(task, recipe.sim)
    return {g.label: table.copy() for g in goals}


def _read_tables(task, recipe, bank, train, goals, seed) -> dict[str, np.ndarray]:
    """Each goal's program as the goal reader reads it (evaluate.references.reader_prior), the reader fitted
    on ``train`` (None: the bank's training goals)."""
    from softgpt_cli.evaluate.references import reader_prior
    prior, goal_vector = reader_prior(task, recipe, bank, seed, train)
    if goal_vector is None:
        raise UserError(f"solve.init = 'reader' fits the goal reader on the bank's training goals, and "
                        f"{str(bank.path)!r} has too few; use solve.init = 'default'")
    return {g.label: np.clip(prior.table_for(goal_vector(g))[:recipe.sim.horizon], -1, 1).astype(np.float32)
            for g in goals}


def first_spread(task: str, recipe, bank, seed: int) -> np.ndarray | float:
    """CEM's first spread around the start (``solve.spread``): a number on every entry ("fixed", or a
    start with no measured error), or (T, A), the RMS of the start's error against the goal's own actions
    over the bank's training goals, the reader's held out fold by fold (finetune/reader.py's FOLDS)."""
    cfg = recipe.solve
    if cfg.spread == "fixed" or cfg.init == "plan":
        return cfg.first_spread()
    from softgpt_cli.finetune.reader import FOLDS
    from softgpt_cli.sim.programs import padded
    from softgpt_cli.world import get_task, get_tool
    A = get_tool(get_task(task).tool).action_dim
    train, truth = [], {}
    for g in bank.split("train"):
        acts = None if g.imported else g.oracle_actions(task, recipe.sim)
        if acts is not None:
            train.append(g)
            truth[g.label] = padded(acts, recipe.sim.horizon, A)
    if cfg.init == "default":
        start = _default_tables(task, recipe, train)
    else:
        from softgpt_cli.finetune.reader import MIN_GOALS
        if not _folds_can_fit(len(train)):  # each fold's reader is fitted on the others
            raise UserError(f"solve.spread = 'measured' fits the goal reader on {FOLDS - 1} of {FOLDS} folds of the "
                            f"bank's training goals, which needs {MIN_GOALS} a fit, and {str(bank.path)!r} holds "
                            f"{len(train)}; use solve.spread = 'fixed'")
        start = {}
        for fold in np.array_split(np.random.default_rng(seed).permutation(len(train)), FOLDS):
            held = set(fold.tolist())
            rest = [g for i, g in enumerate(train) if i not in held]
            start.update(_read_tables(task, recipe, bank, rest, [train[i] for i in fold], seed))
    err = np.stack([start[k] - truth[k] for k in truth])
    return np.maximum(np.sqrt((err ** 2).mean(0)), cfg.min_noise)


def _planned(task, recipe, bank, goals, seed, device) -> dict[str, np.ndarray]:
    """The actions the zero-shot planner (shipped model) takes toward each goal, in the simulator."""
    from softgpt_cli import seeds
    from softgpt_cli.evaluate.episodes import TestEpisode
    from softgpt_cli.plan.mppi import make_planner
    from softgpt_cli.sim.programs import padded
    from softgpt_cli.sim.vec import Scenes
    from softgpt_cli.world import get_task, get_tool
    planner = make_planner(task, recipe, None, device)(None)
    taken: dict[str, list] = {g.label: [] for g in goals}

    def recorder(goal):
        act = planner.episode(goal, seeds.seed("solve", seed=seed, index=goal.index))

        def record(obs, t):
            a = act(obs, t)
            taken[goal.label].append(np.asarray(a, np.float32))
            return a
        return record
    runs = [TestEpisode("plan", recorder(g), g.seed, g, False) for g in goals]
    with Scenes(task, 1, recipe.sim, device, goals=bank.path, split="test") as scenes:  # the model: this process
        scenes.run(runs)
    A = get_tool(get_task(task).tool).action_dim
    return {k: padded(v, recipe.sim.horizon, A) for k, v in taken.items()}


def solver_actor(task: str, found: dict[str, dict]):
    """The "solver" actor of evaluate: each goal's solution replayed (make(goal, seed) -> act)."""
    from softgpt_cli.sim.programs import ActionPolicy
    from softgpt_cli.world import get_task, get_tool
    A = get_tool(get_task(task).tool).action_dim
    return lambda goal, s: ActionPolicy(np.asarray(found[goal.label]["actions"], np.float32), A).act


def solutions(task: str, recipe, bank, goals: list, seed: int, device: str, envs: int, folder: Path) -> dict:
    """Each goal's solution {actions, history, seconds, ...} by label, found (or read back from
    ``folder``, one JSON per goal, when found before with the same settings: a rerun continues)."""
    from softgpt_cli.checkpoint import atomic_write
    from softgpt_cli.common import Console
    from softgpt_cli.world import get_task

    name = get_task(task).name
    recipe = resolved(recipe, bank)
    starts = start_actions(task, recipe, bank, goals, seed, device)
    spread = first_spread(task, recipe, bank, seed) if recipe.solve.method == "cem" else None
    folder.mkdir(parents=True, exist_ok=True)
    found: dict[str, dict] = {}
    cfg = recipe.solve
    with Console.progress() as progress:
        bar = progress.add_task(f"solve {task}", total=len(goals) * cfg.steps())
        for g in goals:
            key = solve_key(task, recipe, g, starts[g.label], spread)
            path = folder / f"{name}_{g.split}_{g.index:06d}.json"
            if path.is_file():
                old = json.loads(path.read_text())
                if old.get("key") == key:  # found before with these settings: kept
                    found[g.label] = old
                    progress.advance(bar, cfg.steps())
                    continue
            t0 = time.perf_counter()

            def report(row, g=g):
                what = f"loss {row['loss']:.4f}" if "loss" in row else f"best {row['best']:.3f}"
                progress.update(bar, advance=1, description=f"solve {task} {g.label}: {what}")
            res = optimise(task, recipe, bank, g, starts[g.label], seed, device, envs, report, spread)
            res = {"key": key, "goal": g.label, "method": cfg.method, "init": cfg.init,
                   **({"first_spread": np.asarray(spread).round(4).tolist()} if spread is not None else {}),
                   "actions": np.asarray(res.pop("actions"), np.float32).round(6).tolist(),
                   "seconds": round(time.perf_counter() - t0, 2), **res}
            res["seconds_per_iteration"] = round(res["seconds"] / cfg.steps(), 3)
            atomic_write(path, json.dumps(res))
            found[g.label] = res
    return found


def optimise(task: str, recipe, bank, goal, start: np.ndarray, seed: int, device: str, envs: int, report,
             spread) -> dict:
    """One goal's optimisation by ``recipe.solve.method``: {actions, history, ...}; CEM's first spread is
    ``spread`` (:func:`first_spread`: a number or (T, A))."""
    from softgpt_cli import seeds
    cfg = recipe.solve
    if cfg.method == "cem":
        from softgpt_cli.sim.vec import Scenes
        from softgpt_cli.solve.cem import cem
        with Scenes(task, envs, recipe.sim, device, goals=bank.path, split="test") as scenes:
            found = cem(scenes, goal, start, cfg, seeds.child(seeds.seed("solve", seed=seed, index=goal.index),
                                                              "solve"), spread, report)
        return polished(task, recipe, goal, found, report) if cfg.polish else found
    from softgpt_cli.solve.grad import adam
    return adam(task, recipe, goal, start, report)


def polished(task: str, recipe, goal, found: dict, report) -> dict:
    """CEM's result ``found`` refined by ``solve.polish`` Adam steps through the twin from its best sequence:
    the better of the two by the score, with both curves (Adam's rows after CEM's, by simulated episodes)."""
    from softgpt_cli.solve.grad import adam
    cfg = recipe.solve
    steps = adam(task, dataclasses.replace(recipe, solve=dataclasses.replace(cfg, iterations=cfg.polish)), goal,
                 found["actions"], report)
    rows = [{**r, "iteration": cfg.iterations + r["iteration"], "episodes": found["episodes"] + r["episodes"],
             "stage": "polish"} for r in steps["history"]]
    best = steps if steps["score"] > found["score"] else found
    return {"actions": best["actions"], "score": best["score"], "history": found["history"] + rows,
            "episodes": found["episodes"] + steps["episodes"], "polish_gain": round(steps["score"] - found["score"], 6)}


def solve_section(cfg, found: dict[str, dict]) -> dict:
    """The results' "solve" section: settings, cost, the machine's load and each goal's solution."""
    return {"solve": {"config": dataclasses.asdict(cfg), "episodes_per_goal": cfg.episodes_per_goal(),
                      "seconds_per_goal": round(float(np.mean([f["seconds"] for f in found.values()])), 2),
                      "load": [round(x, 2) for x in os.getloadavg()], "goals": found}}
