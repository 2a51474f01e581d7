"""``softgpt demos record`` and ``softgpt demos make``: demonstration files (kind ``demos``)."""
from __future__ import annotations

import json
from pathlib import Path

import click

from softgpt_cli.common import log, stage_options
from softgpt_cli.errors import UserError


@click.group()
def demos():
    """Record demonstrations of a task (a person's pose file, or the task's programs)."""


def _check_output(output: Path) -> None:
    if output.suffix != ".h5":
        raise UserError(f"-o {str(output)!r}: a demos file is an HDF5 file (.h5)")


@demos.command("record")
@click.option("--task", required=True, help="rolling, cutting, gathering or shaping.")
@click.option("--poses", "poses_path", required=True, type=click.Path(path_type=Path),
              help="The person's pose file: CSV (tool,x,y,z,qw,qx,qy,qz,gap) or JSON, one row per frame, "
                   "the first the start pose.")
@stage_options(default_output="demos.h5", seed_help="Seed of the start shape (settled like a goal's start).")
def record(task, poses_path, args):
    """Replay a person's pose sequence in the simulator and add it to a demos file, e.g.

    \b
      softgpt demos record --task cutting --poses cut.csv -o demos.h5

    Each step's action is solved from the tool's own action -> pose map, so the file's actions
    reproduce its poses; a pose one action cannot reach from the one before is refused. Rerun with
    another file to add a demonstration (the same file twice is kept once).
    """
    from softgpt_cli import dataformat as fmt
    from softgpt_cli.demos.record import actions_for, demo_env, open_writer, play, read_pose_file, start_seed
    from softgpt_cli.world import get_task, get_tool

    t = get_task(task)
    recipe = args.recipe()
    _check_output(args.output)
    poses = read_pose_file(poses_path, t.tool, recipe.sim.horizon)
    tool = get_tool(t.tool)
    scale = tool.action_scale(recipe.sim.move_scale, recipe.sim.rotate_scale, recipe.sim.gap_scale)
    actions, _ = actions_for(tool, poses, scale, f"pose file {str(poses_path)!r}")
    sha = fmt.file_sha256(poses_path)
    writer = open_writer(args.output, t.name, recipe, args.seed, [], args.overwrite)
    try:
        if any(json.loads(writer.episode_attrs(r).get("source", "{}")).get("sha256") == sha for r in writer.episodes()):
            log(f"{poses_path} is already in {args.output}")
        else:
            from softgpt_cli.sim.engine import init_taichi
            init_taichi(args.device, recipe.sim.deterministic, recipe.sim.threads)
            env = demo_env(t.name, recipe.sim, args.device)
            index = len(writer.episodes())
            start = start_seed(args.seed, index)
            data = play(env, start, actions, poses[0])
            source = {"kind": "person", "file": Path(poses_path).name, "sha256": sha}
            writer.write_episode(t.name, t.shape, data, {"seed": start, "source": json.dumps(source)})
            env.close()
        out = writer.finalize()
    finally:
        writer.close()
    click.echo(f"wrote {out}")


@demos.command("make")
@click.option("--task", required=True, help="rolling, cutting, gathering or shaping.")
@click.option("-n", "count", type=int, default=5, show_default=True, help="Demonstrations in the file.")
@click.option("--source", type=click.Choice(["program", "perturbed", "solver"]), default="program",
              show_default=True, help="The task's program with drawn parameters, that program with noise on its "
              "actions (goals.noise, goals.noise_share), or softgpt solve's solutions for --goals' training goals.")
@click.option("--goals", "goals", type=click.Path(path_type=Path),
              help="With --source solver: the goal bank whose first N training goals are solved "
                   "[default: datasets/goals/TASK.h5].")
@stage_options(default_output="demos.h5", seed_help="Seed of the starts and programs (disjoint from every "
                                                    "goal bank's: softgpt_cli/seeds.py, stream demo).")
def make(task, count, source, goals, args):
    """Play the task's program with drawn parameters K times (a scripted demonstrator), with noise
    on its actions (--source perturbed), or the solver's solutions for a bank's training goals
    (--source solver, the recipe's [solve] settings), e.g.

    \b
      softgpt demos make --task rolling -n 5 --seed 0 -o demos.h5
      softgpt demos make --task cutting -n 5 --source solver --goals datasets/goals/cutting.h5 -o demos.h5

    Resumable: a rerun adds the demonstrations that are missing.
    """
    from softgpt_cli.demos.record import make_demos
    from softgpt_cli.world import get_task

    t = get_task(task)
    if count < 1:
        raise UserError(f"-n must be at least 1, got {count}")
    _check_output(args.output)
    if goals is not None and source != "solver":
        raise UserError("--goals goes with --source solver")
    out = make_demos(args.output, t.name, args.recipe(), args.seed, count, args.device, args.overwrite, source,
                     goals)
    click.echo(f"wrote {out} ({count} demonstrations)")

