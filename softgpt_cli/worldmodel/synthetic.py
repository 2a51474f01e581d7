"""Synthetic graph files with real, deterministic dough dynamics, for tests and benchmarks.

The dough is an ellipsoidal blob of K skeletal nodes resting on the floor.
A pressing tool (rolling pin, knife, rolling ball) that goes below the blob's
top flattens it to the tool's height (volume kept, so it spreads) and drags
its centre towards the tool; dual flats squeeze it along x to the plate gap.
So the next state is a function of (s_t, p_{t+1}) that a world model can
learn and persistence ("nothing changes") cannot match.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from softgpt_cli import dataformat as fmt
from softgpt_cli.world import TOOLS


def _template(shape: str, K: int) -> np.ndarray:
    """Fixed node layout (K, 3) of a shape inside the unit ball, so node order is stable."""
    i = np.arange(K) + 0.5
    phi, theta = np.arccos(1 - 2 * i / K), np.pi * (1 + 5 ** 0.5) * i
    u = np.stack([np.cos(theta) * np.sin(phi), np.cos(phi), np.sin(theta) * np.sin(phi)], 1)
    r = 0.35 + 0.5 * (i / K)
    if shape == "cuboid":
        u = np.sign(u) * np.abs(u) ** 0.4  # pushed out to the corners
    elif shape in ("two-balls", "random"):
        u[:, 0] += np.where(np.arange(K) % 2 == 0, -0.6, 0.6)
    return (u * r[:, None] * 0.8).astype(np.float32)


def nearest_link(x: np.ndarray) -> np.ndarray:
    """Index of each node's nearest other node (Point2Skeleton's topology prior), (K,)."""
    d = ((x[:, None] - x[None]) ** 2).sum(-1)
    np.fill_diagonal(d, np.inf)
    return d.argmin(1).astype(np.int16)


def blob(shape: str, axes, centre, K: int = 30) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Skeleton (K, 3), radii (K,) and links (K,) of one blob with semi-axes ``axes`` at ``centre``."""
    u, axes = _template(shape, K), np.asarray(axes, np.float64)
    x = (np.asarray(centre) + axes * u).astype(np.float32)
    radius = (0.6 * axes.min() * (1.1 - np.linalg.norm(u, axis=1))).astype(np.float32)
    return x, radius, nearest_link(x)


def episode(tool: str, shape: str, T: int, K: int = 30, seed: int = 0) -> dict[str, np.ndarray]:
    """One graph-kind episode of T steps of blob dynamics under a scripted noisy tool."""
    rng = np.random.default_rng(seed)
    t = TOOLS[tool]
    size = rng.uniform(0.07, 0.11)
    axes = np.array([size, size * rng.uniform(0.8, 1.2), size])
    volume = axes.prod()
    centre = np.array([rng.uniform(0.4, 0.6), axes[1], rng.uniform(0.4, 0.6)])
    yaw = rng.uniform(-np.pi, np.pi)
    quat = np.array([np.cos(yaw / 2), 0.0, np.sin(yaw / 2), 0.0])
    pos = centre + np.array([rng.normal(0, 0.02), 2 * axes[1] + rng.uniform(0.0, 0.06), rng.normal(0, 0.02)])
    gap = 2 * axes[0] + rng.uniform(0.0, 0.06)
    skel, rad, link, pose, contact = [], [], [], [], []

    def record():
        for store, value in zip((skel, rad, link), blob(shape, axes, centre, K)):
            store.append(value)
        pose.append(np.concatenate([pos, quat, [gap] if t.has_gap else []]).astype(np.float32))

    record()
    for _ in range(T):
        if t.has_gap:  # dual flats: squeeze along x at the blob
            gap = max(0.03, gap - rng.uniform(0.0, 0.03))
            pos = np.array([centre[0], centre[1], centre[2]])
            touch = gap < 2 * axes[0]
            if touch:
                axes[0] = gap / 2
                axes[2] = volume / (axes[0] * axes[1])
        else:  # press: move down and around, flatten when below the top
            pos = pos + np.array([rng.normal(0, 0.01), -rng.uniform(0.0, 0.035), rng.normal(0, 0.01)])
            pos[1] = max(pos[1], 0.03)
            touch = pos[1] < 2 * axes[1] and np.linalg.norm((pos - centre)[[0, 2]]) < 2 * axes[0]
            if touch:
                axes[1] = pos[1] / 2
                axes[0] = axes[2] = np.sqrt(volume / axes[1])
                centre[[0, 2]] += 0.3 * (pos - centre)[[0, 2]]
            centre[1] = axes[1]
        contact.append(bool(touch))
        record()
    action = rng.uniform(-1, 1, (T, t.action_dim)).astype(np.float32)
    return {"skeleton": np.stack(skel), "radius": np.stack(rad), "link": np.stack(link),
            "tool_pose": np.stack(pose), "action": action, "reward": np.zeros(T, np.float32),
            "contact": np.array(contact, bool)}


def write_graph_file(path: str | Path, cells=(("rolling-pin", "ball"), ("knife", "cuboid")),
                     episodes: int = 6, T: int = 12, K: int = 30, seed: int = 0) -> Path:
    """Write a finished graph file of synthetic episodes (seeded train/valid split inside)."""
    w = fmt.DatasetWriter(path, "graph", json.dumps({"name": "synthetic"}), seed, [],
                          {"synthetic": [list(c) for c in cells], "episodes": episodes, "T": T, "K": K},
                          overwrite=True)
    for c, (tool, shape) in enumerate(cells):
        for e in range(episodes):
            w.write_episode(tool, shape, episode(tool, shape, T, K, seed * 100_000 + c * 1000 + e), {"seed": e})
    return w.finalize()
