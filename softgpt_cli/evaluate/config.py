"""Evaluation and whole-pipeline settings."""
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


@dataclass(frozen=True)
class RunConfig:
    RANGES = {  # valid values, checked when a recipe is loaded (not a field: no annotation)
        "seeds": "[0, inf)", "explore_samples": "[-1, inf)",
    }
    tasks: tuple[str, ...] = ("rolling",)
    """Tasks to finetune and evaluate."""
    variants: tuple[str, ...] = ("sac", "s", "sr", "full")
    """Finetune variants to compare."""
    seeds: tuple[int, ...] = (0,)
    """Finetune seeds per variant."""
    cells: tuple[str, ...] = ()
    """Table 1 cells to explore as 'tool/shape' (empty: every cell)."""
    explore_samples: int = 0
    """Contact samples per cell (0: use explore.episodes; -1: Table 1's counts x explore.scale)."""
