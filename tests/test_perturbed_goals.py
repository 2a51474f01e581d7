"""Goals made by actions: a program with noise on its actions (make-goals --source perturbed) and a
demonstration's final state (make-goals --demos); each keeps its actions, and their replay is its oracle."""
from __future__ import annotations

import json

import numpy as np
import pytest
from tests.helpers import run_cli, set_options
from softgpt_cli import dataformat as fmt
from softgpt_cli.sim.config import SimConfig

SETS = ("sim.n_particles=300", "sim.lqt_points=2", "sim.surface_points=64", "sim.horizon=8",
        "goals.train=1", "goals.test=2")
SIM = SimConfig(n_particles=300, lqt_points=2, surface_points=64, horizon=8)


def _make_goals(*args):
    return run_cli("make-goals", *args, "--quiet", *set_options(SETS))


@pytest.fixture(scope="module")
def banks(tmp_path_factory):
    """The same bank seed made twice: from the programs and from the programs with noise."""
    out = {}
    for source in ("program", "perturbed"):
        d = tmp_path_factory.mktemp(source)
        res = _make_goals("--task", "cutting", "--source", source, "-o", d)
        assert res.exit_code == 0, res.output
        out[source] = d / "cutting.h5"
    return out


def test_a_perturbed_goal_is_its_program_with_noise_and_keeps_its_actions(banks):
    from softgpt_cli.sim.goals import read_bank
    from softgpt_cli.sim.programs import scripted_actions
    program, perturbed = (read_bank(banks[k], "cutting", SIM) for k in ("program", "perturbed"))
    assert perturbed.settings["source"] == "perturbed" and perturbed.settings["noise"] == 0.3
    assert program.settings["source"] == "program" and "noise" not in program.settings
    for p, q in zip(program.goals, perturbed.goals):
        assert (p.made, q.made) == ("program", "perturbed")
        assert p.params == q.params and p.seed == q.seed  # the same program from the same start ...
        np.testing.assert_array_equal(p.initial_particles, q.initial_particles)
        prog = np.stack(scripted_actions("cutting", SIM, p.params))
        assert p.actions.shape == q.actions.shape == (8, 3)
        np.testing.assert_array_equal(p.actions[:len(prog)], prog)  # a program goal stores its program
        noise = q.actions - p.actions
        assert np.abs(noise).max() > 0.05 and np.abs(q.actions).max() <= 1  # ... with noise, clipped
        assert np.abs(q.particles - p.particles).max() > 1e-3  # another goal: no program made it
    assert fmt.validate(banks["perturbed"]) == []


@pytest.mark.parametrize("source", ["program", "perturbed"])
def test_the_replay_of_a_goals_actions_reaches_it_exactly(banks, source):
    """The oracle of a goal made by actions is their replay: the goal itself, score 1."""
    from softgpt_cli.evaluate.references import reference_policies
    from softgpt_cli.finetune.prior import ActionPrior
    from softgpt_cli.sim.goals import make_task_env
    env = make_task_env("cutting", SIM, goals=banks[source], split="test")
    oracle = reference_policies(3, "cutting", env.cfg, 0, ActionPrior("cutting", env.cfg, 0.0))["oracle"]
    for goal in env.goals:
        obs, _ = env.reset(seed=0, options={"goal": goal})
        act = oracle(goal, 0)
        for t in range(env.max_steps):
            obs, _, _, _, info = env.step(act(obs, t))
        np.testing.assert_array_equal(env.particles(), goal.particles)
        assert info["norm_inc_iou"] > 0.999
    env.close()


def test_bad_noise_and_source_are_refused_in_one_line(tmp_path):
    res = _make_goals("--task", "cutting", "--source", "perturbed", "--set", "goals.noise=-1", "-o", tmp_path)
    assert res.exit_code == 2 and "goals.noise" in res.output and "[0, 2]" in res.output
    res = _make_goals("--task", "cutting", "--set", "goals.source=random", "-o", tmp_path)
    assert res.exit_code == 2 and "goals.source must be one of program, perturbed" in res.output
    res = _make_goals("--task", "cutting", "--set", "goals.noise_share=0", "-o", tmp_path)
    assert res.exit_code == 2 and "goals.noise_share" in res.output
    assert not list(tmp_path.iterdir())  # nothing left behind


