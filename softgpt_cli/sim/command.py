"""``softgpt make-goals``: make each task's goal bank (sim/goals.py) and write its file.

Imports only click at module level; the simulator loads when the command runs.
"""
from __future__ import annotations

from pathlib import Path

import click

from softgpt_cli.common import envs_option, stage_options
from softgpt_cli.sim.config import GoalConfig
from softgpt_cli.world import TASKS


@click.command("make-goals")
@click.option("--task", default="all", show_default=True, metavar="|".join(["all", *TASKS]),
              help="Which task's goal bank to make.")
@click.option("--from", "files", multiple=True, type=click.Path(path_type=Path),
              help="Add the shape in this file (mesh: .ply .obj .stl; point cloud: .ply .pcd .xyz) to the "
                   "task's bank as a test goal (repeatable; needs one --task) [default: none].")
@click.option("--align", is_flag=True, help="With --from: turn each shape's principal axes onto the world's "
              "(longest along x, shortest up) instead of keeping the file's orientation (y up).")
@click.option("--source", type=click.Choice(GoalConfig.SOURCES), default=None,
              help="What makes each goal: the task's program, or the program with noise on its actions "
                   "(goals.noise, goals.noise_share) [default: the recipe's goals.source, program].")
@click.option("--demos", "demos", type=click.Path(path_type=Path), default=None,
              help="Add the final states of this demos file's demonstrations (softgpt demos record/make) to the "
                   "task's bank as test goals made by actions (needs one --task) [default: none].")
@envs_option
@stage_options(output_help="Folder of the goal files [default: datasets/goals, or $SOFTGPT_GOALS].",
               resume_option=False, seed_help="Bank seed: the goals' start shapes and program parameters.")
def make_goals(task: str, files: tuple, align: bool, source: str | None, demos: Path | None, envs: int, args):
    """Make the goal bank of each task at the recipe's sim settings.

    Each goal is the final state of the task's program with parameters drawn at
    random (press depth, roll length, cut position, gather point, ...) from a start
    shape of the training distribution; goals.train and goals.test goals from
    disjoint seeds. With --source perturbed the program's actions get Gaussian
    noise step by step (goals.noise action units, on a goals.noise_share of the
    steps): goals no program makes. Writes TASK.h5 (each goal's start, parameters,
    the actions that made it, whose replay is its oracle, and its final state; the
    sim settings) and TASK.png (the first goal's episode). A rerun with the same
    settings continues an unfinished bank.

    With --from FILE: the shape in FILE becomes a test goal of the task's bank (made
    first if need be): filled with particles, scaled to the dough's volume and put on
    the floor at the start's centre (docs/shapes.md), e.g.

    \b
      softgpt make-goals --task rolling --from datasets/shapes/star.obj
    """
    import time

    from softgpt_cli.errors import UserError
    from softgpt_cli.sim.banks import make_bank
    from softgpt_cli.sim.goals import bank_path

    from softgpt_cli.world import get_task

    if task != "all":
        get_task(task)  # an unknown task: one line naming the valid ones
    if align and not files:
        raise UserError("--align goes with --from FILE")
    if files and task == "all":
        raise UserError("--from adds shapes to one task's bank: give --task (rolling, cutting, gathering, shaping)")
    if demos is not None and task == "all":
        raise UserError("--demos adds demonstrations to one task's bank: give --task (rolling, cutting, gathering, "
                        "shaping)")
    if demos is not None and files:
        raise UserError("give --from FILE or --demos FILE, not both")
    recipe = args.recipe()
    if source is not None:
        import dataclasses
        recipe = dataclasses.replace(recipe, goals=dataclasses.replace(recipe.goals, source=source))
    out_dir = args.output
    if out_dir is not None and Path(out_dir).is_file():
        raise UserError(f"-o {str(out_dir)!r} is a file; goal banks go in a folder")
    if files:
        from softgpt_cli.sim.banks import import_goals
        path = bank_path(task, out_dir and Path(out_dir))
        made = import_goals(path, task, recipe, list(files), align, args.seed, args.device)
        if not args.quiet:
            click.echo(f"{path}: " + ("; ".join(f"test goal {g.index} from {g.source['file']} ({g.source['kind']}, "
                                                f"scaled x{g.source['normalisation']['scale']:.3g})" for g in made)
                                      if made else "these shapes are in the bank already"))
        return
    if demos is not None:
        from softgpt_cli.sim.banks import demo_goals
        path = bank_path(task, out_dir and Path(out_dir))
        made = demo_goals(path, task, recipe, demos, args.seed, args.device)
        if not args.quiet:
            click.echo(f"{path}: " + ("; ".join(f"test goal {g.index} from {g.source['file']} {g.source['episode']}"
                                                for g in made) if made else "these demonstrations are in the bank "
                                                                            "already"))
        return
    for name in (TASKS if task == "all" else [task]):
        t0 = time.perf_counter()
        path = make_bank(bank_path(name, out_dir and Path(out_dir)), name, recipe, args.seed, args.device, envs=envs)
        if not args.quiet:
            click.echo(f"{path}: {name} goal bank ({recipe.goals.source}), {recipe.goals.train} train + "
                       f"{recipe.goals.test} test goals "
                       f"({time.perf_counter() - t0:.1f} s)")


def _old_name(cmd: click.Command, old: str) -> click.Command:
    """``cmd`` under its old name, hidden from --help, saying its new name when it runs (one release)."""
    def callback(**kw):
        from softgpt_cli.console import warn
        warn(f"`softgpt {old}` is now `softgpt {cmd.name}`; the old name goes in the next release")
        return cmd.callback(**kw)
    return click.Command(old, params=cmd.params, callback=callback, hidden=True, help=f"Old name of {cmd.name}.")


make_targets = _old_name(make_goals, "make-targets")
