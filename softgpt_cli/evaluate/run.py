"""Evaluate policies on a task's test goals: metrics per episode, references, snapshots, a results file.

Every evaluation runs on the test goals of the task's goal bank (seeds disjoint
from the training goals'), each episode from the goal's own start: the policy under
test, conditioned on E(g), and three references on the same episodes:

* ``oracle``: the replay of the actions that made the goal (its own program, perturbed or not, or a
  demonstration's: ``Goal.oracle_actions``), which reaches it by construction;
* ``default``: the task's default program, not adapted to the goal;
* ``random``: uniform random actions (the floor);
* ``solver`` (with ``evaluate.solver``): ``softgpt solve``'s solution for the goal, replayed;
* ``ceiling``: the oracle's actions projected onto the policy's action parameterisation
  (``finetune.prior.ActionPrior.project``: what a policy on the residual could reach at best);
* ``prior``: for a policy whose residual sits on the goal's program as its goal reader reads it
  (``finetune.prior = "reader"``), that program alone (the residual's starting point).

By default the test goals are the programs' ones; ``imported`` takes the bank's imported goals
(``make-goals --from``) instead. An imported goal has no program, so it has no oracle: the
summary names the reference as absent (``absent``) instead of giving it a number.

Results go to ``{task}.json`` (summary) and ``{task}.h5`` (kind ``evaluation``,
per-step metrics), plus ``{task}_snapshots.png``, ``{task}_goals.png`` (target and achieved
shape side by side) and, with ``video`` N, ``{task}_videos/episode_NNN.mp4`` for the first N.
"""
from __future__ import annotations

import json
import time
from dataclasses import replace
from pathlib import Path
from typing import Callable

import numpy as np

from softgpt_cli import dataformat as fmt
from softgpt_cli import seeds
from softgpt_cli.checkpoint import atomic_write
from softgpt_cli.common import Console, evenly_spaced, warn
from softgpt_cli.config import Recipe
from softgpt_cli.errors import UserError
from softgpt_cli.evaluate.episodes import Actor, TestEpisode, summarise
from softgpt_cli.evaluate.references import PROGRAM_REFERENCES, read_program, recipe_prior, reference_policies
from softgpt_cli.sim.metrics import METRICS
from softgpt_cli.world import get_task, get_tool

SNAPSHOT_FRAMES = 5
SIDE_BY_SIDE = 4
"""Goals shown target beside achieved in TASK_goals.png (the first distinct ones)."""
ORACLE_MIN = 0.9
"""The oracle must reach this normalized incremental IoU on average, or the goals are not reproducible."""


def evaluate(task: str, policy_path: Path | None, out_dir: Path, recipe: Recipe, seed: int,
             device: str, episodes: int | None = None, references: bool = True, goals: Path | None = None,
             envs: int = 1, imported: bool = False, video: int = 0, planner=None, only=None, actors=None,
             extra: dict | None = None) -> dict:
    """Evaluate ``policy_path`` (and the references) on ``task``'s test goals; returns the summary.

    ``planner``: make_planner(policy or None) -> a ``plan.mppi.Planner`` evaluated as "planner"
    beside the policy and the references (``softgpt plan``), seeded by the policy when one is given;
    ``only``: the labels of the test goals to use (default: all of the kind ``imported`` picks).
    ``actors``: more actors by name, each ``make(goal, episode_seed) -> act`` (``softgpt solve``'s
    "solver"), watched like a planner; ``extra``: sections added to the summary.
    ``goals``: the goal bank (default: the one the policy was trained with, else the task's
    file in datasets/goals); its sim settings must be the policy's (or the recipe's).
    ``envs`` scenes run the (independent) test episodes in parallel; the results do not depend on it.
    ``imported``: the bank's imported test goals instead of the programs'; ``video``: an MP4 of each
    of the first ``video`` episodes of the policy (without one: of each reference).
    The policy acts on ``finetune.threads`` torch threads, as it was trained: float rounding
    depends on the thread count, so the results do not depend on what ran before in the process.
    """
    from softgpt_cli.common import torch_threads

    with torch_threads(recipe.finetune.threads):
        return _evaluate(task, policy_path, out_dir, recipe, seed, device, episodes, references, goals, envs,
                         imported, video, planner, only, actors or {}, extra or {})


