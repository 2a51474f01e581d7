"""The gymnasium environments, shapes, surface clouds, targets and pictures, at tiny sizes."""
import dataclasses

import numpy as np
import pytest

from softgpt_cli import world
from softgpt_cli.errors import UserError
from softgpt_cli.sim.config import SimConfig
from softgpt_cli.sim.env import DoughEnv, env_id
from softgpt_cli.sim.shapes import make_shape
from softgpt_cli.sim.surface import surface_points

TINY = SimConfig(n_particles=800, lqt_points=3, horizon=3, surface_points=128)


@pytest.fixture(scope="module")
def env():
    e = DoughEnv("rolling-pin", "ball", TINY)
    yield e
    e.close()


@pytest.mark.parametrize("shape", world.SHAPES)
def test_shapes_rest_on_the_floor_inside_the_box(shape):
    a = make_shape(shape, 1000, np.random.default_rng(3), randomize=True)
    b = make_shape(shape, 1000, np.random.default_rng(3), randomize=True)
    c = make_shape(shape, 1000, np.random.default_rng(4), randomize=True)
    assert a.shape == (1000, 3) and a.dtype == np.float32
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert a[:, 1].min() >= 3 / 64 - 1e-6 and a[:, [0, 2]].min() > 0.1 and a.max() < 0.9
    with pytest.raises(UserError):
        make_shape("torus", 10, np.random.default_rng(0), False)


def test_surface_points_lie_on_the_shell():
    x = make_shape("ball", 2000, np.random.default_rng(0), randomize=False)
    pts = surface_points(x, 256, 0.03, np.random.default_rng(1))
    assert pts.shape == (256, 3) and pts.dtype == np.float32
    r = np.linalg.norm(pts - [0.5, 3 / 64 + 0.1, 0.5], axis=1)
    assert np.median(r) > 0.85 * 0.1 and r.max() < 0.105
    assert np.array_equal(pts, surface_points(x, 256, 0.03, np.random.default_rng(1)))


@pytest.mark.parametrize("tool", list(world.TOOLS))
def test_actions_keep_poses_in_the_workspace(tool):
    from softgpt_cli import quat
    from softgpt_cli.tools import base as tools
    from softgpt_cli.tools.dual_flats import MAX_GAP, MIN_GAP

    model = world.make_tool(tool, floor_y=3 / 64)
    scale = model.action_scale(0.05, 0.5, 0.08)
    rng = np.random.default_rng(0)
    pose = model.initial_pose(make_shape("ball", 500, rng, False))
    for _ in range(300):
        pose = model.next_pose(pose, rng.uniform(-1.5, 1.5, world.TOOLS[tool].action_dim), scale)
        assert tools.WORKSPACE_XZ[0] <= pose[0] <= tools.WORKSPACE_XZ[1]
        assert model.y_min <= pose[1] <= tools.Y_MAX
        assert np.linalg.norm(pose[3:7]) == pytest.approx(1.0)
        if model.has_gap:
            assert MIN_GAP <= pose[7] <= MAX_GAP
    if tool == "rolling-pin":  # rolls and yaws only: the axis stays horizontal
        assert abs(quat.qmat(pose[3:7])[1, 0]) < 1e-9


def test_spaces_reset_and_step(env):
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert env.action_space.shape == (3,) and env.max_steps == TINY.horizon
    assert info["blowup"] is False and info["norm_inc_iou"] == 0.0
    # The tool starts near the dough but not in it.
    assert 0 < env.tool.sdf(env.pose(), env.particles()).min() < 0.05
    for t in range(TINY.horizon):
        obs, reward, terminated, truncated, info = env.step(np.array([0.0, 0.0, -1.0]))
        assert env.observation_space.contains(obs) and isinstance(reward, float)
        assert {"density_loss", "sdf_loss", "contact_loss", "loss", "iou", "norm_inc_iou", "contact",
                "blowup"} <= set(info)
        assert not terminated and truncated == (t == TINY.horizon - 1)
    assert info["contact"]  # three actions down: the pin is in the dough
    assert env.pose()[1] == pytest.approx(obs["pose"][1])
    state = env.state()
    assert state["F"].shape == (TINY.n_particles, 3, 3) and np.isfinite(state["F"]).all()


def test_seeds_randomise_and_reproduce(env):
    a = env.reset(seed=5)[0]["points"], env.particles()
    b = env.reset(seed=5)[0]["points"], env.particles()
    c = env.reset(seed=6)[0]["points"], env.particles()
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert not np.array_equal(a[1], c[1])


def test_step_pose_reaches_the_given_pose_and_contact_flags(env):
    env.reset(seed=0)
    up = env.pose() + np.array([0.03, 0.05, 0.0, 0, 0, 0, 0])
    obs, _, _, _, info = env.step_pose(up)
    np.testing.assert_allclose(env.pose(), up, atol=1e-9)
    assert not info["contact"]  # moving away through the air


def test_blowup_terminates(env, monkeypatch):
    env.reset(seed=0)
    monkeypatch.setattr(env.sim, "velocities", lambda: np.full((TINY.n_particles, 3), np.nan, np.float32))
    _, _, terminated, _, info = env.step(env.action_space.sample())
    assert terminated and info["blowup"]
    with pytest.raises(RuntimeError):
        env.step(env.action_space.sample())


def test_render_pictures(env, tmp_path):
    from softgpt_cli.sim.render import render_sequence

    env.reset(seed=0)
    png = env.render(tmp_path / "state.png")
    assert png.stat().st_size > 10_000
    frames = [(env.particles(), env.pose()), (env.particles() + 0.01, env.pose())]
    row = render_sequence(frames, "rolling-pin", tmp_path / "row.png", ["a", "b"])
    assert row.stat().st_size > png.stat().st_size
    assert env.render().shape[2] == 3


def test_programs_keep_their_pose_changes_at_smaller_scales():
    """A program's actions are split when the action scales shrink (goal banks: tests/test_goals.py)."""
    from softgpt_cli.sim.programs import DEFAULT_PARAMS, scripted_actions

    assert env_id("rolling") == "softgpt/Rolling-v0"
    cfg = dataclasses.replace(TINY, horizon=16, move_scale=0.025)
    for task in world.TASKS:
        assert len(scripted_actions(task, SimConfig())) <= 8
    assert len(scripted_actions("shaping", cfg)) == 2 * len(scripted_actions("shaping", SimConfig()))
    assert scripted_actions("shaping", SimConfig(), DEFAULT_PARAMS["shaping"])[0].tolist() == [0, -1, 0]
    with pytest.raises(UserError, match="sim.horizon"):
        scripted_actions("shaping", dataclasses.replace(cfg, horizon=8))


def test_task_envs_take_the_task_yield_stress():
    from softgpt_cli.sim.goals import task_sim  # make_task_env's settings (its goal banks: tests/test_goals.py)
    assert task_sim("rolling", dataclasses.replace(TINY, yield_stress=123.0)).yield_stress == \
        world.TASKS["rolling"].yield_stress
