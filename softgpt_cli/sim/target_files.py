"""Where goal banks live (below everything that reads or writes them).

Making them is ``sim.goals``' (with the task programs of ``sim.targets``); reading one too.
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
