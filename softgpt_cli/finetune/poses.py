"""The env's action -> next-pose mapping in batched, differentiable torch, for thinking.

Thinking needs p_{n+1} = next_pose(p_n, a_n) on batches of imagined states and
its gradient with respect to the action (the actor's objective flows through the
imagined rollout). ``softgpt_cli.sim.tools.ToolModel.next_pose`` is the
reference (plain numpy, one pose); this mirrors it line by line and
``tests/test_finetune_agent.py`` checks that both agree for every tool.
"""
from __future__ import annotations

import numpy as np
import torch


def qmul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product of quaternions wxyz (..., 4)."""
    w1, x1, y1, z1 = a.unbind(-1)
    w2, x2, y2, z2 = b.unbind(-1)
    return torch.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
                        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2], -1)


def qexp(r: torch.Tensor) -> torch.Tensor:
    """Quaternion (..., 4) of rotation vectors (..., 3); smooth through zero."""
    a = r.norm(dim=-1, keepdim=True)
    small = a < 1e-6
    a_safe = torch.where(small, torch.ones_like(a), a)
    s = torch.where(small, 0.5 - a * a / 48, torch.sin(a_safe / 2) / a_safe)  # sin(a/2)/a
    return torch.cat([torch.cos(a / 2), s * r], -1)


def local_x(q: torch.Tensor) -> torch.Tensor:
    """R(q) e_x for unit quaternions (..., 4) -> (..., 3)."""
    w, x, y, z = q.unbind(-1)
    return torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)], -1)


class PoseFn:
    """Batched ``ToolModel.next_pose`` for one tool and action scale: (B, D), (B, A) -> (B, D)."""

    def __init__(self, tool_model, scale):
        from softgpt_cli.sim import tools
        self.name, self.has_gap = tool_model.name, tool_model.has_gap
        self.size = tool_model.prims[0].size
        self.scale = torch.as_tensor(np.asarray(scale, np.float32))
        self.lo = torch.tensor([tools.WORKSPACE_XZ[0], tool_model.y_min, tools.WORKSPACE_XZ[0]], dtype=torch.float32)
        self.hi = torch.tensor([tools.WORKSPACE_XZ[1], tools.Y_MAX, tools.WORKSPACE_XZ[1]], dtype=torch.float32)
        self.gap_range = (tools.MIN_GAP, tools.MAX_GAP)

    def __call__(self, pose: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        dev = pose.device
        a = action.clamp(-1, 1) * self.scale.to(dev)
        p, q = pose[..., :3], pose[..., 3:7]
        zero = torch.zeros_like(a[..., :1])
        extra = pose[..., 7:]
        if self.name == "rolling-pin":
            roll, yaw, dy = a[..., :1], a[..., 1:2], a[..., 2:3]
            ax = local_x(q)
            # rolling without slipping: the centre moves radius * angle along axis x up
            p = p + self.size[1] * roll * torch.cat([-ax[..., 2:3], zero, ax[..., 0:1]], -1)
            p = p + torch.cat([zero, dy, zero], -1)
            q = qmul(qexp(torch.cat([zero, yaw, zero], -1)), qmul(q, qexp(torch.cat([roll, zero, zero], -1))))
        elif self.name == "rolling-ball":
            p = p + a
            # cross((0, 1, 0), (dx, 0, dz)) = (dz, 0, -dx): the ball rolls without slipping
            q = qmul(qexp(torch.cat([a[..., 2:3], zero, -a[..., 0:1]], -1) / self.size[0]), q)
        elif self.name == "dual-flats":
            p = p + a[..., :3]
            q = qmul(qexp(a[..., 3:6]), q)
            extra = (pose[..., 7:8] + a[..., 6:7]).clamp(*self.gap_range)
        else:  # knife: translation only
            p = p + a
        p = torch.maximum(torch.minimum(p, self.hi.to(dev)), self.lo.to(dev))
        return torch.cat([p, q / q.norm(dim=-1, keepdim=True), extra], -1)
