"""The four tools as rigid primitives: geometry, pose maths and action semantics (numpy).

A tool pose is position (3) + quaternion wxyz (4) [+ gap (1) for dual flats], the
layout of ``world.Tool.pose_dim``. A tool is made of one or two primitives
(capsule, box, sphere), each with its own centre and orientation; the engine
only ever sees primitives. Local frames: the capsule's axis and the blade's and
plates' thin direction are local x; y is up at the identity orientation.

Everything here is plain numpy so that metrics, tests and pictures use exactly
the geometry the engine collides with (engine.py mirrors ``sdf`` in Taichi).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from softgpt_cli import world

FLOOR_BOUND = 3
"""Wall thickness in grid cells (PlasticineLab's ``bound``): particles live in [3 dx, 1 - 3 dx]."""
WORKSPACE_XZ = (0.1, 0.9)
"""Horizontal range of a tool's centre."""
Y_MAX = 0.9
"""Highest tool centre."""
MIN_GAP = 0.03
"""Smallest distance between the dual flats' inner faces."""
MAX_GAP = 0.7


@dataclass(frozen=True)
class Primitive:
    kind: str
    """'capsule' (axis along local x), 'box' or 'sphere'."""
    size: tuple[float, float, float]
    """capsule: (half-length, radius, 0); box: half extents; sphere: (radius, 0, 0)."""


PRIMITIVES: dict[str, tuple[Primitive, ...]] = {
    "rolling-pin": (Primitive("capsule", (0.15, 0.05, 0.0)),),  # radius 3 cells at 32^3: a dent it leaves is resolved
    # Blade and plates 2 cells thick on the cpu preset's 32^3 grid (4 on the paper's 64^3), the
    # same tool on both: then nodes on both sides of the blade's mid-plane lie inside it and push
    # the dough apart; a blade under a cell thick is not resolved and the dough flows through it.
    "knife": (Primitive("box", (0.032, 0.15, 0.16)),),
    "dual-flats": (Primitive("box", (0.032, 0.06, 0.14)),) * 2,
    "rolling-ball": (Primitive("sphere", (0.06, 0.0, 0.0)),),
}


# ---------------------------------------------------------------- quaternions (wxyz)
def qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ])


def qconj(q: np.ndarray) -> np.ndarray:
    return np.array([q[0], -q[1], -q[2], -q[3]])


