"""``softgpt skeletonise``: point clouds -> skeleton graphs (imports only click at top level)."""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import click

from softgpt_cli.common import StageArgs, stage_options
from softgpt_cli.errors import UserError


@click.command("skeletonise")
@click.argument("input", type=click.Path(path_type=Path))
@click.option("--model", "model", type=click.Path(path_type=Path), default=None,
              help="Use this trained skeleton model instead of training one [default: train one].")
@click.option("--save-model", type=click.Path(path_type=Path), default=None,
              help="Where to save the trained model. [default: beside the output, OUTPUT.skel.pt]")
@click.option("--epochs", type=click.IntRange(min=0), default=None,
              help="Training epochs after pre-training, same as --set skeleton.epochs=N "
                   "[default: recipe skeleton.epochs].")
@stage_options(default_output="graphs.h5")
def skeletonise(input: Path, model: Path | None, save_model: Path | None, epochs: int | None,
                args: StageArgs):
    """Turn every frame of the interaction file INPUT into a skeleton graph.

    Each dough point cloud becomes K=30 skeletal points with radii, each linked to
    its nearest other point (Point2Skeleton). Without --model, the model is first
    trained on INPUT's training episodes (resumable) and saved. The skeleton
    quality on the validation episodes is stored in the output and printed.
    """
    if model is not None and (epochs is not None or save_model is not None):
        raise UserError("--epochs and --save-model train a model; they cannot be combined with --model")
    if epochs is not None:
        args = dataclasses.replace(args, sets=args.sets + (f"skeleton.epochs={epochs}",))
    recipe = args.recipe()
    if not input.exists():
        raise UserError(f"file {str(input)!r} does not exist")
    if model is not None and not model.is_file():
        raise UserError(f"model checkpoint {str(model)!r} does not exist")
    output = args.output
    from softgpt_cli import dataformat as fmt
    from softgpt_cli.skeleton.run import skeletonise_file

    skeletonise_file(input, output, recipe, args.seed, args.device, model_path=model,
                     overwrite=args.overwrite, save_model=save_model)
    with fmt.open_dataset(output, "graph") as ds:
        q = json.loads(ds.attrs["skeleton_quality"])
    click.echo(f"{output}: skeleton quality on {q['split']} episodes ({q['episodes']} episodes, "
               f"{q['frames']} frames; dough units): point-to-sphere {q['point_to_sphere']:.5f}, "
               f"sphere-surface Chamfer {q['chamfer']:.5f}")
    click.echo(json.dumps({"skeleton_quality": q}, sort_keys=True))
