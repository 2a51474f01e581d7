"""``softgpt plan``: act toward goal shapes by planning with a world model, no training at all.

The planner (plan/mppi.py) runs as one more actor of ``evaluate``: on the bank's test goals
(or on one imported shape), from each goal's own start, beside the references (oracle, the
in-class ceiling, the default program, random actions) and, with ``--policy``, the policy
alone, on the same episodes; it writes the same results (TASK.json, TASK.h5, pictures,
``--video`` MP4s) with a "plan" section: its settings, seconds per real step and per
episode, and its one-step goal-distance error against persistence's.
"""
from __future__ import annotations

from pathlib import Path

from softgpt_cli.plan.mppi import make_planner

def plan(task: str, out_dir: Path, recipe, seed: int, device: str, model=None, policy: Path | None = None,
         goals: Path | None = None, goal_file: Path | None = None, episodes: int | None = None, envs: int = 1,
         video: int = 0, skeleton: Path | None = None, references: bool = True) -> dict:
    """Plan toward ``task``'s test goals (or the shape in ``goal_file``) and evaluate it (beside the references
    unless ``references`` is False); the summary."""
    from softgpt_cli.evaluate.run import evaluate
    from softgpt_cli.sim.goals import bank_or_default

    make = make_planner(task, recipe, model, device, skeleton)
    only = None
    if goal_file is not None:  # the shape as a test goal of a copy of the bank, in the output folder
        from softgpt_cli.sim.banks import shape_in_copy
        copy, only = shape_in_copy(out_dir, task, recipe, bank_or_default(task, goals), goal_file, seed, device)
        goals, episodes = copy, episodes or 1
    return evaluate(task, policy, out_dir, recipe, seed, device, episodes, references, goals=goals, envs=envs,
                    imported=goal_file is not None, video=video, planner=make, only=only)
