"""Gradients through the simulator (sim/diff.py, sim/diff_loss.py): the twin is the engine, and its
gradient is the derivative of its loss.

Small sizes: 300 particles, 2 actions (160 substeps); float64 twin. Compiling a twin takes ~10 s
the first time on 2 cores (Taichi caches it on disk).
"""
from __future__ import annotations

import functools

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from softgpt_cli.sim.config import SimConfig  # noqa: E402

CFG = SimConfig(n_particles=300, horizon=2)
TOOLS = {"knife": "ball", "rolling-pin": "ball"}
MATCH_TOL = 1e-4
"""Largest particle difference allowed between the twin (float64) and the engine (float32)."""
GRAD_TOL = 1e-3
"""Largest relative error allowed between the gradient and central differences (seen: ~1e-6)."""


def _actions(tool: str, seed: int = 1) -> np.ndarray:
    """Random actions that press into the dough (knife down; rolling pin down while rolling)."""
    rng = np.random.default_rng(seed)
    a = rng.uniform(-0.8, 0.8, (CFG.horizon, 3))
    a[:, 1 if tool == "knife" else 2] = -0.8
    return a


@functools.lru_cache(maxsize=None)
def _start(tool: str):
    """The settled start of DoughEnv.reset(seed=0) and the engine's particles after _actions(tool)."""
    from softgpt_cli.sim import diff
    from softgpt_cli.sim.env import DoughEnv
    env = DoughEnv(tool, TOOLS[tool], CFG)
    env.reset(seed=0)
    start = diff.start_of(env)
    after = []
    for a in _actions(tool):
        env.step(a)
        after.append(env.particles().copy())
    pose = env.pose()
    env.close()
    return start, np.stack(after), pose


def _twin(tool: str, cfg: SimConfig = CFG):
    from softgpt_cli.sim import diff
    return diff.make_twin(cfg, tool)  # made once per process


def _goal_loss(tool: str):
    """Loss toward a reachable goal: where other actions take the dough in the twin."""
    from softgpt_cli.sim import diff
    from softgpt_cli.sim.diff_loss import GoalLoss
    from softgpt_cli.sim.metrics import Target
    start, _, _ = _start(tool)
    with torch.no_grad():
        x, _ = diff.episode(_twin(tool), start, torch.as_tensor(_actions(tool, seed=7)))
    return GoalLoss(Target.from_particles(x[-1].numpy(), CFG.grid), _twin(tool).tool)


@pytest.mark.parametrize("tool", list(TOOLS))
def test_twin_reproduces_the_engine(tool):
    from softgpt_cli.sim import diff
    start, after, pose = _start(tool)
    with torch.no_grad():
        x, poses = diff.episode(_twin(tool), start, torch.as_tensor(_actions(tool)))
    assert x.shape == (CFG.horizon, CFG.n_particles, 3) and x.dtype == torch.float64
    assert np.abs(after[-1] - start.x).max() > 0.02  # the tool did shape the dough
    np.testing.assert_allclose(poses[-1].numpy(), pose, atol=1e-9)
    err = np.abs(x.numpy() - after).max()
    assert err < MATCH_TOL, f"{tool}: twin and engine differ by {err:.2e}"


def test_a_wrong_twin_is_caught():
    """10% less tool friction moves the particles far more than the tolerance."""
    import dataclasses

    from softgpt_cli.sim import diff
    start, after, _ = _start("knife")
    wrong = _twin("knife", dataclasses.replace(CFG, tool_friction=0.8 * CFG.tool_friction))
    with torch.no_grad():
        x, _ = diff.episode(wrong, start, torch.as_tensor(_actions("knife")))
    assert np.abs(x[-1].numpy() - after[-1]).max() > 10 * MATCH_TOL


def test_loss_is_the_score():
    """GoalLoss's terms equal metrics.measure's on the same particles and tool pose."""
    from softgpt_cli.sim.diff_loss import GoalLoss
    from softgpt_cli.sim.metrics import Target, measure
    from softgpt_cli.world import make_tool
    start, after, _ = _start("knife")
    pose = start.pose  # above the dough: a contact term
    tool = make_tool("knife", floor_y=3 / CFG.grid)
    goal = Target.from_particles(after[-1], CFG.grid)
    ref = measure(start.x, goal, None, None, lambda p: tool.sdf(pose, p))
    got = GoalLoss(goal, tool).terms(torch.as_tensor(start.x, dtype=torch.float64), torch.as_tensor(pose))
    for k in ("density_loss", "sdf_loss", "contact_loss", "loss"):
        assert float(got[k]) == pytest.approx(ref[k], rel=1e-6, abs=1e-9), k
    assert ref["contact_loss"] > 0


