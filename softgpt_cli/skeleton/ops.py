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
    The coordinates are split into three contiguous (B, N) rows so each step is
    a few flat element-wise ops (about 5x faster than reducing over a last axis of 3).
    """
    B, N, _ = xyz.shape
    if n > N:
        raise ValueError(f"cannot sample {n} of {N} points")
    x, y, z = (c.contiguous() for c in xyz.detach().unbind(-1))  # 3 x (B, N)
    idx = torch.zeros(B, n, dtype=torch.long, device=xyz.device)
    dist = torch.full((B, N), float("inf"), dtype=xyz.dtype, device=xyz.device)
    last = torch.zeros(B, 1, dtype=torch.long, device=xyz.device)
    for i in range(1, n):
        d = (x - x.gather(1, last)).square_()  # (B, N) squared distance to the last sample
        d.add_((y - y.gather(1, last)).square_()).add_((z - z.gather(1, last)).square_())
        torch.minimum(dist, d, out=dist)
        last = dist.argmax(-1, keepdim=True)  # (B, 1)
        idx[:, i:i + 1] = last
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
    # Rank by |x|^2 - 2 c.x (|c|^2 is constant per centre), then add |c|^2 back to the k kept.
    xx = xyz.square().sum(-1).unsqueeze(1)  # (B, 1, N)
    d = torch.baddbmm(xx, centres, xyz.transpose(1, 2), alpha=-2)  # (B, S, N)
    k = min(max(nsamples), xyz.shape[1])
    vals, idx = d.topk(k, dim=-1, largest=False, sorted=True)  # (B, S, k) nearest first
    vals = vals + centres.square().sum(-1, keepdim=True)  # (B, S, k) squared distances
    out = []
    for r, ns in zip(radii, nsamples):
        v, i = vals[..., :ns], idx[..., :ns]
        out.append(torch.where(v > r * r, i[..., :1], i))
    return out


def nearest(a: torch.Tensor, b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """For each point of ``a`` (B, N, 3): L2 distance to its nearest point of ``b`` (B, M, 3)
    and that point's index, both (B, N).

    The search runs without autograd; the distance is then recomputed from the two
    points, so gradients flow through (B, N) pairs instead of the (B, N, M) matrix.
    """
    i = _sq_dist_centred(a, b).argmin(-1)  # (B, N)
    return _dist(a, gather(b, i)), i


def nearest_both(a: torch.Tensor, b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Both ways from one distance matrix: a -> nearest b (B, N), b -> nearest a (B, M)."""
    d = _sq_dist_centred(a, b)  # (B, N, M)
    ia, ib = d.argmin(2), d.argmin(1)
    return _dist(a, gather(b, ia)), _dist(b, gather(a, ib))


def _dist(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return (a - b).square().sum(-1).clamp_min(1e-12).sqrt()  # finite gradient at 0


@torch.no_grad()
def dist_matrix(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """L2 distances (B, N, M) between ``a`` (B, N, 3) and ``b`` (B, M, 3), no autograd.

    Both are shifted by ``a``'s centroid first so the expanded form keeps its
    float32 precision for clouds far from the origin.
    """
    return _sq_dist_centred(a, b).clamp_min(0).sqrt()


@torch.no_grad()
def _sq_dist_centred(a, b):
    o = a.mean(1, keepdim=True)  # (B, 1, 3)
    return sq_dist(a - o, b - o)


def sq_dist(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Squared L2 distances (B, N, M) by |a|^2 + |b|^2 - 2 a.b: one batched matmul."""
    aa = a.square().sum(-1, keepdim=True)  # (B, N, 1)
    bb = b.square().sum(-1).unsqueeze(1)  # (B, 1, M)
    return torch.baddbmm(aa + bb, a, b.transpose(1, 2), alpha=-2)
