"""Taichi helpers of the engine: warm-started 3x3 SVD, primitive SDFs, quaternions."""
import taichi as ti

KINDS = {"sphere": 0, "capsule": 1, "box": 2}
"""Primitive kind codes used at compile time."""


@ti.func
def bspline(d):
    """Quadratic B-spline weights per axis of a node at offset d (cells) from the particle."""
    a = ti.abs(d)
    return ti.select(a < 0.5, 0.75 - a * a, 0.5 * (1.5 - a) ** 2)


@ti.func
def svd_warm(F, V):
    """F = U diag(sig) V^T by one-sided Jacobi on F V, two sweeps from the previous V.

    U and V are rotations; the last singular value carries the sign of det F (as in
    ti.svd). Columns are re-orthonormalised so V does not drift in float32.
    """
    B = F @ V
    for _ in range(2):  # a runtime loop: unrolled, it doubles the compile time for nothing
        for pq in ti.static(((0, 1), (0, 2), (1, 2))):
            p, q = ti.static(pq[0], pq[1])
            bp = ti.Vector([B[0, p], B[1, p], B[2, p]])
            bq = ti.Vector([B[0, q], B[1, q], B[2, q]])
            alpha, beta, gamma = bp.dot(bp), bq.dot(bq), bp.dot(bq)
            c, s = 1.0, 0.0
            if ti.abs(gamma) > 1e-30:  # rotate the pair (p, q) so columns p, q become orthogonal
                zeta = (beta - alpha) / (2.0 * gamma)
                t = 1.0 / (ti.abs(zeta) + ti.sqrt(1.0 + zeta * zeta))
                if zeta < 0:
                    t = -t
                c = 1.0 / ti.sqrt(1.0 + t * t)
                s = c * t
            for i in ti.static(range(3)):
                b1, b2 = B[i, p], B[i, q]
                B[i, p], B[i, q] = c * b1 - s * b2, s * b1 + c * b2
                v1, v2 = V[i, p], V[i, q]
                V[i, p], V[i, q] = c * v1 - s * v2, s * v1 + c * v2
    b0 = ti.Vector([B[0, 0], B[1, 0], B[2, 0]])
    b1 = ti.Vector([B[0, 1], B[1, 1], B[2, 1]])
    b2 = ti.Vector([B[0, 2], B[1, 2], B[2, 2]])
    u0 = b0 / ti.max(b0.norm(), 1e-20)
    w = b1 - b1.dot(u0) * u0
    u1 = w / ti.max(w.norm(), 1e-20)
    u2 = u0.cross(u1)
    sig = ti.Vector([u0.dot(b0), u1.dot(b1), u2.dot(b2)])
    v0 = ti.Vector([V[0, 0], V[1, 0], V[2, 0]]).normalized()
    v1 = ti.Vector([V[0, 1], V[1, 1], V[2, 1]])
    v1 = (v1 - v1.dot(v0) * v0).normalized()
    return ti.Matrix.cols([u0, u1, u2]), sig, ti.Matrix.cols([v0, v1, v0.cross(v1)])


@ti.func
def sdf_normal(kind: ti.template(), size: ti.template(), p):
    """Signed distance and outward normal of a primitive at local point p (tools.primitive_sdf)."""
    d, n = 0.0, ti.Vector([0.0, 1.0, 0.0])
    if ti.static(kind == KINDS["sphere"]):
        r = p.norm()
        d = r - size[0]
        if r > 1e-9:
            n = p / r
    elif ti.static(kind == KINDS["capsule"]):
        q = p
        q[0] -= ti.math.clamp(q[0], -size[0], size[0])
        r = q.norm()
        d = r - size[1]
        if r > 1e-9:
            n = q / r
    else:  # box
        h = ti.Vector([size[0], size[1], size[2]])
        q = ti.abs(p) - h
        outside = ti.max(q, 0.0)
        d = outside.norm() + ti.min(q.max(), 0.0)
        if q.max() > 0:
            n = ti.math.sign(p) * outside / outside.norm()
        elif q[0] >= q[1] and q[0] >= q[2]:  # inside: out through the nearest face
            n = ti.Vector([1.0 if p[0] >= 0 else -1.0, 0.0, 0.0])
        elif q[1] >= q[2]:
            n = ti.Vector([0.0, 1.0 if p[1] >= 0 else -1.0, 0.0])
        else:
            n = ti.Vector([0.0, 0.0, 1.0 if p[2] >= 0 else -1.0])
    return d, n


@ti.func
def qmul(a, b):
    return ti.Vector([
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    ])


@ti.func
def qmat(q):
    w, x, y, z = q[0], q[1], q[2], q[3]
    return ti.Matrix([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])
