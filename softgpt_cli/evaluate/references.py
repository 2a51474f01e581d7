"""The references every policy is measured beside (evaluate/run.py's docstring says what each is)."""
from __future__ import annotations

from typing import TYPE_CHECKING, Callable

import numpy as np

from softgpt_cli import seeds
from softgpt_cli.common import warn
from softgpt_cli.evaluate.episodes import Actor

if TYPE_CHECKING:
    from softgpt_cli.config import Recipe

REFERENCES = ("oracle", "default", "random", "ceiling")  # + "solver" with evaluate.solver, "program" (below)
"""The reference policies evaluated beside a policy (the module's docstring says what each is)."""
PROGRAM_REFERENCES = ("oracle", "ceiling")
"""The references that run a goal's own program: absent for an imported goal."""


def reference_policies(action_dim: int, task: str, sim_cfg, seed: int, prior,
                       goal_vector=None, perceive=None) -> dict[str, Callable[[object, int], Actor]]:
    """Per (goal, episode seed), an actor of each reference: the goal's own program, the default
    program, random actions (from the episode's own generator: scores do not depend on --envs),
    and the goal's program projected onto a policy on the action ``prior`` (finetune.prior; for a
    prior that reads the goal input, read by ``goal_vector(goal)``, and then also "prior": that alone;
    for a closed-loop prior, "prior" is its action reader acting alone, on ``perceive``'s latents)."""
    from softgpt_cli.finetune.prior import ActionPrior
    from softgpt_cli.sim.programs import ActionPolicy, scripted_policy

    default = scripted_policy(task, sim_cfg)
    read = goal_vector is not None and prior.J is not None  # a goal-dependent prior (finetune.prior = "reader")
    closed = prior.closed_loop and prior.reader is not None and perceive is not None and goal_vector is not None

    def oracle(goal, episode_seed: int) -> Actor:
        return ActionPolicy(goal.oracle_actions(task, sim_cfg), action_dim).act

    # a closed-loop prior's class has no table to project onto: its ceiling is on the default program
    onto = ActionPrior(task, sim_cfg, prior.scale) if prior.closed_loop else prior

    def ceiling(goal, episode_seed: int) -> Actor:
        env = onto.project(goal.oracle_actions(task, sim_cfg), goal_vector(goal) if read else None)[1]
        return lambda obs, t: env[t].copy()  # (T, A): one row per step

    def prior_alone(goal, episode_seed: int) -> Actor:
        g = goal_vector(goal)
        if closed:  # the action reader alone, reading the state at every step
            return lambda obs, t: prior.env_action(t, np.zeros(action_dim, np.float32), g,
                                                   perceive(obs["points"])["eps"], obs["pose"])
        table = prior.table_for(g)
        return lambda obs, t: np.clip(table[t], -1, 1).astype(np.float32)

    def random(goal, episode_seed: int) -> Actor:
        rng = seeds.child(episode_seed, "actions")
        return lambda obs, t: rng.uniform(-1, 1, action_dim).astype(np.float32)
    return {"oracle": oracle,
            "default": lambda goal, s: default.act,
            "random": random, "ceiling": ceiling, **({"prior": prior_alone} if read or closed else {})}


PRIOR_SETTINGS = ("prior", "residual", "goal_input", "reader_input", "goal_cells")
"""The finetune settings :func:`recipe_prior` reads (ActionPrior's and the goal reader's): what a
references stage is made again on (pipeline.run.references_settings)."""


def recipe_prior(task: str, recipe: Recipe, bank, seed: int, train: list | None = None):
    """(ActionPrior, goal_vector or None) of the recipe's policy, for references with no policy: on the
    goal reader's program (finetune.prior = "reader") the reader is fitted on the bank's training
    goals (or on ``train``, some of them) as finetune fits it, so the ceiling and "prior" are those of the
    policies the recipe trains."""
    from softgpt_cli.errors import UserError
    from softgpt_cli.finetune.goal_input import check_training_goals, make_goal_input
    from softgpt_cli.finetune.prior import ActionPrior
    ft = recipe.finetune
    prior = ActionPrior(task, recipe.sim, ft.residual, ft.prior)
    if prior.closed_loop:  # its reader is fitted by finetune: the references' ceiling is on the default program
        return ActionPrior(task, recipe.sim, ft.residual), None
    if prior.J is None:
        return prior, None
    train = bank.split("train") if train is None else train
    try:
        check_training_goals(ft, len(train))
    except UserError as e:  # too few training goals to read: the references need no reader
        warn(f"the ceiling is on the default program instead of the goal reader's: {e}")
        return ActionPrior(task, recipe.sim, ft.residual), None
    reader = make_goal_input(ft, task, recipe.sim, train, None, seed)
    return prior, lambda goal: reader(goal.particles, goal.initial_particles)


def reader_prior(task: str, recipe: Recipe, bank, seed: int, train: list | None = None):
    """(ActionPrior, goal_vector or None) of the goal reader's program (finetune.prior = "reader"),
    fitted on the bank's training goals (or on ``train``, some of them) as cpu-study-2's policies fit it,
    whatever the recipe's own policy: prior.table_for(goal_vector(g)) is goal g's read program."""
    import dataclasses
    ft = dataclasses.replace(recipe.finetune, prior="reader", goal_input="reader", action_input="embedding",
                             relabel=0.0, residual=recipe.finetune.residual or 0.1)  # any scale > 0: same table
    return recipe_prior(task, dataclasses.replace(recipe, finetune=ft), bank, seed, train)


def read_program(task: str, recipe: Recipe, bank, seed: int, action_dim: int) -> Callable | None:
    """The goal reader's program alone (:func:`reader_prior`): the open-loop reference ("program") beside
    a closed-loop prior, whose own "prior" is fitted by finetune. None where the bank is too small to read."""
    prior, goal_vector = reader_prior(task, recipe, bank, seed)
    if goal_vector is None:
        return None
    return reference_policies(action_dim, task, recipe.sim, seed, prior, goal_vector)["prior"]
