"""``softgpt solve``: optimise each test goal's open-loop action sequence on the simulator, then score it.

The goals: a bank's test goals, its imported ones, or one shape file added to a copy of the bank, as
``softgpt plan --goal`` does. Each goal's solution (solve/solutions.py) is kept in
``OUT/solve/TASK_SPLIT_INDEX.json``, so a killed solve continues with the next goal. The
sequences found are then replayed in the simulator as the actor "solver" of ``evaluate``, beside the
references (oracle, ceiling, default program, random), into the same results files as evaluate
(TASK.json with a "solve" section: settings, per goal the actions, curve and seconds).
"""
from __future__ import annotations

from pathlib import Path

from softgpt_cli.errors import UserError


def solve(task: str, out_dir: Path, recipe, seed: int, device: str, goals: Path | None = None,
          imported: bool = False, goal_file: Path | None = None, episodes: int | None = None, envs: int = 1,
          video: int = 0) -> dict:
    """Solve ``task``'s test goals (or the shape in ``goal_file``) and evaluate the solutions; the summary."""
    from softgpt_cli.evaluate.run import evaluate
    from softgpt_cli.sim.engine import init_taichi
    from softgpt_cli.sim.goals import bank_or_default, read_bank
    from softgpt_cli.solve.solutions import resolved, solutions, solve_section, solver_actor

    src = bank_or_default(task, goals)
    bank = read_bank(src, task, recipe.sim)  # a missing bank, or one of other sim settings: one line
    only = None
    if goal_file is not None:  # the shape as a test goal of a copy of the bank in the output folder
        from softgpt_cli.sim.banks import shape_in_copy
        copy, only = shape_in_copy(out_dir, task, recipe, src, goal_file, seed, device)
        bank = read_bank(copy, task, recipe.sim)
        imported = True
    chosen = [g for g in bank.split("test") if g.imported == imported and (only is None or g.label in only)]
    if not chosen:
        raise UserError(f"{str(bank.path)!r} holds no {'imported ' if imported else ''}test goals"
                        + (f"; add one with softgpt make-goals --task {task} --from FILE" if imported else ""))
    n = min(episodes or len(chosen), len(chosen))
    chosen = chosen[:n]
    init_taichi(device, recipe.sim.deterministic, recipe.sim.threads)
    recipe = resolved(recipe, bank)  # solve.init "auto": the init this bank gets, in the results' settings
    found = solutions(task, recipe, bank, chosen, seed, device, envs, out_dir / "solve")
    return evaluate(task, None, out_dir, recipe, seed, device, n, goals=bank.path, envs=envs, imported=imported,
                    video=video, only={g.label for g in chosen}, actors={"solver": solver_actor(task, found)},
                    extra=solve_section(recipe.solve, found))
