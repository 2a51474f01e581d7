"""The rolling ball: a sphere, translated, rolling without slipping."""
from __future__ import annotations

from softgpt_cli import quat
from softgpt_cli.tools.base import Primitive, Tool


class RollingBall(Tool):
    name = "rolling-ball"
    description = "sphere; translation"
    primitives = (Primitive("sphere", (0.06, 0.0, 0.0)),)
    action_dim = 3
    shapes = ("ball", "cuboid")

    def move(self, p, q, extra, a):
        torch = quat._torch()
        # The ball rolls: its bottom point does not slip on a horizontal move,
        # rotation vector cross((0, 1, 0), (dx, 0, dz)) / radius = (dz, 0, -dx) / radius.
        r = torch.cat([a[..., 2:3], torch.zeros_like(a[..., :1]), -a[..., 0:1]], -1) / self.primitives[0].size[0]
        return p + a, quat.qmul(quat.qexp(r), q), extra
