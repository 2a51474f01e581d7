"""Headless pictures of dough states (matplotlib Agg): one state, or a row of snapshots."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from softgpt_cli.quat import qmat
from softgpt_cli.tools.base import surface_samples
from softgpt_cli.world import make_tool

MAX_DRAWN = 4000
"""Particles drawn per panel (an even subsample above this keeps files small)."""


def _tool_points(tool_name: str, pose) -> np.ndarray:
    model = make_tool(tool_name, floor_y=0.0)
    centres, quats = model.prim_poses(np.asarray(pose, float))
    pts = [surface_samples(p) @ qmat(q).T + c for p, c, q in zip(model.primitives, centres, quats)]
    return np.concatenate(pts)


def _draw(ax, particles, tool_name, pose, title):
    x = np.asarray(particles)
    if len(x) > MAX_DRAWN:
        x = x[:: int(np.ceil(len(x) / MAX_DRAWN))]
    # World y is up; matplotlib's 3-D z is up, so plot (x, z, y).
    ax.scatter(x[:, 0], x[:, 2], x[:, 1], s=1.0, c=x[:, 1], cmap="copper", vmin=0.0, vmax=0.35, linewidths=0)
    if tool_name is not None and pose is not None:
        t = _tool_points(tool_name, pose)
        ax.scatter(t[:, 0], t[:, 2], t[:, 1], s=1.5, c="tab:blue", alpha=0.5, linewidths=0)
    ax.set_xlim(0.15, 0.85)
    ax.set_ylim(0.15, 0.85)
    ax.set_zlim(0.0, 0.5)
    ax.set_box_aspect((1, 1, 0.5 / 0.7))
    ax.view_init(elev=25, azim=-60)
    ax.set_xlabel("x")
    ax.set_ylabel("z")
    ax.set_zlabel("y")
    ax.tick_params(labelsize=6)
    if title:
        ax.set_title(title, fontsize=9)


def render_state(particles: np.ndarray, tool_name: str | None, pose, path, title: str | None = None) -> Path:
    """Write a PNG of the dough particles and the tool at ``pose``; returns the path."""
    return render_sequence([(particles, pose)], tool_name, path, [title] if title else None)


def render_sequence(frames: list, tool_name: str | None, path, titles: list | None = None) -> Path:
    """Write one PNG with a row of snapshots, one per (particles, pose) frame."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(frames)
    fig = plt.figure(figsize=(3.2 * n, 3.2), dpi=100)
    for i, (particles, pose) in enumerate(frames):
        ax = fig.add_subplot(1, n, i + 1, projection="3d")
        _draw(ax, particles, tool_name, pose, titles[i] if titles else None)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def render_array(particles: np.ndarray, tool_name: str | None, pose) -> np.ndarray:
    """The same picture as an RGB array (H, W, 3) uint8, for gymnasium's rgb_array mode."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(3.2, 3.2), dpi=100)
    _draw(fig.add_subplot(1, 1, 1, projection="3d"), particles, tool_name, pose, None)
    fig.canvas.draw()
    img = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return img
