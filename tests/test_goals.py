"""Goal banks: made by make-goals at the run's sim settings, reached by their own program, refused elsewhere."""
from __future__ import annotations

import dataclasses

import gymnasium
import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from softgpt_cli import dataformat as fmt
from softgpt_cli.errors import UserError
from softgpt_cli.sim.config import SimConfig
from softgpt_cli.sim.programs import PARAM_RANGES

SETS = ("sim.n_particles=300", "sim.lqt_points=2", "sim.surface_points=64", "sim.horizon=8",
        "goals.train=2", "goals.test=2")
SIM = SimConfig(n_particles=300, lqt_points=2, surface_points=64, horizon=8)


@pytest.fixture(scope="module")
def bank_dir(tmp_path_factory):
    from softgpt_cli.sim.command import make_goals
    d = tmp_path_factory.mktemp("goals")
    args = ["--task", "shaping", "-o", str(d), "--quiet", *[a for s in SETS for a in ("--set", s)]]
    res = CliRunner().invoke(make_goals, args)
    assert res.exit_code == 0, res.output
    return d


def test_bank_keeps_starts_parameters_and_settings(bank_dir):
    from softgpt_cli.sim.goals import read_bank, sim_settings
    bank = read_bank(bank_dir / "shaping.h5", "shaping", SIM)
    train, test = bank.split("train"), bank.split("test")
    assert len(train) == 2 and len(test) == 2
    assert not {g.seed for g in train} & {g.seed for g in test}  # disjoint seeds
    assert bank.settings["sim"] == sim_settings("shaping", SIM)
    for g in bank.goals:
        assert set(g.params) == set(PARAM_RANGES["shaping"])
        assert all(lo <= g.params[k] <= hi for k, (lo, hi) in PARAM_RANGES["shaping"].items())
        assert g.initial_particles.shape == g.particles.shape == (300, 3) and g.initial_pose.shape == (7,)
        assert np.abs(g.particles - g.initial_particles).max() > 0.01  # the program deformed the dough
    assert train[0].params != train[1].params
    assert not np.array_equal(train[0].initial_particles, train[1].initial_particles)  # randomised starts
    assert fmt.validate(bank_dir / "shaping.h5") == []


def test_oracle_reaches_its_goal_and_the_env_samples_pairs(bank_dir):
    from softgpt_cli.sim.goals import make_task_env
    from softgpt_cli.sim.programs import scripted_policy
    env = make_task_env("shaping", SIM, goals=bank_dir / "shaping.h5", split="test")
    for goal in env.goals:
        obs, info = env.reset(seed=5, options={"goal": goal})
        assert info["goal"] == f"test/{goal.index}" and info["norm_inc_iou"] == 0.0
        np.testing.assert_array_equal(env.particles(), goal.initial_particles)  # the goal's own start,
        assert np.abs(env.sim.state()["F"] - np.eye(3)).max() > 1e-4  # settled: its deformation too
        oracle = scripted_policy("shaping", env.cfg, goal.params)
        for t in range(env.max_steps):
            obs, r, _, truncated, info = env.step(oracle.act(obs, t))
        assert truncated and info["norm_inc_iou"] >= 0.9
        np.testing.assert_array_equal(env.particles(), goal.particles)  # so the program replays the goal
    starts = {env.reset(seed=s)[1]["goal"] for s in range(12)}
    assert starts == {"test/0", "test/1"}  # reset(seed) draws a goal of the split from the seed
    env.close()


def test_gymnasium_id_runs_a_goal_bank(bank_dir):
    env = gymnasium.make("softgpt/Shaping-v0", sim=SIM, goals=bank_dir / "shaping.h5")
    obs, info = env.reset(seed=1)
    assert obs["points"].shape == (64, 3) and info["goal"].startswith("train/")
    _, reward, *_ = env.step(np.zeros(3, np.float32))
    assert np.isfinite(reward)
    env.close()


def test_other_sim_settings_and_old_files_are_refused(bank_dir, tmp_path):
    from softgpt_cli.sim.goals import make_task_env
    with pytest.raises(UserError, match=r"other sim settings .*n_particles 300 vs 400.*make-goals"):
        make_task_env("shaping", dataclasses.replace(SIM, n_particles=400), goals=bank_dir / "shaping.h5")
    with pytest.raises(UserError, match="holds goals of 'shaping', not 'rolling'"):
        make_task_env("rolling", SIM, goals=bank_dir / "shaping.h5")
    old = tmp_path / "old.h5"  # a format 1.0 single-target file
    with h5py.File(old, "w") as f:
        for k, v in fmt.provenance("target", "{}", 0, [], {}).items():
            f.attrs[k] = v
        f.attrs["format_version"], f.attrs["task"] = "1.0.0", "shaping"
        f.create_dataset("mass", data=np.zeros((4, 4, 4), np.float32))
    with pytest.raises(UserError, match="single-target file .* remake it with softgpt make-goals"):
        make_task_env("shaping", SIM, goals=old)


def test_an_unfinished_bank_is_continued(bank_dir, tmp_path, monkeypatch):
    from softgpt_cli.config import load_recipe
    from softgpt_cli.sim import banks, goals
    d = fmt.read_bank_record(bank_dir / "shaping.h5")
    part = tmp_path / "shaping.h5"
    fmt.write_bank(part, "shaping", d["settings"], d["goals"][:3], "{}", 0, complete=False)  # killed after 3
    with pytest.raises(UserError, match="unfinished"):
        goals.read_bank(part, "shaping")
    made = []
    run_goals = banks.run_goals
    monkeypatch.setattr(banks, "run_goals", lambda *a, **k: made.extend(a[4]) or run_goals(*a, **k))
    banks.make_bank(part, "shaping", load_recipe(None, SETS), picture=False)
    assert made == [("test", 1)]
    bank = goals.read_bank(part, "shaping")
    np.testing.assert_array_equal(bank.split("train")[0].particles, d["goals"][0]["particles"])
    np.testing.assert_allclose(bank.split("test")[1].particles, d["goals"][3]["particles"], atol=1e-4)
