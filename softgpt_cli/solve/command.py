"""``softgpt solve``: the best open-loop actions toward each goal, found on the simulator."""
from __future__ import annotations

from pathlib import Path

import click

from softgpt_cli.common import check_episodes_video, envs_option, stage_options
from softgpt_cli.errors import UserError
from softgpt_cli.solve.config import INITS, METHODS


@click.command()
@click.option("--task", required=True, help="rolling, cutting, gathering or shaping.")
@click.option("--goals", "goals", type=click.Path(path_type=Path),
              help="Goal bank whose test goals to solve [default: datasets/goals/TASK.h5].")
@click.option("--imported", is_flag=True, help="Solve the bank's imported test goals (make-goals --from) instead "
              "of the others.")
@click.option("--goal", "goal_file", type=click.Path(path_type=Path),
              help="Instead: one shape (mesh .ply .obj .stl, or point cloud .ply .pcd .xyz), added as a test goal "
                   "to a copy of the bank in OUTPUT, as plan --goal does [default: none].")
@click.option("--episodes", type=int, help="Test goals to solve (the first N) [default: every one].")
@click.option("--init", type=click.Choice(INITS), default=None,
              help="Start from the default program, the goal reader's program, the zero-shot planner's actions, "
                   "or auto: the reader where the bank holds enough training goals, else the default program "
                   "[default: the recipe's solve.init, auto].")
@click.option("--method", type=click.Choice(METHODS), default=None,
              help="Adam through the differentiable simulator, or CEM on the simulator [default: the recipe's "
                   "solve.method].")
@click.option("--video", type=int, is_flag=False, flag_value=1, default=0, metavar="[N]",
              help="Write an MP4 of each of the first N solved episodes into OUTPUT/TASK_videos/ [default: 0].")
@stage_options(default_output="solve", output_help="Output folder: TASK.json (with a solve section), TASK.h5, "
               "pictures, solve/ (one JSON per goal: a rerun continues).", resume_option=False)
@envs_option
def solve(task, goals, imported, goal_file, episodes, init, method, video, envs, args):
    """Optimise each test goal's action sequence from the goal's own start on the simulator
    itself (solve.method: Adam on the actions through the differentiable twin, as
    PlasticineLab's solver, or the cross-entropy method), then replay it and score it beside
    the oracle, the in-class ceiling, the default program and random actions. The only
    reference for an imported shape. Settings: the recipe's [solve] section. E.g.

    \b
      softgpt solve --task cutting --goals datasets/goals/cutting.h5 --episodes 4 -o solve/
      softgpt solve --task rolling --goal datasets/shapes/star.obj --video -o solve-star/
    """
    import dataclasses

    from softgpt_cli.world import get_task
    get_task(task)
    check_episodes_video(episodes, video)
    if goal_file is not None and not Path(goal_file).is_file():
        raise UserError(f"goal file {str(goal_file)!r} does not exist")
    if goal_file is not None and imported:
        raise UserError("give --goal FILE or --imported, not both")
    recipe = args.recipe()
    changes = {k: v for k, v in (("init", init), ("method", method)) if v is not None}
    if changes:
        recipe = dataclasses.replace(recipe, solve=dataclasses.replace(recipe.solve, **changes))
    from softgpt_cli.evaluate.run import print_table
    from softgpt_cli.solve.run import solve as run_solve
    summary = run_solve(task, args.output, recipe, args.seed, args.device, goals, imported, goal_file, episodes,
                        envs, video)
    if not args.quiet:
        print_table(summary)
        s = summary["solve"]
        click.echo(f"solver: {s['config']['method']} from {s['config']['init']}, {s['episodes_per_goal']} simulated "
                   f"episodes and {s['seconds_per_goal']:.1f} s per goal")
    click.echo(f"wrote {args.output / (task + '.json')}")
    for path in summary["videos"]:
        click.echo(f"wrote {path}")
