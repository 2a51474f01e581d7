"""The gymnasium environments, shapes, surface clouds, targets and pictures, at tiny sizes."""
import dataclasses

import gymnasium
import numpy as np
import pytest
from click.testing import CliRunner

from softgpt_cli import world
from softgpt_cli.errors import UserError
from softgpt_cli.sim.config import SimConfig
from softgpt_cli.sim.env import DoughEnv, env_id, make_task_env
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


def test_gymnasium_ids_use_the_committed_targets():
    assert env_id("rolling") == "softgpt/Rolling-v0"
    env = gymnasium.make("softgpt/Cutting-v0", sim=TINY)
    obs, info = env.reset(seed=1)
    assert obs["points"].shape == (TINY.surface_points, 3)
    assert info["norm_inc_iou"] == 0.0 and 0 < info["iou"]
    _, reward, *_ = env.step(np.zeros(3, np.float32))
    assert np.isfinite(reward)
    env.close()


def test_scripted_program_reaches_its_target(tmp_path):
    """make-targets writes a file; the program, rerun on the same seed, ends at norm. inc. IoU 1."""
    from softgpt_cli.sim.command import make_targets
    from softgpt_cli.sim.targets import load_target, scripted_actions, scripted_policy

    sets = ["--set", "sim.n_particles=800", "--set", "sim.lqt_points=3", "--set", "sim.move_scale=0.025",
            "--set", "sim.horizon=16"]
    result = CliRunner().invoke(make_targets, ["--task", "shaping", "-o", str(tmp_path), "--quiet", *sets])
    assert result.exit_code == 0, result.output
    target = load_target("shaping", tmp_path / "shaping.h5")
    cfg = dataclasses.replace(TINY, horizon=16, move_scale=0.025, randomize=False)
    assert len(scripted_actions("shaping", cfg)) == 2 * len(scripted_actions("shaping", SimConfig()))
    env = DoughEnv("rolling-ball", "ball", cfg, target=target)
    policy = scripted_policy("shaping", cfg)
    obs, info = env.reset(seed=0)
    for t in range(cfg.horizon):
        obs, _, _, truncated, info = env.step(policy.act(obs, t))
    assert truncated and info["norm_inc_iou"] == pytest.approx(1.0)
    env.close()
    with pytest.raises(UserError, match="make-targets"):
        load_target("rolling", tmp_path / "rolling.h5")


def test_make_task_env_takes_the_task_yield_stress():
    env = make_task_env("rolling", dataclasses.replace(TINY, yield_stress=123.0))
    assert env.cfg.yield_stress == world.TASKS["rolling"].yield_stress
    assert env.tool_name == "rolling-pin" and env.shape == "ball"
    env.close()
