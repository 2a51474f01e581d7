"""The tool classes keep the four tools' geometry and action semantics exactly.

The oracle below is the plain-numpy, one-pose implementation the tools had before
they became classes (the former sim/tools.py); the classes' one torch implementation must
reproduce it to float64 round-off, in every tool, for poses, plans and geometry.
"""
from __future__ import annotations

import numpy as np
import pytest

from softgpt_cli import quat, world
from softgpt_cli.tools.dual_flats import MAX_GAP, MIN_GAP


# ---------------------------------------------------------------- the numpy oracle
def qmul(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def qmat(q):
    w, x, y, z = np.asarray(q, float) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def qexp(r):
    r = np.asarray(r, float)
    a = np.linalg.norm(r)
    if a < 1e-12:
        return np.array([1.0, 0.5 * r[0], 0.5 * r[1], 0.5 * r[2]]) / np.sqrt(1 + 0.25 * a * a)
    return np.concatenate([[np.cos(a / 2)], np.sin(a / 2) * r / a])


def qlog(q):
    q = np.asarray(q, float) / np.linalg.norm(q)
    q = -q if q[0] < 0 else q
    s = np.linalg.norm(q[1:])
    return 2.0 * q[1:] if s < 1e-12 else 2.0 * np.arctan2(s, q[0]) * q[1:] / s


SIZES = {"rolling-pin": [("capsule", (0.15, 0.05, 0.0))], "knife": [("box", (0.032, 0.15, 0.16))],
         "dual-flats": [("box", (0.032, 0.06, 0.14))] * 2, "rolling-ball": [("sphere", (0.06, 0.0, 0.0))]}


def oracle_next_pose(name, y_min, pose, action, scale):
    a = np.clip(np.asarray(action, float), -1.0, 1.0) * scale
    p, q, new = np.array(pose[:3], float), np.array(pose[3:7], float), np.array(pose, float)
    size = SIZES[name][0][1]
    if name == "rolling-pin":
        roll, yaw, dy = a
        p = p + size[1] * roll * np.cross(qmat(q)[:, 0], [0.0, 1.0, 0.0])
        p[1] += dy
        q = qmul(qexp([0.0, yaw, 0.0]), qmul(q, qexp([roll, 0.0, 0.0])))
    elif name == "rolling-ball":
        p = p + a
        q = qmul(qexp(np.cross([0.0, 1.0, 0.0], a * [1, 0, 1]) / size[0]), q)
    elif name == "dual-flats":
        p = p + a[:3]
        q = qmul(qexp(a[3:6]), q)
        new[7] = np.clip(pose[7] + a[6], MIN_GAP, MAX_GAP)
    else:
        p = p + a
    new[:3] = np.clip(p, [0.1, y_min, 0.1], [0.9, 0.9, 0.9])
    new[3:7] = q / np.linalg.norm(q)
    return new


# ---------------------------------------------------------------- tests
def _poses(tool, rng, n=30):
    q = rng.normal(size=(n, 4))
    return np.concatenate([rng.uniform(0.1, 0.9, (n, 3)), q / np.linalg.norm(q, axis=1, keepdims=True),
                           rng.uniform(0.05, 0.5, (n, tool.pose_dim - 7))], 1)


@pytest.mark.parametrize("name", world.PAPER_TOOLS)
def test_sizes_and_action_semantics_are_unchanged(name):
    tool = world.make_tool(name, floor_y=3 / 64)
    assert [(p.kind, p.size) for p in tool.primitives] == SIZES[name]
    scale = tool.action_scale(0.05, 0.5, 0.08)
    expected_scale = {"rolling-pin": [0.05 / 0.05, 0.5, 0.05], "dual-flats": [0.05] * 3 + [0.5] * 3 + [0.08]}
    np.testing.assert_allclose(scale, expected_scale.get(name, [0.05] * 3), rtol=1e-15)
    rng = np.random.default_rng(1)
    for pose in _poses(tool, rng):
        act = rng.uniform(-1.3, 1.3, tool.action_dim)
        np.testing.assert_allclose(tool.next_pose(pose, act, scale),
                                   oracle_next_pose(name, tool.y_min, pose, act, scale), atol=1e-12)


@pytest.mark.parametrize("name", world.PAPER_TOOLS)
def test_plans_and_geometry_are_unchanged(name):
    tool = world.make_tool(name, floor_y=3 / 64)
    rng = np.random.default_rng(2)
    ref = _poses(tool, rng, 1)[0]
    for pose in _poses(tool, rng, 10):
        x = tool.to_plan(pose, ref)
        r = qlog(qmul(pose[3:7], qmul(np.diag([1, -1, -1, -1]) @ ref[3:7], [1, 0, 0, 0])))
        np.testing.assert_allclose(x[3:6], r, atol=1e-12)
        back = tool.from_plan(x, ref)
        np.testing.assert_allclose(back[3:7], qmul(qexp(x[3:6]), ref[3:7]) / np.linalg.norm(
            qmul(qexp(x[3:6]), ref[3:7])), atol=1e-12)
        centres, quats = tool.prim_poses(pose)
        if tool.has_gap:  # the plates either side of the centre, inner faces gap apart
            off = qmat(pose[3:7])[:, 0] * (0.5 * pose[7] + SIZES["dual-flats"][0][1][0])
            np.testing.assert_allclose(centres, [pose[:3] - off, pose[:3] + off], atol=1e-12)
        pts = rng.uniform(0, 1, (50, 3))
        local = (pts - centres[0]) @ qmat(quats[0])
        np.testing.assert_allclose(quat.qmat(quats[0]), qmat(quats[0]), atol=1e-12)
        assert tool.sdf(pose, pts).shape == (len(tool.primitives), 50)
        if tool.primitives[0].kind == "sphere":
            np.testing.assert_allclose(tool.sdf(pose, pts)[0], np.linalg.norm(local, axis=1) - 0.06, atol=1e-12)


def test_quaternions_agree_with_the_oracle():
    rng = np.random.default_rng(3)
    for r in [*rng.normal(size=(10, 3)), np.zeros(3), np.full(3, 1e-9)]:
        np.testing.assert_allclose(quat.qexp(r), qexp(r), atol=1e-12)
        q = qexp(r)
        np.testing.assert_allclose(quat.qlog(q), qlog(q), atol=1e-9)
        np.testing.assert_allclose(quat.qmul(q, -q[::-1]), qmul(q, -q[::-1]), atol=1e-12)
