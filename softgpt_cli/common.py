"""What every stage command shares: its options, the recipe, console output, errors.

Stage commands live beside their stage (``softgpt_cli/<stage>/command.py``),
import only click at module level, and decorate themselves with
:func:`stage_options` so the shared options are defined once.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import click

from softgpt_cli.errors import UserError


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


def stage_options(default_output: str | None = None, output_help: str = "Output file."):
    """Add --recipe, --set, --seed, --device, -o/--output, --resume/--overwrite, --quiet.

    The wrapped function receives one ``args: StageArgs`` instead of the seven options.
    """

    def deco(fn):
        @click.option("--recipe", "recipe_path", type=click.Path(dir_okay=False),
                      help="TOML recipe whose values override the defaults [default: none, the built-in defaults].")
        @click.option("--set", "sets", multiple=True, metavar="KEY=VALUE",
                      help="Override one recipe key, e.g. --set sim.n_particles=500 (repeatable) [default: none].")
        @click.option("--seed", type=int, default=0, show_default=True, help="Random seed.")
        @click.option("--device", type=click.Choice(["cpu", "cuda"]), default="cpu",
                      show_default=True, help="Where simulation and training run.")
        @click.option("-o", "--output", type=click.Path(path_type=Path), default=default_output,
                      help=output_help + (f" [default: {default_output}]" if default_output else ""))
        @click.option("--resume/--overwrite", "resume", default=True,
                      help="Continue an output made with the same settings, or start it anew [default: --resume].")
        @click.option("--quiet", is_flag=True, help="No progress bars or log lines.")
        @functools.wraps(fn)
        def wrapper(*a, recipe_path, sets, seed, device, output, resume, quiet, **kw):
            args = StageArgs(recipe_path, tuple(sets), seed, device, output, not resume, quiet)
            Console.quiet, Console.note = quiet, None
            return fn(*a, args=args, **kw)

        return wrapper

    return deco


class Console:
    """rich output on stderr; log lines go through it so they don't break progress bars."""
    quiet = False
    _console = None
    note: tuple[int, int, str] | None = None
    """(done, total, unit) of the running stage, for the message after Ctrl-C."""

    @classmethod
    def get(cls):
        if cls._console is None:
            from rich.console import Console as RichConsole
            cls._console = RichConsole(stderr=True)
        return cls._console

    @classmethod
    def log(cls, msg: str) -> None:
        if not cls.quiet:
            cls.get().print(msg)

    @classmethod
    def warn(cls, msg: str) -> None:
        cls.get().print(f"[yellow]warning:[/yellow] {msg}")

    @classmethod
    def progress_note(cls, done: int, total: int, unit: str) -> None:
        """Record how far the stage is (shown if the user interrupts it)."""
        cls.note = (int(done), int(total), unit)

    @classmethod
    def progress(cls):
        """A rich Progress with elapsed time and ETA, as a context manager (disabled under --quiet)."""
        from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn,
                                   TimeRemainingColumn)
        return Progress(TextColumn("{task.description}"), BarColumn(bar_width=24), MofNCompleteColumn(),
                        TimeElapsedColumn(), TextColumn("eta"), TimeRemainingColumn(),
                        console=cls.get(), disable=cls.quiet, transient=False)


log = Console.log
warn = Console.warn


def watch_steps(env, on_step) -> None:
    """Call ``on_step(info)`` after every ``env.step`` (step-level progress bars), leaving the
    stage's own episode loop as it is."""
    step = env.step

    def stepped(action):
        out = step(action)
        on_step(out[-1])
        return out

    env.step = stepped


def require_file(path) -> Path:
    p = Path(path)
    if not p.exists():
        raise UserError(f"file {str(p)!r} does not exist")
    return p