def _evaluate(task, policy_path, out_dir, recipe, seed, device, episodes, references, goals, envs, imported,
              video, planner=None, only=None, actors=None, extra=None) -> dict:
    from softgpt_cli.sim.vec import check_envs
    from softgpt_cli.sim.goals import bank_or_default
    from softgpt_cli.sim.vec import Scenes
    from softgpt_cli.sim.goals import read_bank

    get_task(task)
    check_envs(envs)
    n = episodes or recipe.evaluate.episodes
    episode_seeds = [seeds.seed("evaluate", seed=seed, episode=i) for i in range(n)]
    policies: dict[str, Callable[[object, int], Actor]] = {}
    parents, meta, sim_cfg, policy = [], {}, recipe.sim, None
    if policy_path is not None:
        from softgpt_cli.finetune.policy import load_policy
        policy = load_policy(policy_path, device)  # before Taichi starts: a wrong file is refused at once
        if policy.task != task:
            raise UserError(f"{str(policy_path)!r} is a policy for {policy.task!r}, not {task!r}")
        sim_cfg = policy.sim
        if goals is None and policy.goals_path and Path(policy.goals_path).is_file():
            goals = Path(policy.goals_path)

        def conditioned(goal, episode_seed) -> Actor:
            g = policy.goal_vector(goal)  # per episode: scenes run goals side by side
            return lambda obs, t: policy.act(obs, t, goal=g)
        policies["policy"] = conditioned
        parents = [policy_path]
        meta = {"variant": policy.variant, "residual": policy.prior.scale}  # the action prior it acts through
    bank = read_bank(bank_or_default(task, goals), task, sim_cfg)  # refuses a bank of other sim settings
    bank_goals = [g for g in bank.split("test") if g.imported == imported and (only is None or g.label in only)]
    if not bank_goals:
        raise UserError(f"{str(bank.path)!r} holds no {'imported ' if imported else ''}test goals"
                        + (f"; add one with softgpt make-goals --task {task} --from FILE" if imported else ""))
    if planner is not None:
        planner = planner(policy)  # after the policy and the bank: a wrong file is refused first
        policies["planner"] = planner.episode
    policies.update(actors or {})
    if policy_path is not None:  # every input is good: warn of other physics than the world model's, once
        from softgpt_cli.worldmodel.shipped import check_sim
        check_sim(policy.model_sim, sim_cfg, policy.model_path)
    from softgpt_cli.sim.engine import init_taichi
    from softgpt_cli.sim.render import render_sequence
    init_taichi(device, sim_cfg.deterministic, sim_cfg.threads)
    parents.append(bank.path)
    test_goals = [bank_goals[i % len(bank_goals)] for i in range(n)]
    if references or not policies:  # the ceiling on the policy's own prior, else the recipe's
        prior, goal_vector = (policy.prior, policy.goal_vector) if policy is not None else \
            recipe_prior(task, recipe, bank, seed)
        action_dim = get_tool(get_task(task).tool).action_dim
        policies.update(reference_policies(action_dim, task, sim_cfg, seed, prior, goal_vector,
                                           policy.perceive if policy is not None else None))
        if references and policy is None and recipe.finetune.prior == "actions":
            program = read_program(task, replace(recipe, sim=sim_cfg), bank, seed, action_dim)
            if program is not None:  # the open-loop program a closed-loop policy must beat
                policies["program"] = program
        if recipe.evaluate.solver and "solver" not in policies:  # the physics' own answer (softgpt solve)
            from softgpt_cli.solve.solutions import resolved, solutions, solve_section, solver_actor
            distinct = list({g.label: g for g in test_goals}.values())
            solving = resolved(replace(recipe, sim=sim_cfg), bank)  # solve.init "auto": this bank's
            found = solutions(task, solving, bank, distinct, seed, device, envs, out_dir / "solve")
            policies["solver"] = solver_actor(task, found)
            extra = {**(extra or {}), **solve_section(solving.solve, found)}
    out_dir.mkdir(parents=True, exist_ok=True)
    # the episodes filmed and shown: the planner's, else the policy's, else every reference's
    watched = ["planner"] if planner is not None else list(actors) if actors else \
        ["policy"] if "policy" in policies else list(policies)
    # every (policy, test episode) is independent: one list, run B at a time; no oracle for an imported goal
    runs = []
    for name, make in policies.items():
        eps = [(i, s, g) for i, (s, g) in enumerate(zip(episode_seeds, test_goals))
               if not (name in PROGRAM_REFERENCES and g.imported)]
        for j, (i, s, g) in enumerate(eps):
            keep = j == 0 or (name in watched and i < max(video, SIDE_BY_SIDE))
            runs.append(TestEpisode(name, make(g, s), s, g, keep, episode=i, film=name in watched and i < video))
    t0 = time.perf_counter()
    with Scenes(task, min(envs, len(runs)), sim_cfg, device, goals=bank.path, split="test") as scenes, \
            Console.progress() as progress:  # step-level, over every policy's test episodes
        bar = progress.add_task(f"evaluate {task}", total=len(runs) * sim_cfg.horizon)
        Console.progress_note(0, len(runs), "test episodes")
        scenes.run(runs, lambda ep: progress.advance(bar))
        progress.update(bar, completed=len(runs) * sim_cfg.horizon)  # episodes may end early
    all_eps = {name: [ep.result() for ep in runs if ep.name == name] for name in policies}
    all_eps = {name: eps for name, eps in all_eps.items() if eps}
    results = {name: summarise(eps) for name, eps in all_eps.items()}
    for name, eps in all_eps.items():
        results[name]["goals"] = [e["goal"].label for e in eps]
    absent = {name: f"imported goals carry no program, so there is no {name} to compare with"
              for name in PROGRAM_REFERENCES if imported and name in policies}
    watched = [name for name in watched if name in all_eps]
    if "oracle" in results and results["oracle"]["mean"]["norm_inc_iou"] < ORACLE_MIN:
        warn(f"{task}: the oracle (each goal's own program) reaches only "
             f"{results['oracle']['mean']['norm_inc_iou']:.3f} normalized incremental IoU (< {ORACLE_MIN}); "
             f"the goals are not reproducible at these settings (sim.deterministic=true makes them so)")
    if "ceiling" in policies:
        meta = {**meta, "ceiling_residual": prior.scale,
                "ceiling_prior": "reader" if prior.J is not None else "default"}
    summary = {"task": task, "policy": str(policy_path) if policy_path else None, **meta,
               "parents": fmt.parent_record(parents), "seeds": episode_seeds, "episodes": n,
               "goals": [g.label for g in test_goals],
               "results": results, "absent": absent, "seconds": round(time.perf_counter() - t0, 2)}
    if planner is not None:
        summary["plan"] = planner.summary()
    summary.update(extra or {})
    frames_by_policy = {k: v[0]["frames"] for k, v in all_eps.items()}
    snapshots = out_dir / f"{task}_snapshots.png"
    tool = get_task(task).tool
    _snapshots(render_sequence, frames_by_policy, tool, snapshots, task)
    summary["snapshots"] = str(snapshots)
    shown = [e for name in watched[:1] for e in all_eps[name] if e["frames"]]
    summary["goals_picture"] = str(_side_by_side(shown, tool, out_dir / f"{task}_goals.png", watched[0]))
    filmed = [e for name in watched for e in all_eps[name] if e["episode"] < video]
    summary["videos"] = [str(p) for p in _videos(filmed, tool, out_dir / f"{task}_videos", len(watched) > 1)]
    _write_results(out_dir, task, summary, all_eps, recipe, seed, parents)  # the JSON last: it marks done
    return summary


