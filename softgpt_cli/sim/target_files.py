"""Where target files live and how one is read into a Target (below the env, which reads them).

Making them (running the scripted programs in the env) is ``sim.targets``'.
"""
from __future__ import annotations

import os
from pathlib import Path

from softgpt_cli import world


def targets_dir() -> Path:
    env = os.environ.get("SOFTGPT_TARGETS")
    return Path(env) if env else Path(__file__).resolve().parents[2] / "datasets" / "targets"


def target_path(task: str, directory: Path | None = None) -> Path:
    return (directory or targets_dir()) / f"{world.get_task(task).name}.h5"


def load_target(task: str, path: Path | None = None):
    """The first training goal's :class:`~softgpt_cli.sim.metrics.Target` of the task's goal bank."""
    from softgpt_cli.sim.goals import read_bank
    return read_bank(path or target_path(task), task).split("train")[0].target
