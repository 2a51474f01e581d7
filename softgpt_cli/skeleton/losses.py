"""Point2Skeleton's losses and the skeleton-quality metrics, all L2 (not squared) distances.

Every term is a mean over points and frames, so it is in the dough's units and
does not depend on P, K or the batch size.
"""
from __future__ import annotations

import math

import torch

from softgpt_cli.skeleton.ops import dist_matrix, nearest, nearest_both

_E = 1 / math.sqrt(3)
CORNERS = torch.tensor([[x, y, z] for x in (_E, -_E) for y in (_E, -_E) for z in (_E, -_E)])
"""The 8 directions c + r (+-1, +-1, +-1) / sqrt 3 of the paper's sampling loss."""
AXES = torch.cat([torch.eye(3), -torch.eye(3)])
"""The 6 axis directions: with the corners alone a sphere of radius up to sqrt(3) h hides its
samples inside a slab of half-thickness h, so flat dough gets fat spheres."""


def chamfer(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Two-sided Chamfer distance between (B, N, 3) and (B, M, 3): mean a->b + mean b->a."""
    da, db = nearest_both(a, b)  # (B, N), (B, M)
    return da.mean() + db.mean()


def sphere_samples(skeleton: torch.Tensor, radius: torch.Tensor, dirs: torch.Tensor) -> torch.Tensor:
    """Points c + r u on every sphere for each direction u of ``dirs`` (U, 3) -> (B, K*U, 3)."""
    B, K, _ = skeleton.shape
    s = skeleton.unsqueeze(2) + radius[..., None, None] * dirs.to(skeleton)  # (B, K, U, 3)
    return s.reshape(B, -1, 3)  # (B, K*U, 3)


def sampling_loss(points, skeleton, radius, axis_samples: bool = False) -> torch.Tensor:
    """Chamfer between the cloud and 8 (14 with ``axis_samples``) points on each skeletal sphere."""
    dirs = torch.cat([CORNERS, AXES]) if axis_samples else CORNERS
    return chamfer(sphere_samples(skeleton, radius, dirs), points)


def point_to_sphere(points, skeleton, radius) -> torch.Tensor:
    """Mean |distance to the nearest centre - its radius| from the cloud to the spheres."""
    d, i = nearest(points, skeleton)  # (B, P)
    return (d - torch.gather(radius, 1, i)).abs().mean()


def sphere_to_point(points, skeleton, radius) -> torch.Tensor:
    """Mean |distance to the nearest cloud point - radius| from each sphere to the cloud."""
    d, _ = nearest(skeleton, points)  # (B, K)
    return (d - radius).abs().mean()


def thickness_loss(points, skeleton, radius) -> torch.Tensor:
    """Mean max(0, r - d) over spheres, d the distance from the centre to the nearest cloud point.

    A sphere that pokes out of the dough pays for it in every direction. Without it, the
    radius regulariser (slope 0.4) outweighs the two-sided sphere-to-point term (0.3) once
    r > d, so radii keep growing on thin dough until the sampling loss notices.
    """
    d, _ = nearest(skeleton, points)  # (B, K)
    return (radius - d).clamp_min(0).mean()


def skeleton_loss(points, skeleton, radius, w_p2s: float = 0.3, w_radius: float = 0.4,
                  w_thickness: float = 0.0, axis_samples: bool = False):
    """The main phase: sampling + 0.3 point-to-sphere (both ways) + 0.4 (-mean radius)
    [+ w_thickness x thickness, and axis-aligned samples: the thin-dough terms].

    Returns the total and a flat dict of its terms for the logger.
    """
    ls = sampling_loss(points, skeleton, radius, axis_samples)
    lp = point_to_sphere(points, skeleton, radius) + sphere_to_point(points, skeleton, radius)
    lr = -radius.mean()
    total = ls + w_p2s * lp + w_radius * lr
    logs = {"losses/sampling": ls.item(), "losses/point2sphere": lp.item(), "losses/radius": lr.item()}
    if w_thickness > 0:
        lt = thickness_loss(points, skeleton, radius)
        total = total + w_thickness * lt
        logs["losses/thickness"] = lt.item()
    return total, {**logs, "losses/total": total.item()}


def pretrain_loss(points, skeleton):
    """The pre-training phase: Chamfer between the skeletal points and the cloud."""
    loss = chamfer(skeleton, points)
    return loss, {"losses/chamfer_pre": loss.item()}


# ---------------------------------------------------------------- quality
def fibonacci_sphere(n: int) -> torch.Tensor:
    """``n`` near-uniform unit directions (n, 3)."""
    i = torch.arange(n, dtype=torch.float64) + 0.5
    phi = torch.acos(1 - 2 * i / n)
    theta = math.pi * (1 + math.sqrt(5)) * i
    return torch.stack([phi.sin() * theta.cos(), phi.sin() * theta.sin(), phi.cos()], -1).float()


def union_surface(skeleton, radius, n_dirs: int = 64):
    """Samples (B, K*U, 3) on the spheres and a mask (B, K*U) of those on the union's surface
    (not strictly inside another sphere). Sphere k takes every K-th of K*U Fibonacci
    directions, so coincident spheres still sample their common surface densely."""
    B, K, _ = skeleton.shape
    dirs = fibonacci_sphere(K * n_dirs).to(skeleton).reshape(n_dirs, K, 3).transpose(0, 1)  # (K, U, 3)
    s = skeleton.unsqueeze(2) + radius[..., None, None] * dirs  # (B, K, U, 3)
    s = s.reshape(B, K * n_dirs, 3)  # (B, K*U, 3)
    d = dist_matrix(s, skeleton)  # (B, K*U, K)
    own = torch.arange(K, device=s.device).repeat_interleave(n_dirs)  # (K*U,)
    inside = d < radius.unsqueeze(1) * (1 - 1e-3)
    inside[:, torch.arange(K * n_dirs, device=s.device), own] = False
    return s, ~inside.any(-1)


@torch.no_grad()
def quality(points, skeleton, radius, n_dirs: int = 64) -> dict[str, torch.Tensor]:
    """Per-frame metrics (B,), in the dough's units.

    ``point_to_sphere``: mean over cloud points of |distance to the nearest centre - its radius|.
    ``chamfer``: between the union of the spheres' surfaces and the cloud,
    (mean surface->cloud + mean cloud->surface) / 2.
    """
    d, i = nearest(points, skeleton)  # (B, P)
    p2s = (d - torch.gather(radius, 1, i)).abs().mean(1)
    s, keep = union_surface(skeleton, radius, n_dirs)
    D = dist_matrix(s, points)  # (B, K*U, P)
    s2p = (D.min(2).values * keep).sum(1) / keep.sum(1).clamp_min(1)
    D = D.masked_fill(~keep.unsqueeze(-1), float("inf"))
    p2surf = D.min(1).values.mean(1)
    return {"point_to_sphere": p2s, "chamfer": (s2p + p2surf) / 2}
