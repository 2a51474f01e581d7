"""Initial dough shapes: ball, two balls, cuboid and scattered pieces, resting on the floor.

Sizes follow PlasticineLab's scenes (unit cube, dough a few tenths across). With
``randomize`` the size and placement are drawn from ``rng``, so exploration sees
both aggregated and scattered layouts; without it the canonical layout is used
(the particles inside are always sampled from ``rng``).
"""
from __future__ import annotations

import numpy as np

from softgpt_cli import world
from softgpt_cli.errors import UserError
from softgpt_cli.tools.base import FLOOR_BOUND

FLOOR_Y = FLOOR_BOUND / 64
"""Height of the floor (the inner face of the bottom wall) at the 64^3 grid; environments pass
their grid's (``ToolModel.floor_y``)."""
BALL_RADIUS = 0.1
TWO_BALLS_RADIUS = 0.07
TWO_BALLS_SEPARATION = 0.26
"""Distance between the two balls' centres."""
CUBOID_SIZE = (0.2, 0.1, 0.2)
"""Smaller than PlasticineLab's 0.25 x 0.1 x 0.25 so that the paper preset (10k particles) has 8 per cell."""
PIECE_RADIUS = 0.04
PIECES = 4


def _ball(n: int, rng: np.random.Generator, centre, radius: float) -> np.ndarray:
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return np.asarray(centre) + d * radius * rng.random((n, 1)) ** (1 / 3)


def _box(n: int, rng: np.random.Generator, lo, size) -> np.ndarray:
    return np.asarray(lo) + rng.random((n, 3)) * np.asarray(size)


def _split(n: int, volumes: np.ndarray) -> np.ndarray:
    """Particles per piece, proportional to volume, summing to n."""
    counts = np.floor(n * volumes / volumes.sum()).astype(int)
    counts[: n - counts.sum()] += 1
    return counts


def _pieces(n: int, rng: np.random.Generator, randomize: bool, floor_y: float) -> tuple[np.ndarray, float]:
    """Small balls scattered around the centre without overlapping (for gathering), and their volume."""
    if not randomize:
        radii = np.full(PIECES, PIECE_RADIUS)
        xs = 0.5 + np.array([-0.15, -0.05, 0.05, 0.15])
        centres = np.stack([xs, FLOOR_Y + radii, 0.5 + np.array([0.03, -0.03, 0.03, -0.03])], 1)
    else:
        k = int(rng.integers(3, 6))
        radii = rng.uniform(0.032, 0.048, k)
        spread = rng.uniform(0.08, 0.16)  # small: aggregated, large: scattered
        centres = np.zeros((0, 3))
        for r in radii:
            for _ in range(1000):
                c = np.array([0.5 + rng.uniform(-spread, spread), FLOOR_Y + r, 0.5 + rng.uniform(-0.05, 0.05)])
                if all(np.linalg.norm(c - o) > r + ro + 0.01 for o, ro in zip(centres, radii)):
                    break
            centres = np.vstack([centres, c])
    counts = _split(n, radii ** 3)
    centres[:, 1] += floor_y - FLOOR_Y
    volume = float(4 / 3 * np.pi * (radii ** 3).sum())
    return np.concatenate([_ball(m, rng, c, r) for m, c, r in zip(counts, centres, radii)]), volume


def make_shape(shape: str, n: int, rng: np.random.Generator, randomize: bool,
               floor_y: float = FLOOR_Y) -> np.ndarray:
    """``n`` particles (n,3) float32 of an initial shape resting on the floor at ``floor_y``."""
    return start_shape(shape, n, rng, randomize, floor_y)[0]


def start_shape(shape: str, n: int, rng: np.random.Generator, randomize: bool,
                floor_y: float = FLOOR_Y) -> tuple[np.ndarray, float]:
    """:func:`make_shape`'s particles and the volume of the solid they fill (imported goals take it)."""
    if shape not in world.SHAPES:
        raise UserError(f"unknown shape {shape!r}; valid shapes: {', '.join(world.SHAPES)}")
    jitter = (lambda a: rng.uniform(-a, a)) if randomize else (lambda a: 0.0)
    scale = (lambda lo, hi: rng.uniform(lo, hi)) if randomize else (lambda lo, hi: 1.0)
    if shape == "ball":
        r = BALL_RADIUS * scale(0.8, 1.2)
        x = _ball(n, rng, [0.5 + jitter(0.05), floor_y + r, 0.5 + jitter(0.05)], r)
        volume = 4 / 3 * np.pi * r ** 3
    elif shape == "two-balls":
        r = TWO_BALLS_RADIUS * scale(0.85, 1.15)
        half = 0.5 * TWO_BALLS_SEPARATION * scale(0.85, 1.15)
        cx, cz = 0.5 + jitter(0.03), 0.5 + jitter(0.03)
        counts = _split(n, np.ones(2))
        x = np.concatenate([_ball(counts[0], rng, [cx - half, floor_y + r, cz], r),
                            _ball(counts[1], rng, [cx + half, floor_y + r, cz], r)])
        volume = 2 * 4 / 3 * np.pi * r ** 3
    elif shape == "cuboid":
        size = np.asarray(CUBOID_SIZE) * [scale(0.8, 1.2), scale(0.8, 1.2), scale(0.8, 1.2)]
        lo = np.array([0.5 - size[0] / 2 + jitter(0.05), floor_y, 0.5 - size[2] / 2 + jitter(0.05)])
        x = _box(n, rng, lo, size)
        volume = float(np.prod(size))
    else:
        x, volume = _pieces(n, rng, randomize, floor_y)
    if shape != "random":  # lowest particle on the floor (sampling leaves a ball's bottom cap empty)
        x[:, 1] -= x[:, 1].min() - floor_y
    return x.astype(np.float32), float(volume)
