"""What a person sees while a stage runs: log lines, warnings and progress bars on stderr.

Light (rich loads when first used), and below everything that reports progress, the
simulator's goal banks included, so no stage module has to import the CLI frame for it.
"""
from __future__ import annotations

import contextlib
import signal
import threading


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

    @staticmethod
    def verbose() -> bool:
        """``softgpt --verbose``: libraries' own chatter (Taichi's banner) on stderr too. An
        environment variable, so the scene workers (other processes) see it as well."""
        import os
        return os.environ.get("SOFTGPT_VERBOSE", "") not in ("", "0")

    @classmethod
    def log(cls, msg: str) -> None:
        if not cls.quiet:
            cls.get().print(msg)

    @classmethod
    def warn(cls, msg: str) -> None:
        cls.get().print(f"[yellow]warning:[/yellow] {msg}", soft_wrap=True)  # one line: the terminal wraps it

    @classmethod
    def progress_note(cls, done: int, total: int, unit: str) -> None:
        """Record how far the stage is (shown if the user interrupts it)."""
        cls.note = (int(done), int(total), unit)

    @classmethod
    @contextlib.contextmanager
    def keep_together(cls):
        """Hold Ctrl-C back until the block ends: a unit of work written to disk and the count
        shown after an interrupt change together (else the message could miss the last one)."""
        if threading.current_thread() is not threading.main_thread():
            yield
            return
        caught = []
        previous = signal.signal(signal.SIGINT, lambda *a: caught.append(a))
        try:
            yield
        finally:
            signal.signal(signal.SIGINT, previous)
        if caught:
            raise KeyboardInterrupt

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


def table_console():
    """A rich console on stdout for a command's tables (what it reports), at most 100 columns wide."""
    from rich.console import Console as RichConsole
    con = RichConsole()
    con.width = min(con.width, 100)
    return con


def watch_steps(env, on_step) -> None:
    """Call ``on_step(info)`` after every ``env.step`` (step-level progress bars), leaving the
    stage's own episode loop as it is."""
    step = env.step

    def stepped(action):
        out = step(action)
        on_step(out[-1])
        return out

    env.step = stepped
