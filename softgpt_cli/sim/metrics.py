"""PlasticineLab's shape metrics on the 64^3 mass grid (numpy, vectorised).

    mass       m = B-spline splat of particle masses (particle mass (dx/2)^2, their quirk)
    density    sum |m - m_target|
    SDF        sum sdf_target * m,  sdf_target = distance (in cells) to the nearest node
               the target occupies (0 inside)
    contact    sum over tool primitives of (min over particles of max(sdf_tool, 0))^2
    loss       10 density + 10 SDF + 1 contact
    soft IoU   I = sum(a b) / (max a max b),  U = sum a / max a + sum b / max b,  I / (U - I)
    normalized incremental IoU = clip((IoU - IoU_0) / (IoU_target - IoU_0), 0, 1)

IoU_target is the target's IoU with itself (below 1: the IoU is soft), IoU_0 the
initial state's; :class:`Tracker`, made at reset, keeps IoU_0.
"""
from __future__ import annotations

from typing import Callable

import numpy as np
from scipy.ndimage import distance_transform_edt

from softgpt_cli.errors import UserError

METRICS = ("iou", "norm_inc_iou", "sdf_loss", "density_loss")
"""What the env reports against the goal each step (its info), finetune logs and evaluate scores."""
LOSS_WEIGHTS = {"density": 10.0, "sdf": 10.0, "contact": 1.0}
"""PlasticineLab's weights of the loss terms."""
OCCUPIED_FRACTION = 0.25
"""A node is occupied when its mass is at least this fraction of a full interior node's."""


def particle_mass(grid: int = 64) -> float:
    """PlasticineLab's particle mass: volume (dx/2)^2 times density 1."""
    return (0.5 / grid) ** 2


def mass_grid(particles: np.ndarray, grid: int = 64, p_mass: float | None = None) -> np.ndarray:
    """Quadratic B-spline splat of particle masses onto a (g,g,g) float32 grid (node i at i dx)."""
    p_mass = particle_mass(grid) if p_mass is None else p_mass
    X = np.asarray(particles, dtype=np.float64) * grid
    base = np.clip(np.floor(X - 0.5).astype(np.int64), 0, grid - 3)  # (N,3)
    fx = X - base
    w = np.stack([0.5 * (1.5 - fx) ** 2, 0.75 - (fx - 1) ** 2, 0.5 * (fx - 0.5) ** 2])  # (3 offsets, N, 3 axes)
    weights = w[:, None, None, :, 0] * w[None, :, None, :, 1] * w[None, None, :, :, 2]  # (3,3,3,N)
    o = np.arange(3)
    idx = ((base[:, 0] + o[:, None, None, None]) * grid + (base[:, 1] + o[None, :, None, None])) * grid \
        + (base[:, 2] + o[None, None, :, None])  # (3,3,3,N)
    m = np.bincount(idx.ravel(), weights.ravel() * p_mass, minlength=grid ** 3)
    return m.reshape(grid, grid, grid).astype(np.float32)


def occupancy(mass: np.ndarray) -> np.ndarray:
    """Boolean grid of the nodes the dough occupies.

    "Full interior node" is the 90th percentile of the non-empty nodes' masses, so the
    threshold follows the particle density instead of a constant tuned to one size.
    """
    nz = mass[mass > 0]
    if nz.size == 0:
        return np.zeros(mass.shape, dtype=bool)
    return mass >= OCCUPIED_FRACTION * np.percentile(nz, 90)


def mass_views(particles: np.ndarray, grid: int) -> np.ndarray:
    """(3, g, g) mass summed along y (from above), z (from the front) and x (from the side), as a
    share of the dough's mass times g^2 (mass spread evenly over a view would read 1 everywhere)."""
    m = mass_grid(particles, grid).astype(np.float64)
    return (np.stack([m.sum(1), m.sum(2), m.sum(0)]) * grid ** 2 / m.sum()).astype(np.float32)


def pool_cells(a: np.ndarray, cells: int) -> np.ndarray:
    """Average-pool the last two axes of a (..., g, g) array to (..., cells, cells)."""
    g = a.shape[-1]
    if g % cells:
        raise UserError(f"{cells} cells must divide the sim grid ({g})")
    k = g // cells
    return a.reshape(*a.shape[:-2], cells, k, cells, k).mean((-3, -1))


