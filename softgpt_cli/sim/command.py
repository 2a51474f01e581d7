"""``softgpt make-targets``: run each task's scripted program and write its target file.

Imports only click at module level; the simulator loads when the command runs.
"""
from __future__ import annotations

from pathlib import Path

import click

from softgpt_cli.world import TASKS


@click.command("make-targets")
@click.option("--task", type=click.Choice(["all", *TASKS]), default="all", show_default=True,
              help="Which task's target to make.")
@click.option("--recipe", "recipe_path", type=click.Path(dir_okay=False),
              help="TOML recipe whose sim section sets the simulator (default sizes otherwise).")
@click.option("--set", "sets", multiple=True, metavar="KEY=VALUE",
              help="Override one recipe key, e.g. --set sim.n_particles=3000 (repeatable) [default: none].")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the particles' sampling.")
@click.option("--device", type=click.Choice(["cpu", "cuda"]), default="cpu", show_default=True,
              help="Where the simulator runs.")
@click.option("-o", "--out-dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Folder of the target files. [default: datasets/targets, or $SOFTGPT_TARGETS]")
@click.option("--quiet", is_flag=True, help="Print nothing but errors.")
def make_targets(task: str, recipe_path: str | None, sets: tuple[str, ...], seed: int, device: str,
                 out_dir: Path | None, quiet: bool):
    """Make the task targets: the final state of each task's scripted tool program.

    Writes datasets/targets/TASK.h5 (mass grid, particles, the program and recipe)
    and TASK.png (snapshots of the program), from the canonical initial shape. On
    the CPU the same settings and seed give the same file on any thread count.
    """
    import time

    from softgpt_cli.config import load_recipe
    from softgpt_cli.sim.targets import make_target_file

    recipe = load_recipe(recipe_path, sets)
    for name in (TASKS if task == "all" else [task]):
        t0 = time.perf_counter()
        path = make_target_file(name, recipe, seed, device, out_dir)
        if not quiet:
            click.echo(f"{path}: {name} target ({time.perf_counter() - t0:.1f} s)")
