"""The dough's surface point cloud: alpha shape of the particles, resampled to P points.

The alpha shape (open3d: Delaunay tetrahedra whose circumradius is below alpha,
boundary triangles kept) costs roughly linear time in the points it is built on,
so it is built on a random subsample of at most ``max_particles`` particles, with
alpha scaled by the growth of the particle spacing, (n / max_particles)^(1/3).
At the default 3000 particles that keeps surface extraction a small fraction of
an environment step (README.md gives the figures). Points are then drawn on the
triangles with probability proportional to area, uniformly inside each, from
``rng``: the same generator state gives the same cloud.
"""
from __future__ import annotations

import numpy as np

MAX_PARTICLES = 800
"""Particles the alpha shape is built on (a seeded subsample above this)."""


def surface_points(particles: np.ndarray, n_points: int, alpha: float, rng: np.random.Generator,
                   max_particles: int = MAX_PARTICLES, priority: np.ndarray | None = None) -> np.ndarray:
    """``n_points`` points (P,3) float32 on the alpha-shape shell of ``particles``.

    Without ``priority`` the points are drawn on the shell's triangles from ``rng``.
    With ``priority`` (a fixed random rank per particle, kept for an episode) the
    cloud is made of tracked surface particles instead: the alpha shape is built
    on the same subsample every frame and the shell's vertices (particles) with
    the lowest ranks are returned, cycling when there are fewer than P. Then two
    frames of a dough that did not move give the same cloud, and the frame-to-frame
    change of the cloud is the dough's motion, not resampling noise.
    """
    import open3d as o3d

    pts = np.asarray(particles, dtype=np.float64)
    n = len(pts)
    if priority is not None:
        order = np.argsort(priority, kind="stable")
        pts = pts[np.sort(order[:max_particles])]
        rank = priority[np.sort(order[:max_particles])]
        alpha = alpha * max(1.0, n / max_particles) ** (1.0 / 3.0)
    elif n > max_particles:
        pts = pts[rng.choice(n, max_particles, replace=False)]
        alpha = alpha * (n / max_particles) ** (1.0 / 3.0)
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    mesh = o3d.geometry.TriangleMesh.create_from_point_cloud_alpha_shape(cloud, alpha)
    V, T = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    if len(T) == 0:  # degenerate cloud (a few points, or all coplanar): fall back to the points
        return pts[rng.choice(len(pts), n_points)].astype(np.float32)
    if priority is not None:
        from scipy.spatial import cKDTree

        _, ids = cKDTree(pts).query(V)  # shell vertices are input points: recover which
        ids = np.unique(ids)
        ids = ids[np.argsort(rank[ids], kind="stable")]
        return pts[np.resize(ids, n_points)].astype(np.float32)
    a, b, c = V[T[:, 0]], V[T[:, 1]], V[T[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    tri = rng.choice(len(T), n_points, p=area / area.sum())
    r1, r2 = rng.random((2, n_points, 1))
    s = np.sqrt(r1)  # uniform on a triangle: (1 - s) a + s (1 - r2) b + s r2 c
    out = (1 - s) * a[tri] + s * (1 - r2) * b[tri] + s * r2 * c[tri]
    return out.astype(np.float32)