def _write_results(out_dir, task, summary, all_eps, recipe, seed, parents) -> None:
    """The summary as JSON (atomically) and every step's metrics as an evaluation file."""
    h5 = out_dir / f"{task}.h5"
    w = fmt.DatasetWriter(h5, "evaluation", recipe.to_json(), seed, fmt.parent_record(parents),
                          {"task": task, "seeds": summary["seeds"]}, overwrite=True)
    for name, eps in all_eps.items():
        for e in eps:
            w.write_episode(task, name, {k: e[k] for k in (*METRICS, "reward")}, {"seed": e["seed"]})
    w.finalize()
    js = out_dir / f"{task}.json"
    atomic_write(js, json.dumps(summary, indent=1))


def _side_by_side(episodes: list[dict], tool: str, path: Path, name: str) -> Path:
    """Per distinct goal (the first SIDE_BY_SIDE), its target beside the state ``name`` reached, and both
    seen from above."""
    from softgpt_cli.sim.render import render_grid

    rows, titles, seen = [], [], set()
    for e in episodes:
        goal = e["goal"]
        if goal.label in seen or len(rows) == SIDE_BY_SIDE:
            continue
        seen.add(goal.label)
        final = e["frames"][-1][0]
        rows.append([(goal.particles, None), e["frames"][-1], (final, None, goal.particles, True)])
        reached = f"{name}: IoU {e['iou'][-1]:.2f}, norm. inc. {e['norm_inc_iou'][-1]:.2f}"
        titles.append([f"target {goal.label}", reached, "from above (grey: the target)"])
    return render_grid(rows, tool, path, titles)


