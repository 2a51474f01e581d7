"""Shapes from files (meshes and point clouds) made into dough particles, for imported goals.

    read       open3d reads a mesh (PLY, OBJ, STL) or a point cloud (PLY, PCD, XYZ)
    close      a point cloud becomes a closed surface first: screened Poisson reconstruction
    fill       uniform points in the bounding box, kept where the inside test (ray-parity
               occupancy of open3d's RaycastingScene, majority of 3 rays) says inside; their
               fraction of the box is the solid's volume
    normalise  optionally rotate the principal axes onto the world's (--align: longest along x,
               shortest up), scale to the dough's volume, put it on the floor at the start's centre

The file's own y axis is up, as in the world. Everything a user can get wrong (an empty file, an
open mesh, a flat shape, one that does not fit the workspace) is a UserError naming the file.
"""
from __future__ import annotations

import contextlib
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from softgpt_cli.errors import UserError

MESH_SUFFIXES = (".ply", ".obj", ".stl")
CLOUD_SUFFIXES = (".ply", ".pcd", ".xyz")
VOLUME_SAMPLES = 1 << 18
"""Points drawn in the bounding box to measure the solid's volume (relative error ~0.2%)."""
POISSON_DEPTH = 7
"""Octree depth of the Poisson reconstruction of a point cloud (a 128^3 grid over the cloud)."""
NORMAL_NEIGHBOURS = 16
"""Neighbours a point cloud's normals are estimated and oriented from."""
MIN_FILL = 1e-3
"""Smallest fraction of the bounding box the solid may fill before it counts as having no volume."""


@dataclass
class Solid:
    """A closed shape read from a file: its bounding box and an inside test (points (M,3) -> bool (M,))."""
    kind: str
    """"mesh" or "point cloud"."""
    lo: np.ndarray
    hi: np.ndarray
    inside: Callable[[np.ndarray], np.ndarray]
    fill: str
    """How it was made solid (recorded in the goal's source)."""


@contextlib.contextmanager
def _quiet():
    """open3d's readers print warnings of their own; ours is the one sentence the user sees."""
    import open3d as o3d
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        yield


def read_solid(path: Path) -> Solid:
    """The closed shape in ``path`` (module docstring), or a UserError saying why it has none."""
    import open3d as o3d

    path = Path(path)
    name, suffix = str(path), path.suffix.lower()
    if not path.is_file():
        raise UserError(f"shape file {name!r} does not exist")
    if suffix not in MESH_SUFFIXES + CLOUD_SUFFIXES:
        raise UserError(f"{name!r} is not a shape file softgpt reads; give a mesh (.ply, .obj, .stl) or a point "
                        f"cloud (.ply, .pcd, .xyz)")
    if path.stat().st_size == 0:
        raise UserError(f"shape file {name!r} is empty")
    with _quiet():
        mesh = o3d.io.read_triangle_mesh(name) if suffix in MESH_SUFFIXES else None
        if mesh is not None and len(mesh.triangles) > 0:
            return _mesh_solid(mesh, name, "mesh", "ray-parity occupancy of the mesh")
        cloud = o3d.io.read_point_cloud(name) if suffix in CLOUD_SUFFIXES else o3d.geometry.PointCloud()
    if len(cloud.points) == 0:
        raise UserError(f"{name!r} holds no triangles or points open3d can read; check that it is a valid "
                        f"{suffix[1:].upper()} file")
    return _cloud_solid(cloud, name)


def _mesh_solid(mesh, name: str, kind: str, fill: str) -> Solid:
    import open3d as o3d

    mesh.remove_duplicated_vertices()  # STL stores each triangle's corners apart
    mesh.remove_duplicated_triangles()
    mesh.remove_degenerate_triangles()
    mesh.remove_unreferenced_vertices()
    if not (mesh.is_edge_manifold(allow_boundary_edges=False) and mesh.is_vertex_manifold()):
        what = "a mesh" if kind == "mesh" else "the surface reconstructed from the point cloud"
        raise UserError(f"{name!r}: {what} is not closed and manifold (it has holes, or edges shared by more than "
                        f"two triangles), so it has no inside to fill; close it in a mesh editor first")
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))

    def inside(points: np.ndarray) -> np.ndarray:
        q = o3d.core.Tensor(np.asarray(points, np.float32))
        return scene.compute_occupancy(q, nsamples=3).numpy() > 0.5
    return Solid(kind, np.asarray(mesh.get_min_bound()), np.asarray(mesh.get_max_bound()), inside, fill)