def soft_iou(a: np.ndarray, b: np.ndarray) -> float:
    """PlasticineLab's soft IoU of two mass grids."""
    ma, mb = float(a.max()), float(b.max())
    if ma <= 0 or mb <= 0:
        return 0.0
    inter = float((a.astype(np.float64) * b).sum()) / (ma * mb)
    union = float(a.sum(dtype=np.float64)) / ma + float(b.sum(dtype=np.float64)) / mb
    return inter / (union - inter)


class Target:
    """A goal shape: its mass grid, the SDF of its occupied nodes and its self-IoU."""

    def __init__(self, mass: np.ndarray, particles: np.ndarray | None = None, name: str = "target"):
        self.mass = np.asarray(mass, dtype=np.float32)
        self.grid = self.mass.shape[0]
        self.particles = particles
        self.name = name
        self.occupied = occupancy(self.mass)
        self.sdf = distance_transform_edt(~self.occupied).astype(np.float32)  # cells
        self.self_iou = soft_iou(self.mass, self.mass)

    @classmethod
    def from_particles(cls, particles: np.ndarray, grid: int = 64, name: str = "target") -> "Target":
        return cls(mass_grid(particles, grid), np.asarray(particles, np.float32), name)

    def rescaled(self, total_mass: float) -> "Target":
        """The same shape holding ``total_mass`` (for scenes with another particle count)."""
        s = total_mass / float(self.mass.sum(dtype=np.float64))
        return Target(self.mass * s, self.particles, self.name)


def contact_loss(particles: np.ndarray, tool_positions: np.ndarray,
                 tool_sdf: Callable[[np.ndarray], np.ndarray] | None = None) -> float:
    """Sum over tool primitives of the squared gap between the tool and the dough.

    With ``tool_sdf`` (points (N,3) -> distances (k,N)) the gap is to the tool's
    surface; without it, to the primitives' centres ``tool_positions`` (k,3).
    """
    if tool_sdf is not None:
        d = tool_sdf(particles)
    else:
        c = np.asarray(tool_positions, np.float64).reshape(-1, 3)
        d = np.linalg.norm(particles[None, :, :] - c[:, None, :], axis=2)
    gap = np.maximum(d.min(axis=1), 0.0)
    return float((gap ** 2).sum())


def measure(particles: np.ndarray, target: Target, tool_positions: np.ndarray,
            iou_0: float | None = None,
            tool_sdf: Callable[[np.ndarray], np.ndarray] | None = None) -> dict:
    """All metrics of ``particles`` against ``target``; norm_inc_iou is NaN without ``iou_0``."""
    m = mass_grid(particles, target.grid)
    density = float(np.abs(m - target.mass).sum(dtype=np.float64))
    sdf = float((target.sdf * m).sum(dtype=np.float64))
    contact = contact_loss(particles, tool_positions, tool_sdf)
    w = LOSS_WEIGHTS
    iou = soft_iou(m, target.mass)
    norm = float("nan")
    if iou_0 is not None:
        span = target.self_iou - iou_0
        # A target equal to the start (span 0) has nothing to gain: report 0.
        norm = float(np.clip((iou - iou_0) / span, 0.0, 1.0)) if abs(span) > 1e-9 else 0.0
    return {
        "density_loss": density,
        "sdf_loss": sdf,
        "contact_loss": contact,
        "loss": w["density"] * density + w["sdf"] * sdf + w["contact"] * contact,
        "iou": iou,
        "norm_inc_iou": norm,
    }


class Tracker:
    """Metrics over one episode: keeps IoU_0 and the initial loss, made at reset."""

    def __init__(self, target: Target, particles0: np.ndarray, tool_positions: np.ndarray,
                 tool_sdf: Callable[[np.ndarray], np.ndarray] | None = None):
        self.target = target
        self.iou_0 = soft_iou(mass_grid(particles0, target.grid), target.mass)
        self.initial = measure(particles0, target, tool_positions, self.iou_0, tool_sdf)

    def measure(self, particles: np.ndarray, tool_positions: np.ndarray,
                tool_sdf: Callable[[np.ndarray], np.ndarray] | None = None) -> dict:
        return measure(particles, self.target, tool_positions, self.iou_0, tool_sdf)
