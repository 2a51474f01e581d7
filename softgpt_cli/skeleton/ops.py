"""Pure-torch point-cloud ops that Point2Skeleton takes from compiled CUDA kernels.

Batched and vectorised, so the same code runs on the CPU and on CUDA: farthest
point sampling loops over the samples (inherently sequential) but each step is
one tensor op over the whole batch; the ball query is one pairwise-distance
matrix and one ``topk``.
"""
from __future__ import annotations

import torch


def gather(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Rows of ``x`` (B, N, C) at ``idx`` (B, ...) -> (B, ..., C)."""
    B, N, C = x.shape
    flat = idx.reshape(B, -1)  # (B, M)
    out = torch.gather(x, 1, flat.unsqueeze(-1).expand(-1, -1, C))  # (B, M, C)
    return out.reshape(*idx.shape, C)


def farthest_point_sample(xyz: torch.Tensor, n: int) -> torch.Tensor:
    """Indices (B, n) of ``n`` farthest-point samples of ``xyz`` (B, N, 3).

    Deterministic: the first sample is point 0, then each next sample is the
    point farthest from those chosen (first index on ties), as in PointNet++.
    """
    B, N, _ = xyz.shape
    if n > N:
        raise ValueError(f"cannot sample {n} of {N} points")
    idx = torch.zeros(B, n, dtype=torch.long, device=xyz.device)
    dist = torch.full((B, N), float("inf"), dtype=xyz.dtype, device=xyz.device)
    rows = torch.arange(B, device=xyz.device)
    last = torch.zeros(B, dtype=torch.long, device=xyz.device)
    for i in range(1, n):
        d = ((xyz - xyz[rows, last].unsqueeze(1)) ** 2).sum(-1)  # (B, N)
        dist = torch.minimum(dist, d)
        last = dist.argmax(-1)
        idx[:, i] = last
    return idx


def ball_query(centres: torch.Tensor, xyz: torch.Tensor, radii: tuple[float, ...],
               nsamples: tuple[int, ...]) -> list[torch.Tensor]:
    """Neighbour indices of each centre, one (B, S, nsample) tensor per scale.

    For each scale, the ``nsample`` nearest points of ``xyz`` (B, N, 3) to each
    of ``centres`` (B, S, 3); those farther than the scale's radius are replaced
    by the nearest one (as PointNet++ pads with its first hit). Unlike the CUDA
    op, which takes the first hits in index order, this is order-independent.
    All scales share one distance matrix and one ``topk``.
    """
    d2 = torch.cdist(centres, xyz).square()  # (B, S, N)
    k = min(max(nsamples), xyz.shape[1])
    vals, idx = d2.topk(k, dim=-1, largest=False, sorted=True)  # (B, S, k) nearest first
    out = []
    for r, ns in zip(radii, nsamples):
        v, i = vals[..., :ns], idx[..., :ns]
        out.append(torch.where(v > r * r, i[..., :1], i))
    return out


def nearest(a: torch.Tensor, b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """For each point of ``a`` (B, N, 3): L2 distance to its nearest point of ``b`` (B, M, 3)
    and that point's index, both (B, N)."""
    d, i = pairwise_dist(a, b).min(-1)
    return d, i


def pairwise_dist(a: torch.Tensor, b: torch.Tensor, eps: float = 1e-12) -> torch.Tensor:
    """L2 distances (B, N, M) between ``a`` (B, N, 3) and ``b`` (B, M, 3), safe to differentiate.

    Both are shifted by ``a``'s centroid first so the expanded form
    |a|^2 + |b|^2 - 2 a.b keeps its float32 precision for clouds far from the origin.
    """
    o = a.mean(1, keepdim=True).detach()  # (B, 1, 3)
    a, b = a - o, b - o
    d2 = a.square().sum(-1, keepdim=True) + b.square().sum(-1).unsqueeze(1) - 2 * a @ b.transpose(1, 2)
    return d2.clamp_min(eps).sqrt()
