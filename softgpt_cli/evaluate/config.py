"""Evaluation settings."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class EvaluateConfig:
    RANGES = {  # valid values, checked when a recipe is loaded (not a field: no annotation)
        "episodes": "[1, inf)", "seed_offset": "[0, inf)", "threshold": "[0, 1]",
    }
    episodes: int = 3
    """Test episodes per policy."""
    seed_offset: int = 1_000_000
    """Test seeds start here, disjoint from training seeds."""
    threshold: float = 0.3
    """Normalized incremental IoU a variant must reach for the episodes-to-threshold table."""
