"""Evaluation settings."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class EvaluateConfig:
    RANGES = {  # valid values, checked when a recipe is loaded (not a field: no annotation)
        "episodes": "[1, 16777215]", "threshold": "[0, 1]", "videos": "[0, 16777215]",
    }
    episodes: int = 3
    """Test episodes per policy (their seeds: softgpt_cli/seeds.py, stream "evaluate")."""
    threshold: float = 0.3
    """Normalized incremental IoU a variant must reach for the episodes-to-threshold table."""
    solver: bool = False
    """Also run ``softgpt solve`` (the recipe's [solve] settings) on each test goal and score its solution as
    the reference "solver" beside the oracle: the physics' answer, and the only reference on an imported
    shape. It costs the solver's time per goal (minutes), found once per goal into OUTPUT/solve/."""
    videos: int = 0
    """In ``softgpt run``: an MP4 of each of the first N test episodes of every policy it evaluates
    (dough, tool, the goal as a ghost), linked from report.md; 0: none. ``softgpt evaluate`` takes
    ``--video N`` instead."""
