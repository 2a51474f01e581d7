"""What a tool is: rigid primitives, an action -> pose rule, manipulator nodes, a workspace.

A tool pose is position (3) + quaternion wxyz (4) [+ extra numbers, e.g. the dual
flats' gap]. A tool is made of primitives (capsule, box, sphere), each with its own
centre and orientation; the engine only ever sees primitives, so a new tool made
of them needs no Taichi code. Local frames: a capsule's axis and a thin box's thin
direction are local x; y is up at the identity orientation.

The action -> next-pose rule (:meth:`Tool.move`) is written once, in batched torch,
because thinking differentiates through it; the simulator's numpy
:meth:`Tool.next_pose` calls the same code in float64. Geometry (``sdf``,
``prim_poses``) is numpy, mirrored per primitive by the engine's Taichi SDFs.

Adding a tool: subclass :class:`Tool` in its own module, set the class attributes,
write ``move`` (and ``action_scale`` if the action is not a plain translation), and
``world.register_tool`` it (tests/test_fifth_tool.py does this with a press plate).

numpy and torch are imported inside the methods: world.py registers the tools when
it is imported, and ``softgpt --help`` imports world.py, so it must stay light.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from softgpt_cli import quat

FLOOR_BOUND = 3
"""Wall thickness in grid cells (PlasticineLab's ``bound``): particles live in [3 dx, 1 - 3 dx]."""
WORKSPACE_XZ = (0.1, 0.9)
"""Horizontal range of a tool's centre."""
Y_MAX = 0.9
"""Highest tool centre."""


@dataclass(frozen=True)
class Primitive:
    kind: str
    """'capsule' (axis along local x), 'box' or 'sphere'."""
    size: tuple[float, float, float]
    """capsule: (half-length, radius, 0); box: half extents; sphere: (radius, 0, 0)."""

    @property
    def half_height(self) -> float:
        """Half its height at the identity orientation (centre above its lowest point)."""
        return self.size[0] if self.kind == "sphere" else self.size[1]


class Tool:
    """One tool (stateless apart from the floor height it is placed over)."""

    name: ClassVar[str]
    description: ClassVar[str]
    primitives: ClassVar[tuple[Primitive, ...]]
    action_dim: ClassVar[int] = 3
    """Dimension of the agent's action (the increment that defines the next pose)."""
    pose_dim: ClassVar[int] = 7
    """Dimension of the recorded pose: position (3) + quaternion wxyz (4) [+ extra]."""
    n_nodes: ClassVar[int] = 1
    """Manipulator nodes in the scene graph."""
    has_gap: ClassVar[bool] = False
    """Whether pose[7] is a gap between two plates (planned by LQT as a 7th coordinate)."""
    shapes: ClassVar[tuple[str, ...]] = ()
    """Initial shapes this tool is paired with (the paper's tools: Table 1's cells)."""

    def __init__(self, floor_y: float = 0.0):
        self.floor_y = floor_y
        # The lowest centre height that keeps the tool's bottom on the floor (identity tilt).
        self.y_min = floor_y + self.primitives[0].half_height

    # compatibility names (the engine reads tool.spec.pose_dim and tool.prims)
    @property
    def spec(self) -> "Tool":
        return self

    @property
    def prims(self) -> tuple[Primitive, ...]:
        return self.primitives

    @property
    def plan_dim(self) -> int:
        """Coordinates LQT plans in: position (3), rotation vector (3) [, gap (1)]."""
        return 7 if self.has_gap else 6

    # ---------------------------------------------------------------- geometry (numpy)
    def prim_poses(self, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Centres (k,3) and quaternions (k,4) of the primitives at a tool pose (default: all at the pose)."""
        import numpy as np
        p, q = np.asarray(pose[:3], float), np.asarray(pose[3:7], float)
        q = q / np.linalg.norm(q)
        k = len(self.primitives)
        return np.repeat(p[None], k, 0), np.repeat(q[None], k, 0)

    def sdf(self, pose: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Signed distance (k, N) from each primitive to ``points`` (N,3); negative inside."""
        import numpy as np
        centres, quats = self.prim_poses(pose)
        out = []
        for prim, c, q in zip(self.primitives, centres, quats):
            local = (np.asarray(points, np.float64) - c) @ quat.qmat(q)  # (N,3) = R^T (x - c)
            out.append(primitive_sdf(prim, local))
        return np.stack(out)

    # ---------------------------------------------------------------- actions (torch, once)
    def action_scale(self, move: float, rotate: float, gap: float) -> np.ndarray:
        """Pose change per unit action, per action dimension (default: a translation)."""
        import numpy as np
        return np.array([move] * self.action_dim)

    def move(self, p, q, extra, a):
        """The tool's action semantics on batched torch tensors: scaled action a (..., A) takes
        position p (..., 3), quaternion q (..., 4) and extra pose numbers (..., D-7) to new ones
        (before the workspace clip and normalisation). Default: translation."""
        return p + a, q, extra

    def next_pose_torch(self, pose, action, scale):
        """Batched, differentiable next pose: (..., D), (..., A) in [-1, 1], scale (A,) -> (..., D)."""
        torch = quat._torch()
        a = action.clamp(-1, 1) * torch.as_tensor(scale, dtype=pose.dtype, device=pose.device)
        p, q, extra = self.move(pose[..., :3], pose[..., 3:7], pose[..., 7:], a)
        lo, hi = (torch.as_tensor(b, dtype=pose.dtype, device=pose.device) for b in self.workspace())
        p = torch.maximum(torch.minimum(p, hi), lo)
        return torch.cat([p, q / q.norm(dim=-1, keepdim=True), extra], -1)

    def next_pose(self, pose: np.ndarray, action: np.ndarray, scale: np.ndarray) -> np.ndarray:
        """The pose one action ahead (numpy, float64): :meth:`next_pose_torch` on one pose."""
        import numpy as np
        torch = quat._torch()
        t = lambda x: torch.as_tensor(np.asarray(x, np.float64))  # noqa: E731
        return self.next_pose_torch(t(pose), t(action), t(scale)).numpy()

    def pose_fn(self, scale):
        """The action -> next-pose map as a batched float32 torch function (what thinking calls)."""
        import numpy as np
        scale = np.asarray(scale, np.float32)
        return lambda pose, action: self.next_pose_torch(pose, action, scale)

    # ---------------------------------------------------------------- workspace
    def workspace(self) -> tuple[np.ndarray, np.ndarray]:
        """Lowest and highest tool centre (3,) each."""
        import numpy as np
        return (np.array([WORKSPACE_XZ[0], self.y_min, WORKSPACE_XZ[0]]),
                np.array([WORKSPACE_XZ[1], Y_MAX, WORKSPACE_XZ[1]]))

    def clip_position(self, p: np.ndarray) -> np.ndarray:
        import numpy as np
        return np.clip(p, *self.workspace())

    def extra_bounds(self) -> tuple[list[float], list[float]]:
        """Lowest and highest extra pose numbers (after the quaternion); default: there are none."""
        return [], []

    def pose_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lowest and highest pose (float32): the workspace, unit quaternions, the extra numbers."""
        import numpy as np
        (lo, hi), (elo, ehi) = self.workspace(), self.extra_bounds()
        return (np.array([*lo, -1.0, -1.0, -1.0, -1.0, *elo], np.float32),
                np.array([*hi, 1.0, 1.0, 1.0, 1.0, *ehi], np.float32))

    def initial_pose(self, particles: np.ndarray, clearance: float = 0.02) -> np.ndarray:
        """A pose near the dough but not touching it (default: above it)."""
        import numpy as np
        lo, hi = particles.min(0), particles.max(0)
        centre = 0.5 * (lo + hi)
        p = np.array([centre[0], hi[1] + self.primitives[0].half_height + clearance, centre[2]])
        return np.concatenate([self.clip_position(p), [1.0, 0.0, 0.0, 0.0]])

    # ---------------------------------------------------------------- planning coordinates (LQT)
    def to_plan(self, pose: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """Plan vector of ``pose``: position, rotation vector relative to ``ref``'s orientation [, gap]."""
        import numpy as np
        r = quat.qlog(quat.qmul(np.asarray(pose[3:7], float), quat.qconj(np.asarray(ref[3:7], float))))
        extra = [pose[7]] if self.has_gap else []
        return np.concatenate([pose[:3], r, extra])

    def from_plan(self, x: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`to_plan` (position re-clipped, extra numbers kept in range)."""
        import numpy as np
        q = quat.qmul(quat.qexp(x[3:6]), np.asarray(ref[3:7], float))
        return np.concatenate([self.clip_position(x[:3]), q / np.linalg.norm(q), self.clip_extra(x[6:])])

    def clip_extra(self, extra: np.ndarray) -> np.ndarray:
        """Keep the extra pose numbers (after the quaternion) in range (default: there are none)."""
        import numpy as np
        return np.asarray(extra, float)[:0]

    # ---------------------------------------------------------------- scene-graph nodes (torch)
    def graph_nodes(self, pose):
        """Manipulator node positions (..., n_nodes, 3) and plate sides (n_nodes,) at poses (..., Dmax).

        Default: one node at the tool's centre, side 0.
        """
        return pose[..., None, :3], pose.new_zeros(1)

    def graph_gap(self, pose):
        """The gap feature (..., 1) of the manipulator nodes (0 for a tool without one)."""
        return pose[..., 7:8] * 0


def primitive_sdf(prim: Primitive, p: np.ndarray) -> np.ndarray:
    """Signed distance of local points ``p`` (N,3) to one primitive."""
    import numpy as np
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
    import numpy as np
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
