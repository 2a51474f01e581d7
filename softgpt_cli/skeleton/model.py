"""The Point2Skeleton visual model (Lin et al., CVPR 2021) in pure torch.

Reads top-down in the order of the architecture: a PointNet++ multi-scale
grouping set abstraction -> the encoder -> the model config -> the model, whose
skeletal points are softmax-weighted convex combinations of the encoder's
sampled points and whose radii come from the same weights.

The encoder sees each cloud normalised to the unit sphere (centroid at the
origin, farthest point at distance 1), the scale of the original's shapes, so
its ball-query radii are in those units; the skeletal points and radii are
combinations of the *input* coordinates, so they come out in the dough's units.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
import torch.nn as nn

from softgpt_cli.skeleton.ops import ball_query, farthest_point_sample, gather, nearest


def mlp(dims: tuple[int, ...]) -> nn.Sequential:
    """Point-wise Linear + ReLU layers (PointNet's shared MLP; no batch norm, see README)."""
    layers: list[nn.Module] = []
    for a, b in zip(dims[:-1], dims[1:]):
        layers += [nn.Linear(a, b), nn.ReLU(inplace=True)]
    return nn.Sequential(*layers)


class GroupMLP(nn.Module):
    """PointNet on one scale's groups: shared MLP on (relative xyz / radius, features), max-pooled.

    The first layer on the concatenation [rel, f_j] is split as W_xyz rel + W_f f_j, and
    W_f f_j is computed once per source point before grouping instead of once per
    (centre, neighbour) pair: the same function, several times cheaper.
    """

    def __init__(self, in_dim: int, widths: tuple[int, ...]):
        super().__init__()
        self.xyz_proj = nn.Linear(3, widths[0])
        self.feat_proj = nn.Linear(in_dim, widths[0], bias=False) if in_dim else None
        self.rest = mlp(widths)

    def forward(self, xyz, centres, feat, group, radius):
        """(B, N, 3), (B, S, 3), (B, N, C) or None, (B, S, ns) -> (B, S, widths[-1])."""
        rel = (gather(xyz, group) - centres.unsqueeze(2)) / radius  # (B, S, ns, 3)
        h = self.xyz_proj(rel)  # (B, S, ns, w0)
        if self.feat_proj is not None:
            h = h + gather(self.feat_proj(feat), group)  # (B, S, ns, w0)
        return self.rest(torch.relu(h)).amax(2)  # (B, S, w_last)


class SetAbstractionMSG(nn.Module):
    """PointNet++ set abstraction with multi-scale grouping: FPS centres, one ball query
    per radius, a :class:`GroupMLP` per scale, features of the scales concatenated."""

    def __init__(self, npoint: int, radii: tuple[float, ...], nsample: tuple[int, ...],
                 in_dim: int, mlps: tuple[tuple[int, ...], ...]):
        super().__init__()
        self.npoint, self.radii, self.nsample = npoint, radii, nsample
        self.scales = nn.ModuleList(GroupMLP(in_dim, m) for m in mlps)
        self.out_dim = sum(m[-1] for m in mlps)

    def forward(self, xyz: torch.Tensor, feat: torch.Tensor | None):
        """(B, N, 3), (B, N, C) or None -> centres (B, S, 3), features (B, S, C'), indices (B, S)."""
        idx = farthest_point_sample(xyz, self.npoint)  # (B, S)
        centres = gather(xyz, idx)  # (B, S, 3)
        groups = ball_query(centres, xyz, self.radii, self.nsample)
        out = [f(xyz, centres, feat, g, r) for f, g, r in zip(self.scales, groups, self.radii)]
        return centres, torch.cat(out, -1), idx


# ---------------------------------------------------------------- config
ORIGINAL_POINTS = (2000, 1024)
"""Points the original's first two set abstractions group (input, then 1024 centres)."""
ORIGINAL_RADII = ((0.1, 0.2), (0.2, 0.4))
"""The original's ball-query radii of those layers, unit-sphere units."""


@dataclass(frozen=True)
class SkeletonModelConfig:
    n_points: int = 512
    """P the encoder sizes were chosen for (any P >= npoint[0] runs)."""
    n_skeleton: int = 30
    """K: skeletal points."""
    npoint: tuple[int, ...] = (128, 64)
    """FPS centres of each set abstraction; the last layer's are the convex-combination basis."""
    radii: tuple[tuple[float, ...], ...] = ((0.198, 0.395), (0.566, 1.131))
    """Ball-query radius of each scale of each layer, in unit-sphere units."""
    nsample: tuple[tuple[int, ...], ...] = ((8, 16), (8, 16))
    """Neighbours grouped per scale."""
    mlps: tuple[tuple[tuple[int, ...], ...], ...] = (((16, 16, 32), (16, 16, 32)),
                                                     ((32, 32, 64), (32, 32, 64)))
    """Shared-MLP widths per scale per layer (the original's first two layers)."""
    global_dim: int = 128
    """Width of the max-pooled global feature every sampled point sees."""
    head: tuple[int, ...] = (128, 64)
    """Hidden widths of the MLP giving each sampled point's K weight logits."""

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "SkeletonModelConfig":
        def tup(x):
            return tuple(tup(v) for v in x) if isinstance(x, (list, tuple)) else x
        return cls(**{k: tup(v) for k, v in d.items()})

    @classmethod
    def for_points(cls, n_points: int, n_skeleton: int = 30) -> "SkeletonModelConfig":
        """Sizes for clouds of ``n_points``: centres P/4 and P/8, and radii scaled by
        sqrt(original points / ours) so each ball holds as many neighbours as the original's."""
        npoint = (max(16, n_points // 4), max(8, n_points // 8))
        grouped = (n_points, npoint[0])
        radii = tuple(tuple(round(r * math.sqrt(o / n), 3) for r in rr)
                      for rr, o, n in zip(ORIGINAL_RADII, ORIGINAL_POINTS, grouped))
        return cls(n_points=n_points, n_skeleton=n_skeleton, npoint=npoint, radii=radii)


# ---------------------------------------------------------------- model
class Point2Skeleton(nn.Module):
    """Point cloud (B, P, 3) -> K skeletal points (B, K, 3) with radii (B, K)."""

    def __init__(self, config: SkeletonModelConfig):
        super().__init__()
        self.config = c = config
        dims, layers = 0, []
        for npoint, radii, nsample, mlps in zip(c.npoint, c.radii, c.nsample, c.mlps):
            layers.append(SetAbstractionMSG(npoint, radii, nsample, dims, mlps))
            dims = layers[-1].out_dim
        self.sa = nn.ModuleList(layers)
        self.global_mlp = mlp((dims, c.global_dim))
        self.head = nn.Sequential(mlp((dims + c.global_dim + 3, *c.head)),
                                  nn.Linear(c.head[-1], c.n_skeleton))

    def encode(self, points: torch.Tensor):
        """Sampled input points (B, S, 3) in dough units and their features (B, S, C)."""
        centre = points.mean(1, keepdim=True)  # (B, 1, 3)
        scale = (points - centre).norm(dim=-1).amax(1).clamp_min(1e-6)  # (B,)
        xyz, feat = (points - centre) / scale[:, None, None], None
        idx = torch.arange(points.shape[1], device=points.device).expand(points.shape[0], -1)
        for sa in self.sa:
            xyz, feat, i = sa(xyz, feat)
            idx = torch.gather(idx, 1, i)  # (B, S): indices into the input
        g = self.global_mlp(feat).amax(1)  # (B, G)
        h = torch.cat([feat, g.unsqueeze(1).expand(-1, feat.shape[1], -1), xyz], -1)  # (B, S, C+G+3)
        return gather(points, idx), h

    def forward(self, points: torch.Tensor):
        """Skeleton (B, K, 3), radius (B, K), sampled points (B, S, 3), weights (B, K, S)."""
        sampled, h = self.encode(points)
        logits = self.head(h)  # (B, S, K)
        # Standardise each skeletal point's logits over the sampled points before the softmax,
        # as the original's batch norm does, so no softmax saturates onto one surface point.
        logits = (logits - logits.mean(1, keepdim=True)) / (logits.std(1, keepdim=True) + 1e-5)
        w = logits.softmax(1).transpose(1, 2)  # (B, K, S): convex weights over S
        skeleton = w @ sampled  # (B, K, 3)
        d, _ = nearest(sampled, skeleton)  # (B, S): each sampled point to its nearest skeletal point
        radius = (w @ d.unsqueeze(-1)).squeeze(-1)  # (B, K)
        return skeleton, radius, sampled, w

    @torch.no_grad()
    def skeletonise(self, points: torch.Tensor, batch_size: int = 16):
        """Inference on (B, P, 3) clouds in dough units -> (skeleton (B, K, 3), radius (B, K))."""
        was_training = self.training
        self.eval()
        out = [self(points[i:i + batch_size])[:2] for i in range(0, points.shape[0], batch_size)]
        self.train(was_training)
        return torch.cat([o[0] for o in out]), torch.cat([o[1] for o in out])
