"""Batch LQT between tool poses: starts where the tool is, ends at the goal, smoothly."""
import numpy as np
import pytest

from softgpt_cli.sim.lqt import plan

DT = 19 * 1e-4  # one environment step


@pytest.mark.parametrize("n", [2, 10, 50])
def test_shapes_and_goal_reached_at_rest(n):
    x0 = np.array([0.5, 0.3, 0.5, 0.0, 0.0, 0.0, 0.2])
    goal = x0 + np.array([0.05, -0.04, 0.0, 0.1, -0.3, 0.0, -0.08])
    pos, vel = plan(x0, np.zeros(7), goal, n, DT)
    assert pos.shape == (n, 7) and vel.shape == (n, 7)
    np.testing.assert_allclose(pos[-1], goal, atol=1e-6)
    np.testing.assert_allclose(vel[-1], 0.0, atol=1e-3 * np.abs(goal - x0).max() / DT)


def test_starts_at_the_pose_with_continuous_velocity():
    x0, v0 = np.array([0.2, 0.4]), np.array([1.5, -0.7])  # per second
    pos, vel = plan(x0, v0, np.array([0.25, 0.38]), 20, DT)
    accel = np.abs(np.diff(np.vstack([v0, vel]), axis=0)).max()  # largest velocity change per step
    # The first step leaves x0 at about v0 (up to one step of acceleration) ...
    np.testing.assert_allclose((pos[0] - x0) / DT, v0, atol=accel)
    # ... and the velocity changes no more at the start than anywhere else.
    assert np.abs(vel[0] - v0).max() <= accel + 1e-9


def test_smooth_and_monotone_from_rest():
    d = 0.05
    pos, vel = plan(np.zeros(1), np.zeros(1), np.array([d]), 50, DT)
    x = np.concatenate([[0.0], pos[:, 0]])
    assert np.all(np.diff(x) >= -1e-12)  # never moves backwards
    # Minimum-effort double integrator: bounded acceleration, no jitter in it.
    acc = np.diff(x, 2)
    assert np.abs(acc).max() < 10 * d / 50 ** 2
    assert np.abs(np.diff(acc, 2)).max() < 1e-2 * np.abs(acc).max()


def test_coordinates_are_independent():
    x0, v0, goal = np.array([0.1, 0.7]), np.array([0.3, 0.0]), np.array([0.2, 0.6])
    pos, vel = plan(x0, v0, goal, 12, DT)
    for k in range(2):
        p1, v1 = plan(x0[k:k + 1], v0[k:k + 1], goal[k:k + 1], 12, DT)
        np.testing.assert_allclose(pos[:, k], p1[:, 0], atol=1e-12)
        np.testing.assert_allclose(vel[:, k], v1[:, 0], atol=1e-9)


def test_consecutive_plans_join_without_a_velocity_jump():
    a_pos, a_vel = plan(np.zeros(3), np.zeros(3), np.array([0.04, 0.0, -0.02]), 10, DT, stop=False)
    b_pos, b_vel = plan(a_pos[-1], a_vel[-1], np.array([0.0, 0.03, 0.0]), 10, DT, stop=False)
    jump = np.abs(b_vel[0] - a_vel[-1]).max()
    typical = np.abs(np.diff(np.vstack([a_vel, b_vel]), axis=0)).max()
    assert jump <= typical + 1e-9


def test_bad_arguments():
    with pytest.raises(ValueError):
        plan(np.zeros(3), np.zeros(2), np.zeros(3), 5, DT)
    with pytest.raises(ValueError):
        plan(np.zeros(3), np.zeros(3), np.zeros(3), 0, DT)
