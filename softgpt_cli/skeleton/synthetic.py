"""Analytic dough-like surface clouds, and interaction files made of them.

For tests and benchmarks: they let the skeleton stage run without the simulator.
Clouds are area-uniform surface samples in the dough's units (unit cube).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np


def _unit(rng, n):
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def sphere_cloud(n: int, centre=(0.5, 0.1, 0.5), radius: float = 0.1, rng=None) -> np.ndarray:
    """(n, 3) points on a sphere."""
    rng = rng or np.random.default_rng(0)
    return (np.asarray(centre) + radius * _unit(rng, n)).astype(np.float32)


def ellipsoid_cloud(n: int, centre=(0.5, 0.1, 0.5), radii=(0.1, 0.1, 0.1), rng=None) -> np.ndarray:
    """(n, 3) points on an axis-aligned ellipsoid (area-uniform by rejection)."""
    rng = rng or np.random.default_rng(0)
    r = np.asarray(radii, dtype=np.float64)
    out = np.empty((0, 3))
    while len(out) < n:
        u = _unit(rng, 4 * n)
        # Area element of the map u -> r*u is |r| * |u / r|; accept in proportion to it.
        g = np.linalg.norm(u / r, axis=1) * np.prod(r)
        out = np.concatenate([out, u[rng.random(4 * n) < g / g.max()] * r])
    return (np.asarray(centre) + out[:n]).astype(np.float32)


def capsule_cloud(n: int, centre=(0.5, 0.1, 0.5), half_length: float = 0.25, radius: float = 0.04,
                  rng=None) -> np.ndarray:
    """(n, 3) points on a capsule along x: a cylinder of ``half_length`` with hemispherical caps."""
    rng = rng or np.random.default_rng(0)
    a_cyl, a_caps = 4 * np.pi * radius * half_length, 4 * np.pi * radius ** 2
    on_cyl = rng.random(n) < a_cyl / (a_cyl + a_caps)
    m = int(on_cyl.sum())
    th = rng.random(m) * 2 * np.pi
    cyl = np.stack([(2 * rng.random(m) - 1) * half_length, radius * np.cos(th), radius * np.sin(th)], 1)
    caps = radius * _unit(rng, n - m)
    caps[:, 0] += np.where(caps[:, 0] > 0, half_length, -half_length)
    return (np.asarray(centre) + np.concatenate([cyl, caps])).astype(np.float32)


def box_cloud(n: int, centre=(0.5, 0.1, 0.5), half=(0.1, 0.06, 0.1), rng=None) -> np.ndarray:
    """(n, 3) points on the surface of an axis-aligned box with half-extents ``half``."""
    rng = rng or np.random.default_rng(0)
    h = np.asarray(half, dtype=np.float64)
    areas = np.array([h[1] * h[2], h[0] * h[2], h[0] * h[1]] * 2)
    face = rng.choice(6, size=n, p=areas / areas.sum())
    p = (2 * rng.random((n, 3)) - 1) * h
    axis = face % 3
    p[np.arange(n), axis] = np.where(face < 3, 1.0, -1.0) * h[axis]
    return (np.asarray(centre) + p).astype(np.float32)


def two_balls_cloud(n: int, gap: float = 0.25, radius: float = 0.07, rng=None) -> np.ndarray:
    """(n, 3) points on two equal spheres whose centres are ``gap`` apart along x."""
    rng = rng or np.random.default_rng(0)
    a = sphere_cloud(n // 2, (0.5 - gap / 2, 0.1, 0.5), radius, rng)
    b = sphere_cloud(n - n // 2, (0.5 + gap / 2, 0.1, 0.5), radius, rng)
    return np.concatenate([a, b])


def rolling_episode(n_points: int, steps: int, rng, shape: str = "ball") -> np.ndarray:
    """(steps+1, n_points, 3): a ball or box squashed flatter every step at constant volume,
    roughly what the rolling pin does to the dough."""
    frames = []
    base = 0.08 + 0.03 * rng.random()
    flat = 0.5 + 0.3 * rng.random()  # final height / initial height
    for t in range(steps + 1):
        s = 1 - (1 - flat) * t / max(steps, 1)  # height factor
        radii = (base / np.sqrt(s), base * s, base / np.sqrt(s))
        centre = (0.5, radii[1], 0.5)
        if shape == "ball":
            frames.append(ellipsoid_cloud(n_points, centre, radii, rng))
        else:
            frames.append(box_cloud(n_points, centre, radii, rng))
    return np.stack(frames)


def write_interaction_file(path: str | Path, n_episodes: int = 4, steps: int = 5,
                           n_points: int = 256, seed: int = 0) -> Path:
    """A small interaction file of :func:`rolling_episode` clouds (balls and cuboids) with
    the schema's tool pose, action, reward and contact, written through the dataset module."""
    from softgpt_cli import dataformat as fmt

    rng = np.random.default_rng(seed)
    w = fmt.DatasetWriter(path, "interaction", "{}", seed, [], {"synthetic": seed}, overwrite=True)
    for e in range(n_episodes):
        shape = ("ball", "cuboid")[e % 2]
        pts = rolling_episode(n_points, steps, rng, "ball" if shape == "ball" else "box")
        w.write_episode("rolling-pin", shape, {
            "points": pts,
            "tool_pose": rng.normal(size=(steps + 1, 7)).astype(np.float32),
            "action": rng.uniform(-1, 1, size=(steps, 3)).astype(np.float32),
            "reward": rng.normal(size=steps).astype(np.float32),
            "contact": rng.random(steps) < 0.5,
        }, {})
    return w.finalize()