def qmat(q: np.ndarray) -> np.ndarray:
    """Rotation matrix (world from local) of a unit quaternion."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def qexp(r: np.ndarray) -> np.ndarray:
    """Quaternion of the rotation vector ``r`` (axis * angle)."""
    r = np.asarray(r, dtype=np.float64)
    a = np.linalg.norm(r)
    if a < 1e-12:
        return np.array([1.0, 0.5 * r[0], 0.5 * r[1], 0.5 * r[2]]) / np.sqrt(1 + 0.25 * a * a)
    return np.concatenate([[np.cos(a / 2)], np.sin(a / 2) * r / a])


def qlog(q: np.ndarray) -> np.ndarray:
    """Rotation vector of a unit quaternion, taking the short way round."""
    q = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    if q[0] < 0:
        q = -q
    s = np.linalg.norm(q[1:])
    if s < 1e-12:
        return 2.0 * q[1:]
    return 2.0 * np.arctan2(s, q[0]) * q[1:] / s


# ---------------------------------------------------------------- tools
class ToolModel:
    """Geometry, pose maths and action semantics of one tool (stateless)."""

    def __init__(self, name: str, floor_y: float):
        self.spec = world.get_tool(name)
        self.name = name
        self.prims = PRIMITIVES[name]
        self.has_gap = self.spec.has_gap
        self.floor_y = floor_y
        lowest = {"capsule": lambda s: s[1], "box": lambda s: s[1], "sphere": lambda s: s[0]}
        # The lowest centre height that keeps the tool's bottom on the floor (identity tilt).
        self.y_min = floor_y + lowest[self.prims[0].kind](self.prims[0].size)

    @property
    def plan_dim(self) -> int:
        """Coordinates LQT plans in: position (3), rotation vector (3) [, gap (1)]."""
        return 7 if self.has_gap else 6

    # ---- primitives
    def prim_poses(self, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Centres (k,3) and quaternions (k,4) of the primitives at a tool pose."""
        p, q = np.asarray(pose[:3], float), np.asarray(pose[3:7], float)
        q = q / np.linalg.norm(q)
        if not self.has_gap:
            return p[None], q[None]
        # The plates sit either side of the centre along local x, inner faces ``gap`` apart.
        off = qmat(q)[:, 0] * (0.5 * pose[7] + self.prims[0].size[0])
        return np.stack([p - off, p + off]), np.stack([q, q])

    def sdf(self, pose: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Signed distance (k, N) from each primitive to ``points`` (N,3); negative inside."""
        centres, quats = self.prim_poses(pose)
        out = []
        for prim, c, q in zip(self.prims, centres, quats):
            local = (np.asarray(points, np.float64) - c) @ qmat(q)  # (N,3) = R^T (x - c)
            out.append(primitive_sdf(prim, local))
        return np.stack(out)

    # ---- actions
    def action_scale(self, move: float, rotate: float, gap: float) -> np.ndarray:
        """Pose change per unit action, per action dimension."""
        if self.name == "rolling-pin":  # roll angle (rad), yaw (rad), vertical (m)
            return np.array([move / self.prims[0].size[1], rotate, move])
        if self.name == "dual-flats":
            return np.array([move] * 3 + [rotate] * 3 + [gap])
        return np.array([move] * 3)

    def next_pose(self, pose: np.ndarray, action: np.ndarray, scale: np.ndarray) -> np.ndarray:
        """The pose one action ahead: the tool's action semantics, clipped to the workspace."""
        a = np.clip(np.asarray(action, np.float64), -1.0, 1.0) * scale
        p, q = np.array(pose[:3], float), np.array(pose[3:7], float)
        new = np.array(pose, dtype=np.float64)
        if self.name == "rolling-pin":
            roll, yaw, dy = a
            axis = qmat(q)[:, 0]
            # Rolling without slipping: the centre moves radius * angle along axis x up.
            p = p + self.prims[0].size[1] * roll * np.cross(axis, [0.0, 1.0, 0.0])
            p[1] += dy
            q = qmul(qexp([0.0, yaw, 0.0]), qmul(q, qexp([roll, 0.0, 0.0])))
        elif self.name == "rolling-ball":
            dp = a
            p = p + dp
            # The ball rolls: its bottom point does not slip on a horizontal move.
            q = qmul(qexp(np.cross([0.0, 1.0, 0.0], dp * [1, 0, 1]) / self.prims[0].size[0]), q)
        elif self.name == "dual-flats":
            p = p + a[:3]
            q = qmul(qexp(a[3:6]), q)
            new[7] = np.clip(pose[7] + a[6], MIN_GAP, MAX_GAP)
        else:  # knife: translation only
            p = p + a
        new[:3] = self.clip_position(p)
        new[3:7] = q / np.linalg.norm(q)
        return new

    def pose_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lowest and highest pose: the workspace, unit quaternions [, the gap range] (float32)."""
        lo = [WORKSPACE_XZ[0], self.y_min, WORKSPACE_XZ[0]] + [-1.0] * 4 + ([MIN_GAP] if self.has_gap else [])
        hi = [WORKSPACE_XZ[1], Y_MAX, WORKSPACE_XZ[1]] + [1.0] * 4 + ([MAX_GAP] if self.has_gap else [])
        return np.array(lo, np.float32), np.array(hi, np.float32)

    def clip_position(self, p: np.ndarray) -> np.ndarray:
        lo = np.array([WORKSPACE_XZ[0], self.y_min, WORKSPACE_XZ[0]])
        hi = np.array([WORKSPACE_XZ[1], Y_MAX, WORKSPACE_XZ[1]])
        return np.clip(p, lo, hi)

    def initial_pose(self, particles: np.ndarray, clearance: float = 0.02) -> np.ndarray:
        """A pose near the dough but not touching it: above it, or around it for the flats."""
        lo, hi = particles.min(0), particles.max(0)
        centre = 0.5 * (lo + hi)
        if self.has_gap:
            # Plates upright either side of the dough along x, bottoms just above the floor.
            gap = float(np.clip(hi[0] - lo[0] + 2 * clearance, MIN_GAP, MAX_GAP))
            p = np.array([centre[0], self.y_min + 0.5 * clearance, centre[2]])
            return np.concatenate([self.clip_position(p), [1.0, 0.0, 0.0, 0.0], [gap]])
        height = {"capsule": self.prims[0].size[1], "box": self.prims[0].size[1],
                  "sphere": self.prims[0].size[0]}[self.prims[0].kind]
        p = np.array([centre[0], hi[1] + height + clearance, centre[2]])
        return np.concatenate([self.clip_position(p), [1.0, 0.0, 0.0, 0.0]])

    # ---- planning coordinates (for LQT)
    def to_plan(self, pose: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """Plan vector of ``pose``: position, rotation vector relative to ``ref``'s orientation [, gap]."""
        r = qlog(qmul(np.asarray(pose[3:7], float), qconj(np.asarray(ref[3:7], float))))
        extra = [pose[7]] if self.has_gap else []
        return np.concatenate([pose[:3], r, extra])

    def from_plan(self, x: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`to_plan` (position re-clipped, gap kept in range)."""
        q = qmul(qexp(x[3:6]), np.asarray(ref[3:7], float))
        extra = [float(np.clip(x[6], MIN_GAP, MAX_GAP))] if self.has_gap else []
        return np.concatenate([self.clip_position(x[:3]), q / np.linalg.norm(q), extra])


def primitive_sdf(prim: Primitive, p: np.ndarray) -> np.ndarray:
    """Signed distance of local points ``p`` (N,3) to one primitive."""
    s = prim.size
    if prim.kind == "sphere":
        return np.linalg.norm(p, axis=1) - s[0]
    if prim.kind == "capsule":
        q = p.copy()
        q[:, 0] -= np.clip(q[:, 0], -s[0], s[0])
        return np.linalg.norm(q, axis=1) - s[1]
    q = np.abs(p) - np.asarray(s)
    return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(1), 0.0)


def surface_samples(prim: Primitive, n: int = 24) -> np.ndarray:
    """Points on a primitive's surface in its local frame (for pictures)."""
    s = prim.size
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, n), np.linspace(-1, 1, n))
    if prim.kind == "sphere":
        th = np.arccos(v)
        pts = s[0] * np.stack([np.sin(th) * np.cos(u), np.cos(th), np.sin(th) * np.sin(u)], -1)
    elif prim.kind == "capsule":
        pts = np.stack([v * s[0], s[1] * np.cos(u), s[1] * np.sin(u)], -1)
    else:
        g = np.linspace(-1, 1, n)
        a, b = np.meshgrid(g, g)
        faces = []
        for ax in range(3):
            for sign in (-1, 1):
                f = np.zeros(a.shape + (3,))
                others = [k for k in range(3) if k != ax]
                f[..., ax], f[..., others[0]], f[..., others[1]] = sign, a, b
                faces.append(f)
        pts = np.concatenate([f.reshape(-1, 3) for f in faces]) * np.asarray(s)
    return pts.reshape(-1, 3)
