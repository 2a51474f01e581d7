"""``softgpt explore --ray ADDRESS --shards N``: the N shards of ``--shard I/N`` as Ray tasks.

Scale-out past one machine through an existing engine (Ray, the optional extra
``pip install 'softgpt[ray]'``) rather than a scheduler of our own. Task I is exactly
``softgpt explore --shard I/N`` (same seeds, same data), writing its own file
``OUT.shards/shardI-of-N.h5``; when every task is done the shards are merged into ``OUT``
(``softgpt dataset merge``'s code). So the guarantees are those of ``--shard``:

* resume: a rerun of the same command resubmits every task; a finished shard says so at once,
  an unfinished one continues from its last episode (its own agent checkpoints);
* nothing duplicated: the merge rebuilds ``OUT`` from the shard files, atomically;
* a failed task fails the command with its one-line message; the other shards keep what they wrote.

``ADDRESS`` is ``local`` (start a Ray instance on this machine with one CPU per shard, up to the
cores) or anything ``ray.init(address=...)`` takes (``auto``, ``ray://head:10001``). Every task
runs Taichi on one thread (``num_cpus=1``); on a cluster the output folder must be on a file
system all nodes share, and softgpt must be installed on every node.
"""
from __future__ import annotations

import dataclasses
import os
from pathlib import Path

from softgpt_cli.errors import UserError


def shard_paths(output: Path, n: int) -> list[Path]:
    folder = output.with_name(output.name + ".shards")
    return [folder / f"shard{i}-of-{n}.h5" for i in range(n)]


def _run_shard(path: str, jobs, recipe, seed: int, device: str, shard: tuple[int, int], overwrite: bool):
    """One Ray task: ``explore --shard I/N -o path`` on one thread. A UserError comes back as text
    (Ray would wrap the exception in its own traceback)."""
    from softgpt_cli.common import Console
    from softgpt_cli.explore.run import explore

    Console.quiet = True  # the driver reports per task; workers' bars would interleave
    recipe = dataclasses.replace(recipe, sim=dataclasses.replace(recipe.sim, threads=1))
    try:
        explore(Path(path), jobs, recipe, seed, device, shard, overwrite)
    except UserError as e:
        return f"shard {shard[0]}/{shard[1]}: {e}"
    return None


def explore_on_ray(address: str, n: int, output: Path, jobs: list, recipe, seed: int, device: str,
                   overwrite: bool = False) -> Path:
    """Run shards 0..n-1 as Ray tasks, then merge them into ``output``; returns ``output``."""
    try:
        import ray
    except ImportError:
        raise UserError("--ray needs Ray, an optional extra: pip install 'softgpt[ray]'") from None
    from softgpt_cli.common import log
    from softgpt_cli.dataformat import merge

    if not 1 <= n <= 100:
        raise UserError(f"--shards must be between 1 and 100, got {n}")
    output = Path(output)
    paths = shard_paths(output, n)
    paths[0].parent.mkdir(parents=True, exist_ok=True)
    local = address == "local"
    try:
        ray.init(address=None if local else address, num_cpus=min(n, os.cpu_count() or 1) if local else None,
                 include_dashboard=False, log_to_driver=False, configure_logging=False)
    except ConnectionError as e:
        raise UserError(f"cannot reach a Ray cluster at {address!r}: {str(e).splitlines()[0]}") from None
    try:
        task = ray.remote(num_cpus=1)(_run_shard)
        refs = {task.remote(str(p), jobs, recipe, seed, device, (i, n), overwrite): i for i, p in enumerate(paths)}
        errors = []
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            i = refs[done[0]]
            err = ray.get(done[0])
            if err:
                errors.append(err)
            log(f"ray: shard {i}/{n} {'failed' if err else 'done'} ({n - len(pending)} of {n})")
    finally:
        ray.shutdown()
    if errors:
        raise UserError(errors[0] + (f" (and {len(errors) - 1} more failed shards)" if len(errors) > 1 else ""))
    merge(paths, output)
    return output
