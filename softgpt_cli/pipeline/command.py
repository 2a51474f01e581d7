"""``softgpt run RECIPE``: the whole pipeline, resumable stage by stage."""
from __future__ import annotations

from pathlib import Path

import click

from softgpt_cli.common import stage_options
from softgpt_cli.errors import UserError


@click.command("run")
@click.argument("recipe_path", metavar="RECIPE", type=click.Path(path_type=Path))
@click.option("--only", multiple=True, metavar="TASK[/VARIANT[/SEED]]",
              help="Run only these parts of the recipe's finetune and evaluate stages (repeatable); the "
                   "report waits for a run without --only [default: every part].")
@click.option("--report", "report_only", is_flag=True,
              help="Run nothing: write the report from the parts committed in run.parts [default: off].")
@click.option("--check", "check_only", is_flag=True,
              help="Run nothing: list each part as committed, stale (made with other settings: a run makes it "
                   "again) or missing in run.parts [default: off].")
@stage_options(output_help="Run folder [default: runs/RECIPE_NAME].", recipe_option=False, resume_option=False)
def run(recipe_path, only, report_only, check_only, args):
    """Explore -> skeletonise -> pretrain -> finetune -> evaluate -> report.md.

    Each stage is skipped when its output exists and was made from the same inputs
    and settings, so a killed run continues when rerun.
    """
    from softgpt_cli.config import load_recipe

    if not recipe_path.is_file():
        raise UserError(f"recipe file {str(recipe_path)!r} does not exist")
    recipe = load_recipe(recipe_path, args.sets)
    from softgpt_cli.pipeline.run import Pipeline

    run_dir = args.output or Path("runs") / recipe.name
    if check_only:
        rows = Pipeline(recipe, run_dir, args.seed, args.device, only, report_only, check_only=True).check()
        for name, state in rows:
            click.echo(f"{name}\t{state}")
        counts = {k: sum(st == k for _, st in rows) for k in ("committed", "stale", "missing")}
        click.echo(", ".join(f"{n} {k}" for k, n in counts.items()) + f" of {len(rows)} parts")
        return
    report = Pipeline(recipe, run_dir, args.seed, args.device, only, report_only).run()
    click.echo(f"wrote {report}")