def _directional_errors(tool: str, detach_velocity: bool = False, eps: float = 1e-6) -> list:
    """Relative errors of the gradient along 3 random directions against central differences."""
    from softgpt_cli.sim import diff
    sim, (start, _, _), loss_fn = _twin(tool), _start(tool), _goal_loss(tool)
    acts = _actions(tool)
    a = torch.as_tensor(acts).requires_grad_(True)
    if detach_velocity:  # deliberately wrong: the tool's velocity as if it did not depend on the actions
        prims, poses, _ = diff.tool_path(sim.tool, CFG, torch.as_tensor(start.pose), torch.zeros(sim.tool.plan_dim,
                                         dtype=torch.float64), a, sim.tool.action_scale(0.05, 0.5, 0.08))
        prims = torch.cat([prims[..., :7], prims[..., 7:].detach()], -1)
        x = diff.simulate(sim, start, prims, [sim.S])
        loss = loss_fn(x[-1], poses[-1])
    else:
        x, poses = diff.episode(sim, start, a)
        loss = loss_fn(x[-1], poses[-1])
    loss.backward()
    g = a.grad.numpy()

    def value(b):
        with torch.no_grad():
            x, poses = diff.episode(sim, start, torch.as_tensor(b))
            return float(loss_fn(x[-1], poses[-1]))

    rng = np.random.default_rng(3)
    errors = []
    for _ in range(3):
        d = rng.standard_normal(acts.shape)
        d /= np.linalg.norm(d)
        fd = (value(acts + eps * d) - value(acts - eps * d)) / (2 * eps)
        assert abs(fd) > 1e-3  # a direction the loss does change along
        errors.append(abs(float(g.ravel() @ d.ravel()) - fd) / abs(fd))
    return errors


@pytest.mark.parametrize("tool", list(TOOLS))
def test_gradient_matches_finite_differences(tool):
    errors = _directional_errors(tool)
    assert max(errors) < GRAD_TOL, f"{tool}: relative errors {errors}"


def test_a_wrong_gradient_is_caught():
    """Dropping one path (the tool's velocity through the actions) fails the same check."""
    errors = _directional_errors("knife", detach_velocity=True)
    assert max(errors) > 10 * GRAD_TOL, f"relative errors {errors}"


def test_gradient_wrt_the_start_state():
    """The start's particles and deformation gradients get their gradients too (tensors in Start)."""
    import dataclasses

    from softgpt_cli.sim import diff
    sim, (start, _, _), loss_fn = _twin("knife"), _start("knife"), _goal_loss("knife")
    acts = torch.as_tensor(_actions("knife"))
    x0 = torch.as_tensor(start.x, dtype=torch.float64).requires_grad_(True)
    F0 = torch.as_tensor(start.F, dtype=torch.float64).requires_grad_(True)
    x, poses = diff.episode(sim, dataclasses.replace(start, x=x0, F=F0), acts)
    loss_fn(x[-1], poses[-1]).backward()
    rng = np.random.default_rng(4)
    dx, dF = rng.standard_normal(start.x.shape), rng.standard_normal(start.F.shape)
    eps = 1e-7  # particles resting on the floor sit on the wall clamp, a kink: 1e-6 crosses it (0.5% off)

    def value(s):
        with torch.no_grad():
            moved = dataclasses.replace(start, x=start.x + s * dx, F=start.F + s * dF)
            x, poses = diff.episode(sim, moved, acts)
            return float(loss_fn(x[-1], poses[-1]))

    fd = (value(eps) - value(-eps)) / (2 * eps)
    an = float((x0.grad.numpy() * dx).sum() + (F0.grad.numpy() * dF).sum())
    assert abs(fd) > 1e-3
    assert abs(an - fd) / abs(fd) < GRAD_TOL, (an, fd)
