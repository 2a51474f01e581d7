"""The dual flats: two facing plates, translated, rotated, opened and closed (pose[7] = gap)."""
from __future__ import annotations

from softgpt_cli import quat
from softgpt_cli.tools.base import Primitive, Tool

MIN_GAP = 0.03
"""Smallest distance between the plates' inner faces."""
MAX_GAP = 0.7


class DualFlats(Tool):
    name = "dual-flats"
    description = "two facing plates; translation, rotation, gap"
    primitives = (Primitive("box", (0.032, 0.06, 0.14)),) * 2  # 2 cells thick at 32^3 (see knife.py)
    action_dim = 7
    pose_dim = 8
    n_nodes = 2
    has_gap = True
    shapes = ("two-balls", "random")

    def prim_poses(self, pose):
        import numpy as np
        p, q = np.asarray(pose[:3], float), np.asarray(pose[3:7], float)
        q = q / np.linalg.norm(q)
        # The plates sit either side of the centre along local x, inner faces ``gap`` apart.
        off = quat.qmat(q)[:, 0] * (0.5 * pose[7] + self.primitives[0].size[0])
        return np.stack([p - off, p + off]), np.stack([q, q])

    def action_scale(self, move, rotate, gap):
        """[translation (m) x3, rotation vector (rad) x3, gap (m)] per unit action."""
        import numpy as np
        return np.array([move] * 3 + [rotate] * 3 + [gap])

    def move(self, p, q, extra, a):
        return p + a[..., :3], quat.qmul(quat.qexp(a[..., 3:6]), q), (extra + a[..., 6:7]).clamp(MIN_GAP, MAX_GAP)

    def extra_bounds(self):
        return [MIN_GAP], [MAX_GAP]

    def clip_extra(self, extra):
        import numpy as np
        return np.clip(np.asarray(extra, float)[:1], MIN_GAP, MAX_GAP)

    def initial_pose(self, particles, clearance=0.02):
        """Plates upright either side of the dough along x, bottoms just above the floor."""
        import numpy as np
        lo, hi = particles.min(0), particles.max(0)
        centre = 0.5 * (lo + hi)
        gap = float(np.clip(hi[0] - lo[0] + 2 * clearance, MIN_GAP, MAX_GAP))
        p = np.array([centre[0], self.y_min + 0.5 * clearance, centre[2]])
        return np.concatenate([self.clip_position(p), [1.0, 0.0, 0.0, 0.0], [gap]])

    def graph_nodes(self, pose):
        """One node per plate at its inner face: centre -/+ gap/2 along the tool's local x axis
        (``prim_poses`` puts the plates' centres half a thickness further out)."""
        side = pose.new_tensor([-1.0, 1.0])  # (2,)
        centre = pose[..., None, :3] + (side.unsqueeze(-1) * pose[..., None, 7:8] / 2
                                        * quat.local_x(pose[..., 3:7]).unsqueeze(-2))  # (..., 2, 3)
        return centre, side

    def graph_gap(self, pose):
        return pose[..., 7:8]
