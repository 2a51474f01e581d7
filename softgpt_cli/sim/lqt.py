"""Batch Linear Quadratic Tracking between two tool poses (Calinon's formulation).

Each pose coordinate is a double integrator, x = [pose, velocity], u = acceleration:

    x_{t+1} = A x_t + B u_t,   A = kron([[1, dt], [0, 1]], I),   B = kron([dt^2/2, dt], I)

Stacked over the horizon, x = Sx x0 + Su u, and the trajectory minimises

    (mu - x)^T Q (mu - x) + u^T R u,   Q: weight on the goal pose (and zero velocity)
                                          at the last step only,  R = r I

    =>  u = (Su^T Q Su + R)^-1 Su^T Q (mu - Sx x0).

A and B are Kronecker products with the identity, so the coordinates decouple and
one 1-D solve serves every coordinate at once. Time is counted in steps inside the
solve (dt = 1), which keeps the problem well conditioned for any physical ``dt``
and makes ``r`` mean the same thing at every recipe size; velocities are converted
back to per-second units.
"""
from __future__ import annotations

import numpy as np


def _batch_matrices(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Sx (2n, 2) and Su (2n, n) of the 1-D double integrator with dt = 1, rows [pos, vel] per step."""
    A = np.array([[1.0, 1.0], [0.0, 1.0]])
    B = np.array([0.5, 1.0])
    Sx = np.zeros((2 * n, 2))
    Su = np.zeros((2 * n, n))
    Ak = np.eye(2)
    powers = []  # A^0 .. A^(n-1)
    for _ in range(n):
        powers.append(Ak)
        Ak = A @ Ak
    for t in range(n):  # state after t+1 controls
        Sx[2 * t:2 * t + 2] = powers[t] @ A
        for s in range(t + 1):
            Su[2 * t:2 * t + 2, s] = powers[t - s] @ B
    return Sx, Su


def plan(x0: np.ndarray, v0: np.ndarray, goal: np.ndarray, n_points: int, dt: float,
         r: float = 1e-6, stop: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Plan ``n_points`` states from pose ``x0`` moving at ``v0`` to ``goal``.

    Returns positions (n, D) and velocities (n, D) at steps 1..n (the start itself
    is not repeated); positions[-1] is the goal to within ~r. ``stop`` also asks for
    zero velocity at the goal, so consecutive plans join without overshoot; the
    start velocity ``v0`` is always honoured, so the motion is continuous.
    """
    x0, v0, goal = (np.asarray(a, dtype=np.float64).reshape(-1) for a in (x0, v0, goal))
    if not (x0.shape == v0.shape == goal.shape):
        raise ValueError(f"x0, v0 and goal must have one shape, got {x0.shape}, {v0.shape}, {goal.shape}")
    if n_points < 1:
        raise ValueError("n_points must be >= 1")
    n = int(n_points)
    Sx, Su = _batch_matrices(n)
    q = np.zeros(2 * n)
    q[-2] = 1.0  # goal pose at the last step
    if stop:
        q[-1] = 1.0  # and zero velocity there
    QSu = Su * q[:, None]
    K = np.linalg.solve(Su.T @ QSu + r * np.eye(n), QSu.T)  # (n, 2n)
    start = np.stack([x0, v0 * dt])  # (2, D): velocity in per-step units
    mu = np.zeros((2 * n, x0.size))
    mu[-2] = goal
    u = K @ (mu - Sx @ start)  # (n, D)
    traj = (Sx @ start + Su @ u).reshape(n, 2, -1)  # (n, [pos, vel], D)
    return traj[:, 0], traj[:, 1] / dt
