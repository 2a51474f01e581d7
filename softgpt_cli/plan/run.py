"""``softgpt plan``: act toward goal shapes by planning with a world model, no training at all.

The planner (plan/mppi.py) runs as one more actor of ``evaluate``: on the bank's test goals
(or on one imported shape), from each goal's own start, beside the references (oracle, the
in-class ceiling, the default program, random actions) and, with ``--policy``, the policy
alone, on the same episodes; it writes the same results (TASK.json, TASK.h5, pictures,
``--video`` MP4s) with a "plan" section: its settings, seconds per real step and per
episode, and its one-step goal-distance error against persistence's.
"""
from __future__ import annotations

import shutil
from pathlib import Path

from softgpt_cli.errors import UserError

PERSISTENCE = "persistence"
"""The --model that predicts no change: the control a planner that uses its model must beat."""


def check_plan_config(cfg, sim) -> None:
    """One UserError for planner settings that cannot plan an episode of ``sim.horizon`` steps."""
    if cfg.horizon > sim.horizon:
        raise UserError(f"plan.horizon = {cfg.horizon} is longer than the episode (sim.horizon = {sim.horizon}); "
                        f"give at most {sim.horizon}")
    if cfg.samples < 1:
        raise UserError(f"plan.samples must be at least 1, got {cfg.samples}")
    if cfg.elites > cfg.samples:
        raise UserError(f"plan.elites = {cfg.elites} is more than plan.samples = {cfg.samples}")


def make_planner(task: str, recipe, model, device: str = "cpu", skeleton: Path | None = None):
    """make(policy or None) -> a Planner on ``model`` (a SoftGPT path, "shipped"/None, or "persistence")
    for ``evaluate(planner=...)``; the models are loaded (and a wrong file refused) at once."""
    from softgpt_cli.finetune.goal_input import goal_surface
    from softgpt_cli.finetune.latent import Perception, SoftGPTDynamics
    from softgpt_cli.sim.programs import scripted_actions
    from softgpt_cli.skeleton.train import load_skeleton_model
    from softgpt_cli.tools.base import FLOOR_BOUND
    from softgpt_cli.world import get_task, get_tool, make_tool
    from softgpt_cli.worldmodel.model import load_softgpt, resolve_skeleton
    from softgpt_cli.worldmodel.shipped import world_model_path
    from softgpt_cli.plan.mppi import Persistence, Planner

    t = get_task(task)
    check_plan_config(recipe.plan, recipe.sim)
    persistence = str(model) == PERSISTENCE
    path = world_model_path(None if persistence else model)  # persistence: the shipped model's perception
    if not path.is_file():
        raise UserError(f"world model {str(path)!r} does not exist; give --model shipped, persistence or a "
                        f"softgpt pretrain checkpoint")
    softgpt, ck = load_softgpt(path, device)
    perceive = Perception(load_skeleton_model(resolve_skeleton(path, ck, skeleton), device), softgpt, device)
    sim = recipe.sim
    tool = make_tool(t.tool, floor_y=FLOOR_BOUND / sim.grid)  # the env's own tool (sim/engine.py)
    pose_fn = tool.pose_fn(tool.action_scale(sim.move_scale, sim.rotate_scale, sim.gap_scale))
    dynamics = Persistence(pose_fn) if persistence else SoftGPTDynamics(softgpt.eval(), t.tool, pose_fn)
    import numpy as np
    start = np.zeros((sim.horizon, get_tool(t.tool).action_dim), np.float32)
    program = scripted_actions(t.name, sim)
    start[:len(program)] = program
    from softgpt_cli import dataformat as fmt
    sha = fmt.file_sha256(path)

    def make(policy):
        if policy is not None and policy.model_sha256 not in (None, sha):
            raise UserError(f"the policy was trained on another world model's perception than {str(path)!r}; "
                            f"plan with the model it was trained with (--model {policy.model_path})")
        return Planner(recipe.plan, sim.horizon, dynamics, perceive, softgpt, start, goal_surface(sim), policy)
    return make


def plan(task: str, out_dir: Path, recipe, seed: int, device: str, model=None, policy: Path | None = None,
         goals: Path | None = None, goal_file: Path | None = None, episodes: int | None = None, envs: int = 1,
         video: int = 0, skeleton: Path | None = None) -> dict:
    """Plan toward ``task``'s test goals (or the shape in ``goal_file``) and evaluate it; the summary."""
    from softgpt_cli import dataformat as fmt
    from softgpt_cli.evaluate.run import evaluate
    from softgpt_cli.sim.goals import bank_or_default, read_bank

    make = make_planner(task, recipe, model, device, skeleton)
    only = None
    if goal_file is not None:  # the shape as a test goal of a copy of the bank, in the output folder
        from softgpt_cli.sim.banks import import_goals
        from softgpt_cli.sim.shape_files import read_solid
        read_solid(Path(goal_file))  # a missing, empty or unreadable shape is refused before anything is written
        src = bank_or_default(task, goals)
        read_bank(src, task, recipe.sim)  # as is a missing bank or one of other sim settings
        out_dir.mkdir(parents=True, exist_ok=True)
        copy = out_dir / "goals.h5"
        if not copy.exists():
            tmp = copy.with_suffix(".h5.part")
            shutil.copyfile(src, tmp)
            tmp.replace(copy)
        import_goals(copy, task, recipe, [goal_file], seed=seed, device=device, picture=False)
        digest = fmt.file_sha256(goal_file)
        only = {g.label for g in read_bank(copy, task).split("test")
                if g.imported and g.source.get("sha256") == digest}
        goals, episodes = copy, episodes or 1
    return evaluate(task, policy, out_dir, recipe, seed, device, episodes, goals=goals, envs=envs,
                    imported=goal_file is not None, video=video, planner=make, only=only)
