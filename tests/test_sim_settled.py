"""Settled starts, the gymnasium checker on every id, and no blow-up at full speed (cpu preset)."""
import dataclasses
import os
import warnings
from pathlib import Path

import gymnasium
import numpy as np
import pytest

from softgpt_cli import world
from softgpt_cli.errors import UserError
from softgpt_cli.sim.config import SimConfig, particles_per_cell
from softgpt_cli.sim.env import DoughEnv, env_id



def test_presets_resolve_every_shape_and_fix_the_time_per_action():
    from softgpt_cli.config import load_recipe

    cpu, paper = SimConfig(), load_recipe(None, ["sim.preset=paper"]).sim
    assert (cpu.grid, cpu.n_particles, paper.grid, paper.n_particles) == (32, 1500, 64, 10000)
    for cfg in (cpu, paper):
        assert min(particles_per_cell(cfg, s) for s in world.SHAPES) >= 8 and cfg.particles_per_cell >= 8
        assert cfg.substep <= cfg.cfl_safety * cfg.cfl_dt * (1 + 1e-9)
        assert cfg.lqt_points * cfg.step_time == pytest.approx(cfg.action_time)
    assert paper.substep < 0.6 * cpu.substep  # half the cell, half the substep
    for recipe in Path(__file__).resolve().parents[1].glob("recipes/*.toml"):
        assert load_recipe(recipe).sim.particles_per_cell >= 8, recipe.name
    assert load_recipe(None, ["sim.preset=paper", "sim.n_particles=500"]).sim.n_particles == 500
    with pytest.raises(UserError, match=r"sim.dt=0.01 is out of range \(0, 0.000279\]"):
        load_recipe(None, ["sim.dt=1e-2"])
    with pytest.raises(UserError, match="derived"):
        load_recipe(None, ["sim.substeps=3"])
    with pytest.raises(UserError, match="preset"):
        load_recipe(None, ["sim.preset=huge"])


def test_a_zero_action_barely_changes_the_settled_dough():
    """The dough settles before the first frame: a zero action changes its shape by under 5%
    of what a press does (reward = change of the shape loss against the start)."""
    env = DoughEnv("rolling-pin", "ball", dataclasses.replace(SimConfig(), horizon=3))
    for seed in (0, 1):
        env.reset(seed=seed)
        idle = env.step(np.zeros(3))[1]
        env.reset(seed=seed)
        press = np.mean([env.step(np.array([0.0, 0.0, -1.0]))[1] for _ in range(3)])
        assert abs(idle) < 0.05 * press, (seed, idle, press)
    env.close()


@pytest.mark.parametrize("task", list(world.TASKS))
def test_gymnasium_env_checker_passes_without_warnings(task, tmp_path, monkeypatch):
    """As on a fresh clone: no bank in datasets/goals, so the id makes one for its sim settings
    on first use (one line says so), caches it, and the next make takes it from the cache."""
    from gymnasium.utils.env_checker import check_env

    from softgpt_cli.config import load_recipe

    monkeypatch.setenv("SOFTGPT_GOALS", str(tmp_path / "none"))
    monkeypatch.setenv("SOFTGPT_CACHE", str(tmp_path / "cache"))
    sim = load_recipe(sets=["sim.n_particles=300", "sim.lqt_points=2", "sim.horizon=8",
                            "sim.surface_points=64", "sim.settle_time=0.01"]).sim
    env = gymnasium.make(env_id(task), sim=sim)
    banks = list((tmp_path / "cache").rglob("*.h5"))
    assert len(banks) == 1 and banks[0].name.startswith(task)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any checker warning fails the test
        check_env(env.unwrapped, skip_render_check=True)
    env.close()
    again = gymnasium.make(env_id(task), sim=sim)  # from the cache: nothing made anew
    assert list((tmp_path / "cache").rglob("*.h5")) == banks and again.unwrapped.bank.path == banks[0]
    again.close()


def test_stable_baselines3_sac_learns_on_an_id(tmp_path, monkeypatch):
    sb3 = pytest.importorskip("stable_baselines3")
    from softgpt_cli.config import load_recipe

    monkeypatch.setenv("SOFTGPT_GOALS", str(tmp_path / "none"))
    monkeypatch.setenv("SOFTGPT_CACHE", str(tmp_path / "cache"))
    sim = load_recipe(sets=["sim.n_particles=300", "sim.lqt_points=2", "sim.horizon=8",
                            "sim.surface_points=64", "sim.settle_time=0.01"]).sim
    env = gymnasium.make(env_id("gathering"), sim=sim)
    model = sb3.SAC("MultiInputPolicy", env, learning_starts=4, batch_size=4, buffer_size=64, seed=0)
    model.learn(12)
    assert model.num_timesteps == 12 and model.replay_buffer.size() == 12
    action, _ = model.predict(env.reset(seed=0)[0], deterministic=True)
    assert env.action_space.contains(action)
    env.close()


def test_no_blow_up_in_random_full_speed_steps():
    """Every tool, random +-1 actions at the cpu preset. The suite runs 250 environment steps per
    tool; benchmarks/sim_stability.py runs 1,000 per tool at both presets (the README's figures)."""
    from softgpt_cli.sim.stability import full_speed_run

    steps = int(os.environ.get("SOFTGPT_STABILITY_STEPS", "250"))
    cfg = dataclasses.replace(SimConfig(), horizon=50)
    for task in world.TASKS.values():
        r = full_speed_run(task.tool, task.shape, cfg, steps)
        assert r["steps"] == steps and r["blowups"] == 0, (task.tool, r)


def test_scattered_pieces_settle_without_crushed_particles():
    """Pieces a few cells across used to collapse while settling (J ~ 1e-5 at 32^3) and then blow
    up under the gathering program; the compression limit keeps every particle's J >= SIG_MIN^3,
    and the program that blew up (test goal 1 of bank seed 0) runs through."""
    from softgpt_cli.sim.banks import run_goals
    from softgpt_cli.sim.goals import task_sim
    from softgpt_cli.sim.vec import Scenes
    from softgpt_cli.sim.kernels import SIG_MIN

    cfg = task_sim("gathering", dataclasses.replace(SimConfig(), threads=1))
    env = DoughEnv("dual-flats", "random", cfg, target="initial")
    for seed in range(40000000, 40000004):
        env.reset(seed=seed)
        J = np.linalg.det(env.sim.state()["F"].astype(np.float64))
        assert J.min() >= SIG_MIN ** 3 * 0.999, (seed, J.min())
    env.close()
    scenes = Scenes(("dual-flats", "random"), 1, cfg)
    [(goal, frames)] = run_goals(scenes, "gathering", cfg, 0, [("test", 1)], attempts=1)
    assert len(frames) == cfg.horizon + 1
    scenes.close()
