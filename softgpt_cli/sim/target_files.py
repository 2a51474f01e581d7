"""Where target files live and how one is read into a Target (below the env, which reads them).

Making them (running the scripted programs in the env) is ``sim.targets``'.
"""
from __future__ import annotations

import os
from pathlib import Path

from softgpt_cli import world
from softgpt_cli.errors import UserError


def targets_dir() -> Path:
    env = os.environ.get("SOFTGPT_TARGETS")
    return Path(env) if env else Path(__file__).resolve().parents[2] / "datasets" / "targets"


def target_path(task: str, directory: Path | None = None) -> Path:
    return (directory or targets_dir()) / f"{world.get_task(task).name}.h5"


def load_target(task: str, path: Path | None = None):
    """The task's :class:`~softgpt_cli.sim.metrics.Target` from its file."""
    from softgpt_cli import dataformat as fmt
    from softgpt_cli.sim.metrics import Target

    path = path or target_path(task)
    if not path.exists():
        raise UserError(f"target file {str(path)!r} does not exist; make it with: softgpt make-targets --task {task}")
    d = fmt.read_target(path)
    if d["task"] != task:
        raise UserError(f"{str(path)!r} is the target of {d['task']!r}, not {task!r}")
    return Target(d["mass"], d["particles"], name=task)
