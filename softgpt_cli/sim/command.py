"""``softgpt make-goals``: make each task's goal bank (sim/goals.py) and write its file.

Imports only click at module level; the simulator loads when the command runs.
"""
from __future__ import annotations

from pathlib import Path

import click

from softgpt_cli.common import envs_option, stage_options
from softgpt_cli.world import TASKS


@click.command("make-goals")
@click.option("--task", type=click.Choice(["all", *TASKS]), default="all", show_default=True,
              help="Which task's goal bank to make.")
@envs_option
@stage_options(output_help="Folder of the goal files [default: datasets/goals, or $SOFTGPT_GOALS].",
               resume_option=False, seed_help="Bank seed: the goals' start shapes and program parameters.")
def make_goals(task: str, envs: int, args):
    """Make the goal bank of each task at the recipe's sim settings.

    Each goal is the final state of the task's program with parameters drawn at
    random (press depth, roll length, cut position, gather point, ...) from a start
    shape of the training distribution; goals.train and goals.test goals from
    disjoint seeds. Writes TASK.h5 (each goal's start, parameters and final state,
    and the sim settings) and TASK.png (the first goal's program). A rerun with the
    same settings continues an unfinished bank.
    """
    import time

    from softgpt_cli.errors import UserError
    from softgpt_cli.sim.banks import make_bank
    from softgpt_cli.sim.goals import bank_path

    recipe = args.recipe()
    out_dir = args.output
    if out_dir is not None and Path(out_dir).is_file():
        raise UserError(f"-o {str(out_dir)!r} is a file; goal banks go in a folder")
    for name in (TASKS if task == "all" else [task]):
        t0 = time.perf_counter()
        path = make_bank(bank_path(name, out_dir and Path(out_dir)), name, recipe, args.seed, args.device, envs=envs)
        if not args.quiet:
            click.echo(f"{path}: {name} goal bank, {recipe.goals.train} train + {recipe.goals.test} test goals "
                       f"({time.perf_counter() - t0:.1f} s)")


def _old_name(cmd: click.Command, old: str) -> click.Command:
    """``cmd`` under its old name, hidden from --help, saying its new name when it runs (one release)."""
    def callback(**kw):
        from softgpt_cli.console import warn
        warn(f"`softgpt {old}` is now `softgpt {cmd.name}`; the old name goes in the next release")
        return cmd.callback(**kw)
    return click.Command(old, params=cmd.params, callback=callback, hidden=True, help=f"Old name of {cmd.name}.")


make_targets = _old_name(make_goals, "make-targets")
