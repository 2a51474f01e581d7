"""``softgpt evaluate``: measure a policy on a task, or compare learning curves."""
from __future__ import annotations

from pathlib import Path

import click

from softgpt_cli.checkpoint import atomic_write
from softgpt_cli.common import envs_option, log, stage_options
from softgpt_cli.errors import UserError


@click.command()
@click.option("--task", help="rolling, cutting, gathering or shaping [default: none; needed unless --compare].")
@click.option("--policy", "policy_path", type=click.Path(path_type=Path),
              help="A finetuned policy.pt [default: the newest one for the task under runs/].")
@click.option("--episodes", type=int, help="Test episodes, cycling through the test goals "
              "[default: recipe evaluate.episodes].")
@click.option("--goals", "goals", type=click.Path(path_type=Path),
              help="Goal bank whose test goals to use [default: the policy's, else datasets/targets/TASK.h5].")
@click.option("--compare", "compare", multiple=True, type=click.Path(path_type=Path),
              help="Instead: draw learning curves from finetune logs in these runs/ folders (repeatable) "
                   "[default: none].")
@click.option("--threshold", type=float,
              help="With --compare: normalized incremental IoU to reach [default: recipe evaluate.threshold].")
@stage_options(default_output="results", output_help="Output folder: TASK.json, TASK.h5 and TASK_snapshots.png, "
               "or with --compare learning_curves.png and .md.")
@envs_option
def evaluate(task, policy_path, episodes, goals, compare, threshold, envs, args):
    """Run a policy on the test goals, beside the oracle (each goal's own program), the
    task's default program and uniform random actions."""
    recipe = args.recipe()
    if episodes is not None and episodes < 1:
        raise UserError(f"--episodes must be at least 1, got {episodes}")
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
                       envs=envs)
    if not args.quiet:
        print_table(summary)
    click.echo(f"wrote {args.output / (task + '.json')}, {args.output / (task + '.h5')} and {summary['snapshots']}")
