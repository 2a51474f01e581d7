"""``softgpt explore``: record the interaction dataset with the maximum-exploration agent."""
from __future__ import annotations

import click

from softgpt_cli.common import envs_option, stage_options
from softgpt_cli.errors import UserError


def _shard(value: str) -> tuple[int, int]:
    try:
        i, n = (int(x) for x in value.split("/"))
    except ValueError:
        raise UserError(f"--shard expects I/N such as 0/4, got {value!r}") from None
    if not (0 <= i < n <= 100):
        raise UserError(f"--shard {value}: need 0 <= I < N <= 100")
    return i, n


@click.command()
@click.option("--tool", help="rolling-pin, knife, dual-flats or rolling-ball [default: none; needed unless --all].")
@click.option("--shape", help="ball, two-balls, cuboid or random, Table 1's pairs only [default: none; needed unless "
                              "--all].")
@click.option("--all", "all_cells", is_flag=True, help="Every Table 1 cell, with the paper's counts x --scale.")
@click.option("--samples", type=int, help="Stop each cell at this many contact samples (with --all: the same for "
                                          "every cell, instead of Table 1's counts) [default: recipe explore.samples].")
@click.option("--episodes", type=int, help="Episodes per cell when no --samples [default: recipe explore.episodes].")
@click.option("--scale", type=float,
              help="With --all: multiply the paper's counts by this, e.g. 0.01 [default: recipe explore.scale].")
@click.option("--shard", default="0/1", show_default=True, help="I/N: this process's share, with disjoint seeds.")
@click.option("--ray", "ray_address", metavar="ADDRESS",
              help="Run --shards tasks on a Ray cluster (ADDRESS: local, auto or ray://host:port; needs "
                   "pip install 'softgpt[ray]'), task I being --shard I/N, then merge them into -o [default: none, "
                   "this process; each Ray task runs one scene].")
@click.option("--shards", type=int, help="With --ray: how many shards [default: the number of cores].")
@click.option("--keep-agents", is_flag=True,
              help="Keep the agents' checkpoints (e.g. data.h5.agents/) after success, to grow the file later with the "
                   "same agents [default: removed].")
@envs_option
@stage_options(default_output="data.h5")
def explore(tool, shape, all_cells, samples, episodes, scale, shard, ray_address, shards, keep_agents, envs, args):
    """Run the maximum-exploration SAC agent and record point clouds and tool poses."""
    if not all_cells and not (tool and shape):
        raise UserError("give --tool and --shape, or --all")
    for name, v in (("--samples", samples), ("--episodes", episodes)):
        if v is not None and v < 1:
            raise UserError(f"{name} must be at least 1, got {v}")
    if scale is not None and scale <= 0:
        raise UserError(f"--scale must be positive, got {scale}")
    if ray_address is None and shards is not None:
        raise UserError("--shards goes with --ray (for plain processes use --shard I/N)")
    if ray_address is not None and shard != "0/1":
        raise UserError("--ray runs every shard itself: give --shards N, not --shard")
    from softgpt_cli.world import check_pair
    if not all_cells:
        check_pair(tool, shape)
    recipe = args.recipe()
    from softgpt_cli.explore.run import explore as run_explore, jobs_for

    ex = recipe.explore
    jobs = jobs_for(tool, shape, all_cells, samples if samples is not None else ex.samples,
                    episodes if episodes is not None else ex.episodes, scale if scale is not None else ex.scale)
    if all_cells and samples is not None:
        if scale is not None:
            raise UserError("give --all with --samples (per cell) or with --scale (Table 1's counts), not both")
        from dataclasses import replace
        jobs = [replace(j, samples=samples) for j in jobs]
    if ray_address is not None:
        import os

        from softgpt_cli.explore.cluster import explore_on_ray
        n = shards if shards is not None else os.cpu_count() or 1
        out = explore_on_ray(ray_address, n, args.output, jobs, recipe, args.seed, args.device, args.overwrite)
    else:
        out = run_explore(args.output, jobs, recipe, args.seed, args.device, _shard(shard), args.overwrite,
                          keep_agents=keep_agents, envs=envs)
    click.echo(f"wrote {out}")
