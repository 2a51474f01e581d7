"""``softgpt plan``: plan toward goal shapes with the world model and act in the simulator."""
from __future__ import annotations

from pathlib import Path

import click

from softgpt_cli.common import check_episodes_video, envs_option, stage_options
from softgpt_cli.errors import UserError


@click.command()
@click.option("--task", required=True, help="rolling, cutting, gathering or shaping.")
@click.option("--goals", "goals", type=click.Path(path_type=Path),
              help="Goal bank whose test goals to plan toward [default: datasets/goals/TASK.h5].")
@click.option("--goal", "goal_file", type=click.Path(path_type=Path),
              help="Instead: one shape (mesh .ply .obj .stl, or point cloud .ply .pcd .xyz) to plan toward, "
                   "added as a test goal to a copy of the bank (--goals, or the task's) in OUTPUT, as make-goals "
                   "--from does "
                   "[default: none].")
@click.option("--model", default="shipped", show_default=True,
              help="World model to plan with: shipped (models/), a softgpt pretrain checkpoint, or persistence "
                   "(predicts no change: the control).")
@click.option("--skeleton-model", "skeleton_model", type=click.Path(path_type=Path),
              help="The skeleton model of --model's graphs [default: the one its graph files record, or the "
                   "shipped one beside the shipped model].")
@click.option("--policy", "policy_path", type=click.Path(path_type=Path),
              help="A finetuned policy.pt whose imagined actions the samples start around (evaluated alone "
                   "beside the planner too) [default: none, the task's default program].")
@click.option("--episodes", type=int, help="Test episodes, cycling through the test goals "
              "[default: recipe evaluate.episodes; 1 with --goal].")
@click.option("--video", type=int, is_flag=False, flag_value=1, default=0, metavar="[N]",
              help="Write an MP4 of each of the first N planned episodes into OUTPUT/TASK_videos/ [default: 0].")
@stage_options(default_output="plan", output_help="Output folder: TASK.json (with a plan section), TASK.h5, "
               "TASK_snapshots.png, TASK_goals.png.", resume_option=False)
@envs_option
def plan(task, goals, goal_file, model, skeleton_model, policy_path, episodes, video, envs, args):
    """Plan the tool's actions toward each test goal by MPPI on SoftGPT's imagination (no
    training: the pre-trained model alone), replanning after every real step, and act in the
    simulator; scored beside the oracle, the in-class ceiling, the default program and random
    actions on the same episodes (and the policy alone, with --policy). Settings: the recipe's
    [plan] section (softgpt recipe). E.g.

    \b
      softgpt plan --task cutting --recipe recipes/cpu-study.toml --episodes 8 -o plan/
      softgpt plan --task rolling --goal datasets/shapes/star.obj --video -o plan-star/
      softgpt plan --task cutting --model persistence -o plan-control/
    """
    recipe = args.recipe()
    from softgpt_cli.world import get_task
    get_task(task)
    check_episodes_video(episodes, video)
    if goal_file is not None and not Path(goal_file).is_file():
        raise UserError(f"goal file {str(goal_file)!r} does not exist")
    if policy_path is not None and not Path(policy_path).is_file():
        raise UserError(f"policy file {str(policy_path)!r} does not exist")
    from softgpt_cli.plan.mppi import check_plan_config
    check_plan_config(recipe.plan, recipe.sim)  # before anything loads
    from softgpt_cli.evaluate.run import print_table
    from softgpt_cli.plan.run import plan as run_plan
    summary = run_plan(task, args.output, recipe, args.seed, args.device, model, policy_path, goals, goal_file,
                       episodes, envs, video, skeleton_model)
    if not args.quiet:
        print_table(summary)
        p = summary["plan"]
        click.echo(f"planning: {p['seconds_per_step']:.2f} s per real step, {p['seconds_per_episode']:.1f} s per "
                   f"episode ({p['model']}, {p['config']['samples']} samples x {p['config']['iterations']} "
                   f"iterations, horizon {p['config']['horizon']})")
    click.echo(f"wrote {args.output / (task + '.json')}")
    for path in summary["videos"]:
        click.echo(f"wrote {path}")
