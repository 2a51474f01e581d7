"""Evaluation settings."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class EvaluateConfig:
    episodes: int = 3
    """Test episodes per policy."""
    seed_offset: int = 1_000_000
    """Test seeds start here, disjoint from training seeds."""
    threshold: float = 0.3
    """Normalized incremental IoU a variant must reach for the episodes-to-threshold table."""
