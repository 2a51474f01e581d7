"""The rolling pin: a capsule rolled about its axis, yawed, moved up and down."""
from __future__ import annotations

from softgpt_cli import quat
from softgpt_cli.tools.base import Primitive, Tool


class RollingPin(Tool):
    name = "rolling-pin"
    description = "capsule; roll about its axis, yaw, vertical motion"
    primitives = (Primitive("capsule", (0.15, 0.05, 0.0)),)  # radius 3 cells at 32^3: a dent it leaves is resolved
    action_dim = 3
    shapes = ("ball", "cuboid")

    def action_scale(self, move, rotate, gap):
        """[roll angle (rad), yaw (rad), vertical (m)] per unit action."""
        import numpy as np
        return np.array([move / self.primitives[0].size[1], rotate, move])

    def move(self, p, q, extra, a):
        torch = quat._torch()
        roll, yaw, dy = a[..., :1], a[..., 1:2], a[..., 2:3]
        zero = torch.zeros_like(roll)
        ax = quat.local_x(q)
        # Rolling without slipping: the centre moves radius * angle along axis x up,
        # cross(axis, (0, 1, 0)) = (-ax_z, 0, ax_x).
        p = p + self.primitives[0].size[1] * roll * torch.cat([-ax[..., 2:3], zero, ax[..., 0:1]], -1)
        p = p + torch.cat([zero, dy, zero], -1)
        q = quat.qmul(quat.qexp(torch.cat([zero, yaw, zero], -1)),
                      quat.qmul(q, quat.qexp(torch.cat([roll, zero, zero], -1))))
        return p, q, extra
