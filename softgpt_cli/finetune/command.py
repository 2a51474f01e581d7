"""``softgpt finetune``: goal-oriented SAC on latent states, thinking with SoftGPT."""
from __future__ import annotations

from pathlib import Path

import click

from softgpt_cli.common import envs_option, stage_options
from softgpt_cli.errors import UserError


@click.command()
@click.option("--task", required=True, help="rolling, cutting, gathering or shaping.")
@click.option("--model", "model_path", type=click.Path(path_type=Path),
              help="Pre-trained SoftGPT checkpoint (softgpt pretrain) [default: the shipped one, "
                   "models/softgpt.safetensors].")
@click.option("--skeleton-model", "skeleton_path", type=click.Path(path_type=Path),
              help="Point2Skeleton visual model [default: the one beside the SoftGPT's graph data].")
@click.option("--variant", help="full, sac, s or sr (the paper's Fig. 3 curves) [default: recipe, full].")
@click.option("--episodes", type=int, help="Real training episodes [default: recipe finetune.episodes].")
@click.option("--goals", "goals", type=click.Path(path_type=Path),
              help="Goal bank (softgpt make-goals) [default: datasets/goals/TASK.h5].")
@click.option("--demos", "demos", type=click.Path(path_type=Path),
              help="A demos file (softgpt demos record / make) to learn from: behaviour cloning first, then "
                   "its rows in every replay batch; with --episodes 0, the cloned policy alone [default: recipe "
                   "finetune.demos, none].")
@envs_option
@stage_options(default_output="policy.pt")
def finetune(task, model_path, skeleton_path, variant, episodes, goals, demos, envs, args):
    """Learn a goal-oriented policy for TASK on the SoftGPT latent state (paper II-B).

    Writes the checkpoint (-o, also the evaluator's policy) and a learning log
    beside it (NAME.log.jsonl, one row per episode); a rerun resumes it.
    """
    from dataclasses import replace

    from softgpt_cli.finetune.variants import get_variant
    from softgpt_cli.world import get_task

    get_task(task)
    recipe = args.recipe()
    if demos is not None:
        if not demos.is_file():
            raise UserError(f"demos file {str(demos)!r} does not exist; make one with softgpt demos record or make")
        recipe = replace(recipe, finetune=replace(recipe.finetune, demos=str(demos)))
    get_variant(variant or recipe.finetune.variant)
    from softgpt_cli.worldmodel.shipped import world_model_path
    model_path = world_model_path(model_path)
    if not model_path.is_file():
        raise UserError(f"SoftGPT checkpoint {str(model_path)!r} does not exist; make one with softgpt pretrain")
    if skeleton_path is not None and not skeleton_path.is_file():
        raise UserError(f"skeleton model {str(skeleton_path)!r} does not exist")
    from softgpt_cli.finetune.run import finetune as run_finetune

    out = run_finetune(task, variant, model_path, skeleton_path, args.output, recipe, args.seed, args.device,
                       episodes, args.overwrite, goals, envs)
    click.echo(f"wrote {out}")