def test_an_older_bank_without_actions_falls_back_to_its_program(banks, tmp_path):
    """A 1.4 bank has no actions: its oracle is its program, which made it."""
    import shutil

    import h5py

    from softgpt_cli.sim.goals import read_bank
    from softgpt_cli.sim.programs import scripted_actions
    old = tmp_path / "cutting.h5"
    shutil.copy(banks["program"], old)
    with h5py.File(old, "a") as f:
        f.attrs["format_version"] = "1.4.0"
        for split in ("train", "test"):
            for g in f[split].values():
                del g["actions"], g.attrs["made"]
    goal = read_bank(old, "cutting", SIM).split("test")[0]
    assert goal.actions is None and goal.made == "program"
    np.testing.assert_array_equal(np.stack(goal.oracle_actions("cutting", SIM)),
                                  np.stack(scripted_actions("cutting", SIM, goal.params)))


def test_demonstrations_become_test_goals_with_their_actions(banks, tmp_path):
    """make-goals --demos: each demonstration's final state is a test goal whose oracle replays it."""
    import shutil

    from softgpt_cli.sim.goals import make_task_env, read_bank
    bank = tmp_path / "cutting.h5"
    shutil.copy(banks["program"], bank)
    demo = tmp_path / "demos.h5"
    res = run_cli("demos", "make", "--task", "cutting", "-n", "1", "-o", demo, "--quiet", *set_options(SETS))
    assert res.exit_code == 0, res.output
    for _ in range(2):  # the second time adds nothing
        res = _make_goals("--task", "cutting", "--demos", demo, "-o", tmp_path)
        assert res.exit_code == 0, res.output
    goals = read_bank(bank, "cutting", SIM).split("test")
    assert [g.made for g in goals] == ["program", "program", "demo"]
    goal = goals[-1]
    assert goal.index == 2 and not goal.imported and goal.source["episode"]
    with fmt.Dataset(bank, "goals") as ds:
        assert any(p["sha256"] == fmt.file_sha256(demo) for p in json.loads(ds.f.attrs["parents"]))
    env = make_task_env("cutting", SIM, goals=bank, split="test")
    obs, _ = env.reset(seed=0, options={"goal": goal})
    for a in goal.oracle_actions("cutting", SIM):
        obs, _, _, _, info = env.step(a)
    env.close()
    assert info["norm_inc_iou"] > 0.99
    res = _make_goals("--task", "cutting", "--demos", tmp_path / "missing.h5", "-o", tmp_path)
    assert res.exit_code == 2


def test_a_finished_bank_of_the_other_source_is_never_overwritten(banks, tmp_path):
    import shutil
    shutil.copy(banks["program"], tmp_path / "cutting.h5")
    before = (tmp_path / "cutting.h5").read_bytes()
    res = _make_goals("--task", "cutting", "--source", "perturbed", "-o", tmp_path)
    assert res.exit_code == 2 and "holds a finished bank of program goals" in res.output
    assert (tmp_path / "cutting.h5").read_bytes() == before


def test_perturbed_demonstrations_are_their_programs_with_noise(tmp_path):
    """demos make --source perturbed: a program's actions with the recipe's noise, replayed as a demonstration."""
    from softgpt_cli.demos.record import read_demos
    from softgpt_cli.sim.programs import scripted_actions
    out = tmp_path / "demos.h5"
    res = run_cli("demos", "make", "--task", "cutting", "-n", "1", "--source", "perturbed", "-o", out, "--quiet",
                  *set_options(SETS))
    assert res.exit_code == 0, res.output
    (demo,) = read_demos(out, "cutting", SIM)
    assert demo["source"]["kind"] == "perturbed"
    program = np.stack(scripted_actions("cutting", SIM, demo["source"]["params"]))
    assert np.abs(demo["action"] - program).max() > 0.05 and np.abs(demo["action"]).max() <= 1
    res = run_cli("demos", "make", "--task", "cutting", "-n", "1", "-o", out, "--quiet", *set_options(SETS))
    assert res.exit_code == 2  # a file of perturbed demonstrations is not continued as program ones
