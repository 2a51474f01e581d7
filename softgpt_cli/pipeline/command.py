"""``softgpt run RECIPE``: the whole pipeline, resumable stage by stage."""
from __future__ import annotations

from pathlib import Path

import click

from softgpt_cli.errors import UserError


@click.command("run")
@click.argument("recipe_path", metavar="RECIPE", type=click.Path(path_type=Path))
@click.option("-o", "--output", type=click.Path(path_type=Path),
              help="Run folder [default: runs/RECIPE_NAME].")
@click.option("--set", "sets", multiple=True, metavar="KEY=VALUE",
              help="Override one recipe key (repeatable) [default: none].")
@click.option("--seed", type=int, default=0, show_default=True, help="Random seed.")
@click.option("--device", type=click.Choice(["cpu", "cuda"]), default="cpu", show_default=True,
              help="Where simulation and training run.")
@click.option("--quiet", is_flag=True, help="No progress bars or log lines.")
def run(recipe_path, output, sets, seed, device, quiet):
    """Explore -> skeletonise -> pretrain -> finetune -> evaluate -> report.md.

    Each stage is skipped when its output exists and was made from the same inputs
    and settings, so a killed run continues when rerun.
    """
    from softgpt_cli.common import Console
    from softgpt_cli.config import load_recipe

    Console.quiet = quiet
    if not recipe_path.is_file():
        raise UserError(f"recipe file {str(recipe_path)!r} does not exist")
    recipe = load_recipe(recipe_path, sets)
    from softgpt_cli.pipeline.run import Pipeline

    report = Pipeline(recipe, output or Path("runs") / recipe.name, seed, device).run()
    click.echo(f"wrote {report}")
