"""``softgpt pretrain``: pre-train the SoftGPT world model on graph (or interaction) files."""
from __future__ import annotations

import json
import os
from pathlib import Path

import click

from softgpt_cli.common import log, stage_options, warn
from softgpt_cli.errors import UserError


def graph_path_for(interaction: Path) -> Path:
    """Where the graph file of an interaction file is written: beside it, data.h5 -> data.graph.h5."""
    return interaction.with_name(interaction.stem + ".graph.h5")


def _skeletonised(path: Path, recipe, args) -> Path:
    """The graph file of an interaction file: reused when it was made from this very file."""
    from softgpt_cli import dataformat as fmt

    out = graph_path_for(path)
    if out.exists():
        with fmt.open_dataset(out, "graph") as ds:
            parents = {p.get("sha256") for p in json.loads(ds.attrs.get("parents", "[]"))}
        if fmt.file_sha256(path) in parents:
            log(f"{path} is an interaction file; reusing its graph file {out}")
            return out
        warn(f"{out} was made from another interaction file; skeletonising {path} again")
    try:
        from softgpt_cli.skeleton.run import skeletonise_file
    except ModuleNotFoundError as e:
        if not (e.name or "").startswith("softgpt_cli.skeleton"):
            raise
        raise UserError(f"{path} is an interaction file and this build has no skeletonise stage; "
                        f"give graph files from softgpt skeletonise") from None
    log(f"{path} is an interaction file: running skeletonise first -> {out}")
    return Path(skeletonise_file(path, out, recipe, args.seed, args.device, model_path=None,
                                 overwrite=out.exists(), quiet=args.quiet))


def _skeleton_parents(path: Path) -> set[str]:
    """sha256 of the skeleton model(s) a graph file records among its parents."""
    from softgpt_cli import dataformat as fmt
    with fmt.open_dataset(path, "graph") as ds:
        return {p.get("sha256") for p in json.loads(ds.attrs.get("parents", "[]")) if str(p["path"]).endswith(".pt")}


@click.command()
@click.argument("inputs", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--valid", "valid", multiple=True, type=click.Path(path_type=Path),
              help="A graph file whose episodes are the validation split (early stopping, the kept step), "
                   "e.g. of explorers started anew with another --seed, skeletonised with the same skeleton "
                   "model (repeatable) [default: none, a seeded share of INPUTS' episodes].")
@stage_options(default_output="softgpt.pt")
def pretrain(inputs, valid, args):
    """Pre-train SoftGPT (graph encoder + GPT-2 world model) on INPUTS.

    INPUTS are graph files from skeletonise, or interaction files from explore,
    which are skeletonised first (graph file written beside each and reused).
    Runs under torchrun for DistributedDataParallel training.
    """
    recipe = args.recipe()
    from softgpt_cli import dataformat as fmt

    kinds = []
    for p in inputs:
        with fmt.open_dataset(p, ("graph", "interaction")) as ds:
            kinds.append(ds.kind)
    if args.output.suffix == ".h5":
        raise UserError(f"-o {args.output} names an HDF5 file; a SoftGPT checkpoint is a .pt file")
    if args.output.resolve() in {Path(p).resolve() for p in inputs}:
        raise UserError("the checkpoint -o must not be one of the inputs")
    for v in valid:
        with fmt.open_dataset(v, "graph"):
            pass
        if Path(v).resolve() in {Path(p).resolve() for p in inputs}:
            raise UserError(f"--valid {str(v)!r} is also an input; validation episodes must not be trained on")

    from softgpt_cli.worldmodel import train

    distributed = int(os.environ.get("WORLD_SIZE", "1")) > 1
    rank = train.dist_setup(args.device)[0] if distributed else 0
    graphs = []
    for p, kind in zip(inputs, kinds):
        if kind == "graph":
            graphs.append(p)
        else:  # only rank 0 skeletonises; the others wait at the barrier and read its file
            graphs.append(_skeletonised(p, recipe, args) if rank == 0 else graph_path_for(p))
    theirs = set().union(*map(_skeleton_parents, graphs))
    for v in valid:
        if _skeleton_parents(v) != theirs:
            raise UserError(f"--valid {str(v)!r} was skeletonised with another skeleton model than the inputs; "
                            f"skeletonise it with theirs (softgpt skeletonise --model ...)")
    try:
        if distributed:
            import torch.distributed as dist
            dist.barrier()
        train.pretrain(graphs, args.output, recipe, args.seed, args.device, args.overwrite, valid_paths=valid)
    finally:
        if distributed:
            import torch.distributed as dist
            if dist.is_initialized():
                dist.destroy_process_group()
    if rank == 0:
        click.echo(f"wrote {args.output} and {train.metrics_path(args.output)}")


