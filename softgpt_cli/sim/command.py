"""``softgpt make-targets``: make each task's goal bank (sim/goals.py) and write its file.

Imports only click at module level; the simulator loads when the command runs.
"""
from __future__ import annotations

from pathlib import Path

import click

from softgpt_cli.common import envs_option
from softgpt_cli.world import TASKS


@click.command("make-targets")
@click.option("--task", type=click.Choice(["all", *TASKS]), default="all", show_default=True,
              help="Which task's goal bank to make.")
@click.option("--recipe", "recipe_path", type=click.Path(dir_okay=False),
              help="TOML recipe whose sim section sets the simulator (default sizes otherwise).")
@click.option("--set", "sets", multiple=True, metavar="KEY=VALUE",
              help="Override one recipe key, e.g. --set sim.n_particles=3000 (repeatable) [default: none].")
@click.option("--seed", type=int, default=0, show_default=True,
              help="Bank seed: the goals' start shapes and program parameters.")
@click.option("--device", type=click.Choice(["cpu", "cuda"]), default="cpu", show_default=True,
              help="Where the simulator runs.")
@click.option("-o", "--out-dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Folder of the goal files. [default: datasets/targets, or $SOFTGPT_TARGETS]")
@click.option("--quiet", is_flag=True, help="Print nothing but errors.")
@envs_option
def make_targets(task: str, recipe_path: str | None, sets: tuple[str, ...], seed: int, device: str,
                 out_dir: Path | None, quiet: bool, envs: int):
    """Make the goal bank of each task at the recipe's sim settings.

    Each goal is the final state of the task's program with parameters drawn at
    random (press depth, roll length, cut position, gather point, ...) from a start
    shape of the training distribution; goals.train and goals.test goals from
    disjoint seeds. Writes TASK.h5 (each goal's start, parameters and final state,
    and the sim settings) and TASK.png (the first goal's program). A rerun with the
    same settings continues an unfinished bank.
    """
    import time

    from softgpt_cli.config import load_recipe
    from softgpt_cli.errors import UserError
    from softgpt_cli.sim.banks import make_bank
    from softgpt_cli.sim.targets import target_path

    from softgpt_cli.seeds import check_seed
    check_seed(seed)
    recipe = load_recipe(recipe_path, sets)
    for name in (TASKS if task == "all" else [task]):
        t0 = time.perf_counter()
        path = make_bank(target_path(name, out_dir), name, recipe, seed, device, envs=envs)
        if not quiet:
            click.echo(f"{path}: {name} goal bank, {recipe.goals.train} train + {recipe.goals.test} test goals "
                       f"({time.perf_counter() - t0:.1f} s)")
