"""Unit quaternions (w, x, y, z), batched over leading axes: the one home of rotation maths.

Written once in torch (differentiable, so thinking can take gradients through a
tool's motion). numpy arrays in give numpy arrays out, computed in float64
through the same functions, for the simulator and the metrics. The Taichi kernels
keep their own ``ti.func`` copies (sim/ti_math.py), which cannot call Python.
numpy and torch are imported when first used (world.py imports the tools, which import this).
"""
from __future__ import annotations


def _torch():
    import torch  # here, not at the top: world.py imports the tools, and `softgpt --help` must stay light
    return torch


def _numpy_in(fn):
    """Let ``fn`` (torch in, torch out) take and return numpy arrays too (float64)."""
    def wrapped(*args):
        import numpy as np
        if any(isinstance(a, _torch().Tensor) for a in args):
            return fn(*args)
        out = fn(*(_torch().as_tensor(np.asarray(a, np.float64)) for a in args))
        return out.numpy()
    wrapped.__doc__, wrapped.__name__ = fn.__doc__, fn.__name__
    return wrapped


@_numpy_in
def qmul(a, b):
    """Hamilton product a * b of (..., 4) quaternions."""
    torch = _torch()
    w1, x1, y1, z1 = a.unbind(-1)
    w2, x2, y2, z2 = b.unbind(-1)
    return torch.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
                        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2], -1)


@_numpy_in
def qconj(q):
    """Conjugate (the inverse of a unit quaternion)."""
    return q * q.new_tensor([1.0, -1.0, -1.0, -1.0])


@_numpy_in
def qexp(r):
    """Quaternion (..., 4) of rotation vectors r (..., 3) (axis * angle); smooth through zero."""
    torch = _torch()
    a = r.norm(dim=-1, keepdim=True)
    small = a < 1e-6
    a_safe = torch.where(small, torch.ones_like(a), a)
    s = torch.where(small, 0.5 - a * a / 48, torch.sin(a_safe / 2) / a_safe)  # sin(a/2)/a
    return torch.cat([torch.cos(a / 2), s * r], -1)


@_numpy_in
def qlog(q):
    """Rotation vector (..., 3) of unit quaternions (..., 4), taking the short way round."""
    torch = _torch()
    q = q / q.norm(dim=-1, keepdim=True)
    q = torch.where(q[..., :1] < 0, -q, q)
    v = q[..., 1:]
    s = v.norm(dim=-1, keepdim=True)
    small = s < 1e-12
    s_safe = torch.where(small, torch.ones_like(s), s)
    return torch.where(small, 2.0 * v, 2.0 * torch.atan2(s, q[..., :1]) * v / s_safe)


@_numpy_in
def qmat(q):
    """Rotation matrices (..., 3, 3), world from local, of quaternions (..., 4) (normalised here)."""
    torch = _torch()
    w, x, y, z = (q / q.norm(dim=-1, keepdim=True)).unbind(-1)
    return torch.stack([
        torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        torch.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        torch.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


@_numpy_in
def local_x(q):
    """R(q) e_x for unit quaternions (..., 4) -> (..., 3): a tool's local x axis in the world."""
    torch = _torch()
    w, x, y, z = q.unbind(-1)
    return torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)], -1)