@click.command("export-model")
@click.argument("model", type=click.Path(path_type=Path))
@click.option("--skeleton-model", "skeleton_path", type=click.Path(path_type=Path),
              help="The Point2Skeleton its graphs were made with [default: the one its graph files record].")
@click.option("--fresh", multiple=True, type=click.Path(path_type=Path),
              help="Interaction or graph file explored by explorers started anew with another --seed, to "
                   "measure generalisation on (repeatable: each gets its own table) [default: none].")
@stage_options(default_output="models", output_help="Output folder: softgpt.safetensors/.json, "
               "skeleton.safetensors/.json and README.md (the model card).")
def export_model(model, skeleton_path, fresh, args):
    """Ship a finished softgpt pretrain checkpoint as the project's world model.

    Writes the SoftGPT and its skeleton model as safetensors + JSON (no optimiser
    state, no pickle), measures the written files on the model's test split and on
    each --fresh file, and writes the model card README.md from those figures, e.g.

    \b
      softgpt export-model runs/data/models/softgpt.pt --fresh runs/fresh/s2_250.h5 \\
          --fresh runs/fresh/s2_60.h5 -o models
    """
    for p in (model, *fresh):
        if p is not None and not Path(p).is_file():
            raise UserError(f"{str(p)!r} does not exist")
    from softgpt_cli.worldmodel.shipped import export

    meta = export(model, args.output, args.recipe(), skeleton_path, fresh, args.seed, args.device)
    if not args.quiet:
        from softgpt_cli.evaluate.world_model import print_table
        from softgpt_cli.worldmodel.card import fresh_reports
        for rep in [meta["evaluation"]["test"], *fresh_reports(meta["evaluation"])]:
            print_table(rep)
    click.echo(f"wrote {args.output}/softgpt.safetensors, skeleton.safetensors (+ .json) and README.md")


@click.command("goal-head")
@click.option("--model", "model", default="shipped", show_default=True,
              help="The SoftGPT whose latents the head reads (a softgpt pretrain checkpoint or \"shipped\"); the head "
                   "is written beside it (goal_head.safetensors + .json, and its card goal_head.md).")
@click.option("--task", "tasks", multiple=True,
              help="A task whose states the head learns (repeatable) [default: rolling, cutting, gathering, shaping].")
@click.option("--skeleton-model", "skeleton_path", type=click.Path(path_type=Path),
              help="The Point2Skeleton the model's graphs were made with [default: the one the model names].")
@click.option("--envs", type=click.IntRange(1, 64), default=1, show_default=True,
              help="Scenes simulated side by side.")
@stage_options(default_output="runs/goal-head", output_help="Work folder: each task's simulated states (TASK.npz), "
               "reused by a rerun with the same settings.")
def goal_head(model, tasks, skeleton_path, envs, args):
    """Fit the goal head: from SoftGPT's latent to the metric's terms of a state.

    Simulates each task's states (its program with noise, from many starts),
    fits an MLP from the model's latent of each state to its mass views and
    moments, measures it on starts it never saw beside the skeleton's distance,
    and writes it beside the model with its card. softgpt plan scores its
    samples with it (plan.distance = "terms").
    """
    from softgpt_cli.world import TASKS, get_task
    from softgpt_cli.worldmodel.shipped import world_model_path

    recipe = args.recipe()
    for t in tasks:
        get_task(t)
    path = world_model_path(model)
    if not path.is_file():
        raise UserError(f"world model {str(path)!r} does not exist; give --model shipped or a softgpt pretrain "
                        f"checkpoint")
    from softgpt_cli.worldmodel.goal_head_fit import fit_goal_head
    meta = fit_goal_head(path, args.output, recipe, tasks or tuple(TASKS), args.seed, args.device,
                         args.overwrite, envs, skeleton_path)
    for task, f in meta["figures"].items():
        log(f"{task}: R^2 views {f['r2_views']:.3f}, moments {f['r2_moments']:.3f}; ranking head "
            f"{f['ranking']['head']:.3f}, skeleton {f['ranking']['skeleton']:.3f}")
    click.echo(f"wrote {path.parent}/goal_head.safetensors, goal_head.json and goal_head.md")
