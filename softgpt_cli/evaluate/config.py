"""Evaluation settings."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class EvaluateConfig:
    RANGES = {  # valid values, checked when a recipe is loaded (not a field: no annotation)
        "episodes": "[1, 16777215]", "threshold": "[0, 1]",
    }
    episodes: int = 3
    """Test episodes per policy (their seeds: softgpt_cli/seeds.py, stream "evaluate")."""
    threshold: float = 0.3
    """Normalized incremental IoU a variant must reach for the episodes-to-threshold table."""
