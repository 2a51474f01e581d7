"""``softgpt evaluate``: measure a policy on a task, compare learning curves, or measure a world model."""
from __future__ import annotations

from pathlib import Path

import click

from softgpt_cli.checkpoint import atomic_write
from softgpt_cli.common import check_episodes_video, envs_option, log, stage_options
from softgpt_cli.errors import UserError


@click.command()
@click.argument("data", required=False, type=click.Path(path_type=Path))
@click.option("--task", help="rolling, cutting, gathering or shaping [default: none; needed unless --compare "
              "or --world-model].")
@click.option("--policy", "policy_path", type=click.Path(path_type=Path),
              help="A finetuned policy.pt [default: the newest one for the task under runs/].")
@click.option("--episodes", type=int, help="Test episodes, cycling through the test goals "
              "[default: recipe evaluate.episodes].")
@click.option("--goals", "goals", type=click.Path(path_type=Path),
              help="Goal bank whose test goals to use [default: the policy's, else datasets/goals/TASK.h5].")
@click.option("--imported", is_flag=True, help="Evaluate on the bank's imported test goals (make-goals --from) "
              "instead of the programs' (no oracle: they have no program).")
@click.option("--video", type=int, is_flag=False, flag_value=1, default=0, metavar="[N]",
              help="Write an MP4 of each of the first N test episodes (N = 1 when not given; a GIF where no "
                   "ffmpeg is available) into OUTPUT/TASK_videos/ [default: 0, none].")
@click.option("--compare", "compare", multiple=True, type=click.Path(path_type=Path),
              help="Instead: draw learning curves from finetune logs in these runs/ folders (repeatable) "
                   "[default: none].")
@click.option("--threshold", type=float,
              help="With --compare: normalized incremental IoU to reach [default: recipe evaluate.threshold].")
@click.option("--world-model", "world_model", type=click.Path(path_type=Path),
              help="Instead: measure this SoftGPT model (a softgpt pretrain .pt, or 'shipped' for the one in "
                   "models/) against persistence on DATA [default: none].")
@click.option("--split", type=click.Choice(["all", "test"]), default=None,
              help="With --world-model: every episode of DATA, or only the model's own test episodes of it "
                   "[default: all].")
@click.option("--skeleton-model", "skeleton_model", type=click.Path(path_type=Path),
              help="With --world-model and an interaction file: the skeleton model that turns its clouds "
                   "into graphs [default: the one the SoftGPT's graph files record].")
@stage_options(default_output="results", output_help="Output folder: TASK.json, TASK.h5, TASK_snapshots.png and "
               "TASK_goals.png, with --compare learning_curves.png and .md, with --world-model world_model.json.")
@envs_option
def evaluate(data, task, policy_path, episodes, goals, imported, video, compare, threshold, world_model, split,
             skeleton_model, envs, args):
    """Run a policy on the test goals, beside the oracle (each goal's own program), the
    task's default program and uniform random actions. TASK_goals.png shows each goal's
    target beside what the policy reached; --video N films the first N episodes. With
    --imported, the goals are the shapes make-goals --from added (no oracle), e.g.

    \b
      softgpt evaluate --task rolling --policy policy.pt --imported --video 2 -o results/

    With --world-model MODEL DATA (no --task): measure a SoftGPT model against
    persistence ("nothing changes") on every contact step of DATA, a graph file from
    skeletonise or an interaction file from explore (skeletonised first with the
    model's own skeleton model, or --skeleton-model), per tool/shape cell and overall,
    at 1 and 4 steps in latent and skeleton space (pretrain's metric keys); writes
    OUTPUT/world_model.json and prints the table, e.g.

    \b
      softgpt evaluate --world-model softgpt.pt graphs.h5 -o results/
      softgpt evaluate --world-model shipped fresh.h5 -o results/
    """
    recipe = args.recipe()
    if world_model is not None or data is not None:
        return _world_model(world_model, data, skeleton_model, split, args, recipe, task=task, policy=policy_path,
                            episodes=episodes, goals=goals, compare=compare, threshold=threshold,
                            imported=imported or None, video=video or None)
    if skeleton_model is not None or split is not None:
        raise UserError(f"{'--skeleton-model' if skeleton_model is not None else '--split'} goes with "
                        f"--world-model MODEL DATA")
    check_episodes_video(episodes, video)
    if compare and (imported or video):
        raise UserError(f"{'--imported' if imported else '--video'} belongs to a policy evaluation, not to --compare")
    if compare:
        from softgpt_cli.evaluate import curves
        thr = threshold if threshold is not None else recipe.evaluate.threshold
        cs = curves.collect(list(compare))
        png = curves.plot(cs, args.output / "learning_curves.png", thr)
        table = curves.episodes_to_threshold(cs, thr)
        md = curves.table_markdown(table, thr)
        atomic_write(args.output / "learning_curves.md", md + "\n")
        click.echo(md)
        click.echo(f"wrote {png}")
        return
    if not task:
        raise UserError("give --task (rolling, cutting, gathering, shaping) or --compare RUN")
    from softgpt_cli.world import get_task
    get_task(task)
    from softgpt_cli.evaluate.run import evaluate as run_eval, newest_policy, print_table

    if policy_path is None:
        policy_path = newest_policy(task)
        if policy_path is None:
            raise UserError(f"no finetuned policy for {task!r} under runs/; train one with `softgpt run "
                            f"recipes/quick.toml --set run.tasks={task}` (every stage) or, from a pre-trained "
                            f"model, `softgpt finetune --task {task} --model softgpt.pt -o runs/mine/finetune/"
                            f"{task}/full/seed0/policy.pt`, or pass --policy")
        log(f"evaluating the newest {task} policy: {policy_path}")
    elif not policy_path.is_file():
        raise UserError(f"policy file {str(policy_path)!r} does not exist")
    summary = run_eval(task, policy_path, args.output, recipe, args.seed, args.device, episodes, goals=goals,
                       envs=envs, imported=imported, video=video)
    if not args.quiet:
        print_table(summary)
    click.echo(f"wrote {args.output / (task + '.json')}, {args.output / (task + '.h5')}, {summary['snapshots']} "
               f"and {summary['goals_picture']}")
    for path in summary["videos"]:
        click.echo(f"wrote {path}")


def _world_model(model, data, skeleton_model, split, args, recipe, **others) -> None:
    """``evaluate --world-model MODEL DATA``: evaluate/world_model.py."""
    if model is None:
        raise UserError(f"a data file ({data}) is read only with --world-model MODEL: give the SoftGPT model to "
                        f"measure on it")
    if data is None:
        raise UserError("--world-model needs the data file to measure on: softgpt evaluate --world-model "
                        "MODEL DATA.h5 (a graph or interaction file)")
    given = [f"--{k}" for k, v in others.items() if v not in (None, ())]
    if given:
        raise UserError(f"{', '.join(given)} belong to a policy evaluation, not to --world-model MODEL DATA")
    from softgpt_cli.evaluate.world_model import OUTPUT, evaluate_world_model, print_table

    from softgpt_cli.worldmodel.shipped import world_model_path
    model = world_model_path(model)
    report = evaluate_world_model(model, data, args.output, recipe, args.seed, args.device, skeleton_model,
                                  split or "all")
    if not args.quiet:
        print_table(report)
    click.echo(f"wrote {args.output / OUTPUT}")
