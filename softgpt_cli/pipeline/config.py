"""Whole-pipeline settings (``softgpt run``)."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class RunConfig:
    RANGES = {  # valid values, checked when a recipe is loaded (not a field: no annotation)
        "seeds": "[0, inf)", "explore_samples": "[-1, inf)", "envs": "[0, 1024]",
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
    envs: int = 0
    """Scenes simulated in parallel by explore, make-targets, finetune and evaluate (--envs; 0: the
    number of cores). The results do not depend on it, so it is not part of any stage's key."""
