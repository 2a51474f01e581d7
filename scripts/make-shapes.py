"""Write the shipped example shapes of `softgpt make-goals --from` (docs/shapes.md) into datasets/shapes/:
extruded polygons (cookies), y up, each polygon star-shaped around its centre (a fan triangulates it).

* star.obj: a five-pointed star, 1.0 across its points, 0.4 thick;
* cross.obj: a plus sign, arms 0.35 wide and 1.0 across, 0.3 thick;
* column.obj: a 24-sided column, 0.6 across and 0.9 tall (a shape the dough must rise into).

Plain numpy: the files are the same on every machine. Run: python scripts/make-shapes.py [OUT_DIR]
"""
import sys
from pathlib import Path

import numpy as np


def extruded(rim_xz: np.ndarray, thickness: float):
    """Vertices (2 + 2k, 3) and outward triangles of the polygon ``rim_xz`` (k, 2), counter-clockwise seen
    from above, extruded upward by ``thickness``."""
    k = len(rim_xz)
    rim = np.stack([rim_xz[:, 0], np.zeros(k), rim_xz[:, 1]], 1)
    top, bottom = rim + [0, thickness, 0], rim
    V = np.concatenate([[[0, thickness, 0], [0, 0, 0]], top, bottom])  # 0: top centre, 1: bottom centre
    F = []
    for i in range(k):
        j = (i + 1) % k
        t_i, t_j, b_i, b_j = 2 + i, 2 + j, 2 + k + i, 2 + k + j
        F += [[0, t_j, t_i], [1, b_i, b_j], [t_i, t_j, b_j], [t_i, b_j, b_i]]
    return V, F


def star(points: int = 5, outer: float = 1.0, inner: float = 0.45):
    k = 2 * points
    theta = np.pi / 2 + np.arange(k) * 2 * np.pi / k
    radius = np.where(np.arange(k) % 2 == 0, outer, inner)
    return np.stack([radius * np.cos(theta), radius * np.sin(theta)], 1)


def cross(half: float = 0.5, arm: float = 0.175):
    a, h = arm, half
    return np.array([(h, -a), (h, a), (a, a), (a, h), (-a, h), (-a, a), (-h, a), (-h, -a), (-a, -a), (-a, -h),
                     (a, -h), (a, -a)])


def circle(radius: float = 0.3, sides: int = 24):
    theta = np.arange(sides) * 2 * np.pi / sides
    return np.stack([radius * np.cos(theta), radius * np.sin(theta)], 1)


SHAPES = {"star": (star(), 0.4, "a five-pointed star, extruded"),
          "cross": (cross(), 0.3, "a plus sign, extruded"),
          "column": (circle(), 0.9, "a 24-sided column")}


def main(folder: Path) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for name, (rim, thickness, what) in SHAPES.items():
        V, F = extruded(rim, thickness)
        out = folder / f"{name}.obj"
        out.write_text(f"# {what}; made by scripts/make-shapes.py\n"
                       + "".join(f"v {x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in V)
                       + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in F))
        print(f"wrote {out} ({len(V)} vertices, {len(F)} triangles)")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parents[1] / "datasets/shapes")