def _cloud_solid(cloud, name: str) -> Solid:
    import open3d as o3d

    cloud = cloud.remove_duplicated_points()
    pts = np.asarray(cloud.points)
    extent = pts.max(0) - pts.min(0)
    if len(pts) < 4 * NORMAL_NEIGHBOURS or extent.min() <= 1e-6 * extent.max():
        raise UserError(f"{name!r}: the point cloud has no volume ({len(pts)} distinct points spanning "
                        f"{', '.join(f'{e:.3g}' for e in extent)}); give the surface of a solid")
    # A joggle of a millionth of the size: exactly cospherical samples (a scanned ball) stop qhull's
    # Delaunay triangulation inside the normal orientation.
    jiggle = np.random.default_rng(0).uniform(-1e-6, 1e-6, pts.shape) * extent.max()
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts + jiggle))
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(NORMAL_NEIGHBOURS))
    cloud.orient_normals_consistent_tangent_plane(NORMAL_NEIGHBOURS)
    with _quiet():
        mesh, _ = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(cloud, depth=POISSON_DEPTH)
    return _mesh_solid(mesh, name, "point cloud", f"screened Poisson surface (depth {POISSON_DEPTH}), then "
                                                  f"ray-parity occupancy")


def fill(solid: Solid, n: int, rng: np.random.Generator, name: str) -> tuple[np.ndarray, float]:
    """``n`` points (n,3) uniform inside ``solid`` and its volume (the box fraction they fill)."""
    lo, hi = solid.lo, solid.hi
    box = float(np.prod(hi - lo))
    draw = lambda m: lo + rng.random((m, 3)) * (hi - lo)  # noqa: E731
    first = draw(max(VOLUME_SAMPLES, n))
    keep = first[solid.inside(first)]
    fraction = len(keep) / len(first)
    if box <= 0 or fraction < MIN_FILL:
        raise UserError(f"{name!r}: the shape has no volume to fill (it encloses {fraction:.2%} of its bounding box); "
                        f"give a closed solid, not a sheet or a wire")
    while len(keep) < n:  # a thin solid: more points until n are inside
        more = draw(VOLUME_SAMPLES)
        keep = np.concatenate([keep, more[solid.inside(more)]])
    return keep[:n], fraction * box


def principal_rotation(points: np.ndarray) -> np.ndarray:
    """The rotation (3,3) taking the points' principal axes onto x (longest), z, then y (shortest, up)."""
    c = points - points.mean(0)
    _, vecs = np.linalg.eigh(c.T @ c)  # ascending variance
    R = np.stack([vecs[:, 2], vecs[:, 0], vecs[:, 1]])  # rows: new x, y, z
    skew = ((c @ R.T) ** 3).sum(0)
    R = R * np.where(skew < 0, -1.0, 1.0)[:, None]  # each axis towards its longer tail: one answer per shape
    if np.linalg.det(R) < 0:
        R[2] *= -1
    return R


def normalise(points: np.ndarray, volume: float, target_volume: float, centre_xz, floor_y: float,
              align: bool) -> tuple[np.ndarray, dict]:
    """The filled points as dough: aligned (``align``), scaled from ``volume`` to ``target_volume``,
    lowest point on the floor at ``floor_y``, bounding-box centre at ``centre_xz``; and what was done."""
    R = principal_rotation(points) if align else np.eye(3)
    x = points @ R.T
    s = float(np.cbrt(target_volume / volume))
    x = x * s
    lo, hi = x.min(0), x.max(0)
    shift = np.array([centre_xz[0] - (lo[0] + hi[0]) / 2, floor_y - lo[1], centre_xz[1] - (lo[2] + hi[2]) / 2])
    x = x + shift
    record = {"align": bool(align), "rotation": R.round(6).tolist(), "scale": s, "translation": shift.tolist(),
              "source_volume": volume, "volume": target_volume}
    return x.astype(np.float32), record


def check_fit(particles: np.ndarray, tool, name: str) -> None:
    """Refuse a goal outside the box the tool's centre can reach (x, z) or above its highest point (y)."""
    lo, hi = tool.workspace()
    a, b = particles.min(0), particles.max(0)
    if a[0] < lo[0] or a[2] < lo[2] or b[0] > hi[0] or b[2] > hi[2] or b[1] > hi[1]:
        size = b - a
        raise UserError(f"{name!r}: scaled to the dough's volume the shape is {size[0]:.2f} x {size[1]:.2f} x "
                        f"{size[2]:.2f} (x, y, z), which does not fit the tool's workspace (x and z within "
                        f"{lo[0]:g}-{hi[0]:g}, y at most {hi[1]:g}); give a more compact shape"
                        + ("" if size[1] <= max(size[0], size[2]) else " or use --align to lay it down"))
