"""What every stage command shares: its options, the recipe, console output, errors.

Stage commands live beside their stage (``softgpt_cli/<stage>/command.py``),
import only click at module level, and decorate themselves with
:func:`stage_options` so the shared options are defined once.
"""
from __future__ import annotations

import contextlib
import functools
from dataclasses import dataclass
from pathlib import Path

import click



def evenly_spaced(n: int, k: int) -> list[int]:
    """``min(n, k)`` distinct indices spread evenly over ``range(n)``, first and last included
    (held-out episodes or windows to evaluate, frames to show)."""
    return sorted({round(i * (n - 1) / max(1, k - 1)) for i in range(k)}) if n > k else list(range(n))


@dataclass(frozen=True)
class StageArgs:
    """The shared options of one stage invocation."""
    recipe_path: str | None
    sets: tuple[str, ...]
    seed: int
    device: str
    output: Path | None
    overwrite: bool
    quiet: bool

    def recipe(self):
        from softgpt_cli.config import load_recipe
        return load_recipe(self.recipe_path, self.sets)


def stage_options(default_output: str | None = None, output_help: str = "Output file.", *,
                  recipe_option: bool = True, resume_option: bool = True, seed_help: str = "Random seed."):
    """Add --recipe, --set, --seed, --device, -o/--output, --resume/--overwrite, --quiet.

    The wrapped function receives one ``args: StageArgs`` instead of the seven options.
    ``recipe_option``/``resume_option`` False leave out --recipe (a command that takes the recipe
    as its argument) and --resume/--overwrite (a command that always continues its output).
    """

    def deco(fn):
        options = []
        if recipe_option:
            options.append(click.option(
                "--recipe", "recipe_path", type=click.Path(dir_okay=False),
                help="TOML recipe whose values override the defaults [default: none, the built-in defaults]."))
        options += [
            click.option("--set", "sets", multiple=True, metavar="KEY=VALUE",
                         help="Override one recipe key, e.g. --set sim.n_particles=500 (repeatable) [default: none]."),
            click.option("--seed", type=int, default=0, show_default=True, help=seed_help),
            click.option("--device", type=click.Choice(["cpu", "cuda"]), default="cpu",
                         show_default=True, help="Where simulation and training run."),
            click.option("-o", "--output", type=click.Path(path_type=Path), default=default_output,
                         help=output_help + (f" [default: {default_output}]" if default_output else "")),
        ]
        if resume_option:
            options.append(click.option(
                "--resume/--overwrite", "resume", default=True,
                help="Continue an output made with the same settings, or start it anew [default: --resume]."))
        options.append(click.option("--quiet", is_flag=True, help="No progress bars or log lines."))

        @functools.wraps(fn)
        def wrapper(*a, sets, seed, device, output, quiet, **kw):
            from softgpt_cli.seeds import check_seed
            recipe_path = kw.pop("recipe_path") if recipe_option else None  # else the command's own argument
            resume = kw.pop("resume") if resume_option else True
            args = StageArgs(recipe_path, tuple(sets), check_seed(seed), device, output, not resume, quiet)
            Console.quiet, Console.note = quiet, None
            return fn(*a, args=args, **kw)

        for option in reversed(options):
            wrapper = option(wrapper)
        return wrapper

    return deco


def check_episodes_video(episodes: int | None, video: int) -> None:
    """--episodes (at least 1 when given) and --video (at least 0) of a command that runs test episodes."""
    from softgpt_cli.errors import UserError
    if episodes is not None and episodes < 1:
        raise UserError(f"--episodes must be at least 1, got {episodes}")
    if video < 0:
        raise UserError(f"--video must be at least 0, got {video}")


def default_envs() -> int:
    """Scenes in parallel when none are asked for: one per core."""
    import os
    return os.cpu_count() or 1


def envs_option(fn):
    """``--envs B``: scenes in parallel (sim/vec.py); the command receives ``envs`` (checked, an int)."""
    @click.option("--envs", type=int, default=None,
                  help="Scenes simulated in parallel, one worker process each; the data does not depend on it "
                       "[default: the number of cores].")
    @functools.wraps(fn)
    def wrapper(*a, envs, **kw):
        from softgpt_cli.sim.vec import check_envs  # before the stage loads anything heavy
        return fn(*a, envs=check_envs(default_envs() if envs is None else envs), **kw)
    return wrapper


from softgpt_cli.console import Console, log, warn, watch_steps  # noqa: E402,F401 (their home; re-exported)


@contextlib.contextmanager
def torch_threads(n: int):
    """Run a stage's torch work on ``n`` CPU threads (0: leave torch's setting), restored after."""
    import torch

    before = torch.get_num_threads()
    if n > 0:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


@contextlib.contextmanager
def evaluating(module):
    """``module`` in eval mode (no dropout) for the block, its own mode restored after."""
    was_training = module.training
    module.eval()
    try:
        yield module
    finally:
        module.train(was_training)
