"""The dough's surface point cloud, P points: tracked shell particles, or points on an alpha shape.

Tracked (the default, ``sim.tracked_surface``): the shell is the particles next to empty
space, found on a voxel grid of side alpha / 2 (occupied voxels, closed and hole-filled, so
the gaps of a random sampling do not count as space; a particle is on the shell when its
voxel touches an empty one). The cloud is the P shell particles of lowest rank under a
random priority fixed for the episode, cycling only when the shell has fewer than P. A dough
that did not move gives the same cloud; the frame-to-frame change is the dough's motion.
This replaced open3d's alpha shape here (README.md: 15x cheaper, and the alpha shape's
1,024-particle subsample left ~270 distinct points of 512 where the shell has 510).

Resampled (``tracked_surface=false``): open3d's alpha shape of at most ``max_particles``
particles (alpha scaled by the spacing's growth), and P points drawn on its triangles with
probability proportional to area, from ``rng``: the same generator state gives the same cloud.
"""
from __future__ import annotations

import numpy as np

MAX_PARTICLES = 800
"""Particles the alpha shape is built on (a seeded subsample above this)."""


def surface_points(particles: np.ndarray, n_points: int, alpha: float, rng: np.random.Generator,
                   max_particles: int = MAX_PARTICLES, priority: np.ndarray | None = None) -> np.ndarray:
    """``n_points`` points (P,3) float32 on the alpha-shape shell of ``particles``.

    With ``priority`` (a fixed random rank per particle, kept for an episode): the shell
    particles of lowest rank (module docstring). Without it: points drawn from ``rng`` on the
    alpha shape's triangles.
    """
    pts = np.asarray(particles, dtype=np.float64)
    n = len(pts)
    if priority is not None:
        ids = np.flatnonzero(shell_mask(pts, 0.5 * alpha))
        if len(ids) == 0:
            ids = np.arange(n)
        ids = ids[np.argsort(priority[ids], kind="stable")]
        return pts[np.resize(ids, n_points)].astype(np.float32)
    import open3d as o3d

    if n > max_particles:
        pts = pts[rng.choice(n, max_particles, replace=False)]
        alpha = alpha * (n / max_particles) ** (1.0 / 3.0)
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    mesh = o3d.geometry.TriangleMesh.create_from_point_cloud_alpha_shape(cloud, alpha)
    V, T = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    if len(T) == 0:  # degenerate cloud (a few points, or all coplanar): fall back to the points
        return pts[rng.choice(len(pts), n_points)].astype(np.float32)
    a, b, c = V[T[:, 0]], V[T[:, 1]], V[T[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    tri = rng.choice(len(T), n_points, p=area / area.sum())
    r1, r2 = rng.random((2, n_points, 1))
    s = np.sqrt(r1)  # uniform on a triangle: (1 - s) a + s (1 - r2) b + s r2 c
    out = (1 - s) * a[tri] + s * (1 - r2) * b[tri] + s * r2 * c[tri]
    return out.astype(np.float32)


def shell_mask(particles: np.ndarray, h: float) -> np.ndarray:
    """Which particles (N,) lie next to empty space, on a voxel grid of side ``h``."""
    from scipy import ndimage

    lo = particles.min(0) - 2 * h
    idx = np.floor((particles - lo) / h).astype(np.int64)
    occ = np.zeros(tuple(idx.max(0) + 3), bool)
    occ[tuple(idx.T)] = True
    cube = np.ones((3, 3, 3), bool)
    occ = ndimage.binary_fill_holes(ndimage.binary_closing(occ, cube))  # sampling gaps are not space
    inner = ndimage.binary_erosion(occ, ndimage.generate_binary_structure(3, 1))  # all 6 neighbours full
    return ~inner[tuple(idx.T)]
