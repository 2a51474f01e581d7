"""The shape loss toward a goal in torch, differentiable in the particles and the tool pose.

The same terms, on the same mass grid, as the score (metrics.py):

    mass m = quadratic B-spline splat of the particles (metrics.mass_grid)
    density = sum |m - m_goal|,  SDF = sum sdf_goal * m,
    contact = sum over primitives of (min over particles of max(sdf_tool, 0))^2
    loss = 10 density + 10 SDF + contact

|.| and the min have the usual subgradients (torch's).
"""
from __future__ import annotations

import torch

from softgpt_cli import quat
from softgpt_cli.sim.metrics import LOSS_WEIGHTS, Target, particle_mass
from softgpt_cli.tools.base import Tool


def mass_grid(particles: torch.Tensor, grid: int, p_mass: float | None = None) -> torch.Tensor:
    """metrics.mass_grid in torch: (n,3) -> (g,g,g), differentiable in the particles."""
    p_mass = particle_mass(grid) if p_mass is None else p_mass
    X = particles * grid
    base = torch.floor(X.detach() - 0.5).long().clamp(0, grid - 3)  # (n,3)
    fx = X - base
    w = torch.stack([0.5 * (1.5 - fx) ** 2, 0.75 - (fx - 1) ** 2, 0.5 * (fx - 0.5) ** 2])  # (3 offsets, n, 3 axes)
    weights = w[:, None, None, :, 0] * w[None, :, None, :, 1] * w[None, None, :, :, 2]  # (3,3,3,n)
    o = torch.arange(3)
    idx = ((base[:, 0] + o[:, None, None, None]) * grid + (base[:, 1] + o[None, :, None, None])) * grid \
        + (base[:, 2] + o[None, None, :, None])  # (3,3,3,n)
    m = torch.zeros(grid ** 3, dtype=particles.dtype).index_add(0, idx.reshape(-1), weights.reshape(-1) * p_mass)
    return m.reshape(grid, grid, grid)


def primitive_sdf(prim, p: torch.Tensor) -> torch.Tensor:
    """tools.base.primitive_sdf in torch: local points (N,3) -> (N,)."""
    s = prim.size
    if prim.kind == "sphere":
        return p.norm(dim=1) - s[0]
    if prim.kind == "capsule":
        q = torch.cat([p[:, :1] - p[:, :1].clamp(-s[0], s[0]), p[:, 1:]], 1)
        return q.norm(dim=1) - s[1]
    q = p.abs() - p.new_tensor(s)
    return q.clamp_min(0.0).norm(dim=1) + q.max(1).values.clamp_max(0.0)


def tool_sdf(tool: Tool, pose: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Tool.sdf in torch: signed distance (k, N) of each primitive to points (N,3) at pose (D,)."""
    from softgpt_cli.sim.diff import _prim_poses
    centres, quats = _prim_poses(tool, pose)
    out = []
    for prim, c, q in zip(tool.primitives, centres, quats):
        out.append(primitive_sdf(prim, (points - c) @ quat.qmat(q)))  # R^T (x - c)
    return torch.stack(out)


class GoalLoss:
    """PlasticineLab's loss toward a goal ``Target`` (its grid, its SDF), as torch scalars."""

    def __init__(self, target: Target, tool: Tool, weights: dict = LOSS_WEIGHTS):
        self.target, self.tool, self.weights = target, tool, weights
        self.grid = target.grid
        self.mass = torch.as_tensor(target.mass, dtype=torch.float64)
        self.sdf = torch.as_tensor(target.sdf, dtype=torch.float64)

    def terms(self, particles: torch.Tensor, pose: torch.Tensor | None = None) -> dict:
        """{"density_loss", "sdf_loss", "contact_loss", "loss"} of particles (n,3) and the tool pose (D,)
        (no pose: no contact term)."""
        x = particles.to(torch.float64)
        m = mass_grid(x, self.grid)
        density = (m - self.mass).abs().sum()
        sdf = (self.sdf * m).sum()
        contact = self.contact(x, pose) if pose is not None else x.new_zeros(())
        w = self.weights
        loss = w["density"] * density + w["sdf"] * sdf + w["contact"] * contact
        return {"density_loss": density, "sdf_loss": sdf, "contact_loss": contact, "loss": loss}

    def contact(self, particles: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
        """The contact term: per primitive, the squared distance from the tool to the nearest particle (0 while
        touching), summed."""
        d = tool_sdf(self.tool, pose.to(torch.float64), particles.to(torch.float64))  # (k, n)
        return (d.min(1).values.clamp_min(0.0) ** 2).sum()

    def __call__(self, particles: torch.Tensor, pose: torch.Tensor | None = None) -> torch.Tensor:
        return self.terms(particles, pose)["loss"]
