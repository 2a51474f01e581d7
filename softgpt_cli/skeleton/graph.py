"""The skeleton graph's links (Point2Skeleton's topology prior), in numpy.

Each skeletal point is linked to its single nearest other skeletal point; the
graph is that relation made symmetric. It is stored as ``link[i]`` = the index
of node i's nearest other node, and the edge set is {(i, link[i])} plus reverses.
"""
from __future__ import annotations

import numpy as np


def links(skeleton: np.ndarray) -> np.ndarray:
    """Index of each node's nearest other node: (..., K, 3) -> (..., K) int64.

    Never a self-loop (the diagonal is excluded), so every node has an edge.
    """
    s = np.asarray(skeleton, dtype=np.float64)
    if s.shape[-2] < 2:
        raise ValueError(f"a skeleton needs at least 2 nodes to link, got {s.shape[-2]}")
    d = ((s[..., :, None, :] - s[..., None, :, :]) ** 2).sum(-1)  # (..., K, K)
    k = s.shape[-2]
    d[..., np.arange(k), np.arange(k)] = np.inf
    return d.argmin(-1)


def edges(link: np.ndarray) -> np.ndarray:
    """The symmetric edge list (2, E) of one frame's ``link`` (K,): each undirected edge
    {i, link[i]} once in each direction, sorted, duplicates removed."""
    link = np.asarray(link, dtype=np.int64)
    i = np.arange(link.shape[0])
    pairs = np.concatenate([np.stack([i, link]), np.stack([link, i])], 1)  # (2, 2K)
    return np.unique(pairs, axis=1)
