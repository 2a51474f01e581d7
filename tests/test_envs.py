"""--envs B: the same seed gives the same data whatever B (explore, finetune, make-goals, evaluate).

B = 1 runs the scene in this process, B = 2 in two one-thread worker processes; on the CPU the
engine is bit-identical on any thread count, so the comparisons are exact. Rounds of
``round_episodes`` = 2 with 3 episodes also cover a round cut short by the run's end (its second
batch has one scene idle).
"""
from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from softgpt_cli import dataformat as fmt
from softgpt_cli.cli import cli
from softgpt_cli.config import load_recipe
from tests.helpers import FINETUNE_TINY, read_log

EXPLORE_TINY = ("sim.n_particles=300", "sim.horizon=2", "sim.lqt_points=2", "sim.surface_points=64",
                "explore.learning_starts=1", "explore.batch_size=4", "explore.hidden=32", "explore.round_episodes=2",
                "explore.record_particles=true")
BANK_TINY = ("sim.n_particles=300", "sim.lqt_points=2", "sim.surface_points=64", "sim.horizon=8",
             "goals.train=1", "goals.test=2")


def test_explore_records_the_same_file_whatever_envs(tmp_path):
    from softgpt_cli.explore.run import Job, explore

    recipe = load_recipe(None, EXPLORE_TINY)
    data = {}
    for B in (1, 2):
        out = explore(tmp_path / f"b{B}.h5", [Job("knife", "ball", 0, 3)], recipe, 0, "cpu", envs=B)
        with fmt.open_dataset(out) as ds:
            refs = ds.episodes("knife", "ball")
            data[B] = [(ds.read(r), ds.episode_attrs(r)["seed"]) for r in refs]
    assert len(data[1]) == 3 and len(data[2]) == 3
    for (a, sa), (b, sb) in zip(data[1], data[2]):
        assert sa == sb and set(a) == set(b) and "particles" in a
        for k in a:
            assert np.array_equal(a[k], b[k]), k
    assert not np.array_equal(data[1][0][0]["action"], data[1][1][0]["action"])  # episodes draw their own noise


@pytest.mark.parametrize("variant", ["sac", "full"])
def test_finetune_logs_the_same_rows_whatever_envs(variant, finetune_models, tmp_path, monkeypatch, one_torch_thread):
    from softgpt_cli.finetune.run import finetune

    model, skel, targets = finetune_models
    monkeypatch.setenv("SOFTGPT_GOALS", str(targets))
    recipe = load_recipe(None, (*FINETUNE_TINY, "finetune.round_episodes=2"))
    rows = {}
    for B in (1, 2):
        finetune("rolling", variant, model, skel, tmp_path / f"b{B}" / "policy.pt", recipe, seed=0, episodes=3,
                 envs=B)
        rows[B] = [{k: v for k, v in r.items() if k != "wall_time"} for r in read_log(tmp_path / f"b{B}" /
                                                                                      "policy.log.jsonl")]
    assert [r["episode"] for r in rows[2]] == [0, 1, 2]
    assert rows[1] == rows[2]
    assert rows[2][-1]["updates"] > 0 and rows[2][-1]["env_steps"] == 9


@pytest.fixture(scope="module")
def banks(tmp_path_factory):
    """The same shaping goal bank made with B = 1 and with B = 2."""
    from softgpt_cli.sim.banks import make_bank

    d = tmp_path_factory.mktemp("banks")
    recipe = load_recipe(None, BANK_TINY)
    return {B: make_bank(d / f"b{B}" / "shaping.h5", "shaping", recipe, envs=B, picture=False) for B in (1, 2)}


def test_make_bank_gives_the_same_goals_whatever_envs(banks):
    from softgpt_cli.sim.goals import read_bank

    one, two = (read_bank(banks[B], "shaping").goals for B in (1, 2))
    assert [(g.split, g.index, g.seed, g.params) for g in one] == [(g.split, g.index, g.seed, g.params) for g in two]
    assert len(one) == 3
    for a, b in zip(one, two):
        for k in ("initial_particles", "initial_pose", "particles"):
            assert np.array_equal(getattr(a, k), getattr(b, k)), k


def test_evaluate_gives_the_same_summary_whatever_envs(banks, tmp_path):
    from softgpt_cli.evaluate.run import evaluate

    recipe = load_recipe(None, BANK_TINY)
    got = {B: evaluate("shaping", None, tmp_path / f"b{B}", recipe, 0, "cpu", episodes=2, goals=banks[1], envs=B)
           for B in (1, 2)}
    assert set(got[1]["results"]) == {"oracle", "default", "random", "ceiling"}
    assert got[1]["results"] == got[2]["results"]
    r = got[2]["results"]["random"]["per_episode"]["return"]
    assert r[0] != r[1]  # each episode draws its own random actions


@pytest.mark.parametrize("command", [
    ["explore", "--tool", "knife", "--shape", "ball"],
    ["finetune", "--task", "rolling", "--model", "missing.pt"],
    ["evaluate", "--task", "rolling"],
    ["make-goals", "--task", "rolling"],
])
def test_envs_below_one_is_one_line_exit_2(command, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = CliRunner().invoke(cli, [*command, "--envs", "0"])
    assert res.exit_code == 2, res.output
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and lines[0] == "error: --envs must be at least 1, got 0"
    assert not list(tmp_path.iterdir())


def test_run_envs_is_a_recipe_key_outside_every_stage_key():
    recipe = load_recipe(None, ["run.envs=3"])
    assert recipe.run.envs == 3
    assert recipe.section_hash("sim", "explore") == load_recipe(None, []).section_hash("sim", "explore")
    assert json.loads(recipe.to_json())["run"]["envs"] == 3
