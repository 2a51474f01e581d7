"""Write datasets/shapes/star.obj: a five-pointed star, extruded (a star-shaped cookie), y up.

The shipped example shape of `softgpt make-goals --from` (docs/shapes.md). Plain numpy: the file is
the same on every machine. Run: python scripts/make-star.py [OUT.obj]
"""
import sys
from pathlib import Path

import numpy as np

POINTS, OUTER, INNER, THICKNESS = 5, 1.0, 0.45, 0.4


def star(points: int = POINTS, outer: float = OUTER, inner: float = INNER, thickness: float = THICKNESS):
    """Vertices (2 + 4 points, 3) and outward triangles of the extruded star."""
    k = 2 * points
    theta = np.pi / 2 + np.arange(k) * 2 * np.pi / k
    radius = np.where(np.arange(k) % 2 == 0, outer, inner)
    rim = np.stack([radius * np.cos(theta), np.zeros(k), radius * np.sin(theta)], 1)
    top, bottom = rim + [0, thickness, 0], rim
    V = np.concatenate([[[0, thickness, 0], [0, 0, 0]], top, bottom])  # 0: top centre, 1: bottom centre
    F = []
    for i in range(k):
        j = (i + 1) % k
        t_i, t_j, b_i, b_j = 2 + i, 2 + j, 2 + k + i, 2 + k + j
        F += [[0, t_j, t_i], [1, b_i, b_j], [t_i, t_j, b_j], [t_i, b_j, b_i]]
    return V, F


def main(out: Path) -> None:
    V, F = star()
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("# a five-pointed star, extruded; made by scripts/make-star.py\n"
                   + "".join(f"v {x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in V)
                   + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in F))
    print(f"wrote {out} ({len(V)} vertices, {len(F)} triangles)")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parents[1] / "datasets/shapes/star.obj")