def _videos(episodes: list[dict], tool: str, folder: Path, name_of: bool) -> list[Path]:
    """An MP4 (or GIF) per episode: every LQT point of every step (sim.lqt_points frames a step), framed on
    the dough, the tool as a solid, and the goal as a faint overlay."""
    from softgpt_cli.sim.render import FILM_FPS, film_frames, write_video

    out = []
    for e in episodes:
        frames = e["film"] or e["frames"]
        per_step = max(1, (len(frames) - 1) // max(1, len(e["frames"]) - 1))
        label = f"{e['name']} on {e['goal'].label}"
        images = film_frames(frames, tool, ghost=e["goal"].particles,
                             titles=[f"{label}, step {(k + per_step - 1) // per_step}" for k in range(len(frames))])
        stem = f"{e['name']}_" if name_of else ""
        out.append(write_video(images, folder / f"{stem}episode_{e['episode']:03d}.mp4", fps=FILM_FPS))
    return out


def _snapshots(render_sequence, frames_by_policy: dict, tool: str, path: Path, task: str) -> None:
    """One row of sequential snapshots per policy, like the paper's snapshots figure."""
    from PIL import Image

    rows = []
    for name, frames in frames_by_policy.items():
        idx = evenly_spaced(len(frames), SNAPSHOT_FRAMES)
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
    from rich.table import Table

    from softgpt_cli.console import table_console

    table = Table(title=f"{summary['task']}: final state over {summary['episodes']} test episodes (mean ± std)")
    table.add_column("policy")
    for m in (*METRICS, "return"):
        table.add_column(m, justify="right")
    for name, res in summary["results"].items():
        table.add_row(name, *[f"{res['mean'][m]:.3f} ± {res['std'][m]:.3f}" for m in (*METRICS, "return")])
    absent = summary.get("absent", {})
    for name in absent:
        table.add_row(name, "absent", *[""] * len(METRICS))
    table_console().print(table)
    for name, why in absent.items():
        table_console().print(f"{name}: absent: {why}")


def newest_policy(task: str, root: Path = Path("runs")) -> Path | None:
    """The newest finetuned policy for ``task`` under the default run folder (full preferred)."""
    found = sorted(root.glob(f"**/finetune/{task}/*/*/policy.pt"), key=lambda p: p.stat().st_mtime)
    full = [p for p in found if p.parent.parent.name == "full"]
    return (full or found or [None])[-1]
