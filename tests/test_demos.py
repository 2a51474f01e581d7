"""Demonstrations (issue #37): a person's pose file round trip, the scripted demonstrator, bad inputs,
and behaviour cloning that reproduces a demonstration's final shape on its own goal."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tests.helpers import FINETUNE_TINY as TINY, run_cli, set_options

SETS = set_options(TINY)


def one_error(res, match: str) -> None:
    """A refused command: exit code 2 and one line "error: ..." naming ``match``."""
    assert res.exit_code == 2, res.output
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and match in lines[0], res.output


def press_poses(recipe, steps: int = 3) -> np.ndarray:
    """The rolling pin pressed straight down from its start pose over the task's ball: what a person
    would write down (each pose one action [0, 0, -1] from the one before)."""
    from softgpt_cli.demos.record import demo_env, start_seed
    from softgpt_cli.world import get_tool
    env = demo_env("rolling", recipe.sim)
    env.reset(options={"start_seed": start_seed(0, 0)})
    tool = get_tool("rolling-pin")
    scale = tool.action_scale(recipe.sim.move_scale, recipe.sim.rotate_scale, recipe.sim.gap_scale)
    poses = [env.pose()]
    for _ in range(steps):
        poses.append(tool.next_pose(poses[-1], np.array([0.0, 0.0, -1.0]), scale))
    env.close()
    return np.stack(poses)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory, finetune_models):
    """(demos file recorded from a hand-written CSV pose file, the poses, the recipe)."""
    from softgpt_cli.config import load_recipe
    from softgpt_cli.demos.record import write_pose_file
    d = tmp_path_factory.mktemp("demos")
    recipe = load_recipe(None, TINY)
    poses = press_poses(recipe)
    csv = write_pose_file(d / "press.csv", "rolling-pin", poses)
    res = run_cli("demos", "record", "--task", "rolling", "--poses", csv, "-o", d / "demos.h5", *SETS)
    assert res.exit_code == 0, res.output
    return d / "demos.h5", poses, recipe


def test_a_pose_file_round_trips_through_the_simulator(recorded, tmp_path):
    from softgpt_cli.demos.record import read_demos, write_pose_file
    path, poses, recipe = recorded
    (demo,) = read_demos(path, "rolling", recipe.sim)
    np.testing.assert_allclose(demo["tool_pose"], poses, atol=1e-5)  # the actions reproduce the person's poses
    np.testing.assert_allclose(demo["action"], [[0, 0, -1]] * 3, atol=1e-5)
    assert demo["source"]["kind"] == "person" and demo["source"]["file"] == "press.csv"
    assert demo["points"].shape == (4, 128, 3) and demo["particles"].shape == (4, 300, 3)
    assert demo["contact"].any() and demo["reward"].sum() > 0  # it moved the dough towards its own final state
    # the recorded poses written out again (JSON this time) record the same demonstration
    again = tmp_path / "again.json"
    rows = [{"position": p[:3].tolist(), "rotation": p[3:7].tolist()} for p in demo["tool_pose"].astype(float)]
    again.write_text(json.dumps({"tool": "rolling-pin", "poses": rows}))
    res = run_cli("demos", "record", "--task", "rolling", "--poses", again, "-o", tmp_path / "b.h5", *SETS)
    assert res.exit_code == 0, res.output
    (other,) = read_demos(tmp_path / "b.h5", "rolling", recipe.sim)
    np.testing.assert_allclose(other["action"], demo["action"], atol=1e-4)
    np.testing.assert_allclose(other["particles"][-1], demo["particles"][-1], atol=1e-4)
    # the same file again is kept once; a CSV of the recorded poses reads back as they are
    res = run_cli("demos", "record", "--task", "rolling", "--poses", again, "-o", tmp_path / "b.h5", *SETS)
    assert res.exit_code == 0 and len(read_demos(tmp_path / "b.h5", "rolling", recipe.sim)) == 1
    from softgpt_cli.demos.record import read_pose_file
    back = read_pose_file(write_pose_file(tmp_path / "c.csv", "rolling-pin", demo["tool_pose"]), "rolling-pin", 3)
    np.testing.assert_allclose(back, demo["tool_pose"], atol=1e-6)
    # the dataset commands read a demos file like the others
    info = run_cli("dataset", "info", path, "--json")
    assert info.exit_code == 0 and json.loads(info.output)["kind"] == "demos"
    assert json.loads(info.output)["episodes"] == 1
    assert run_cli("dataset", "validate", path).exit_code == 0
    res = run_cli("dataset", "show", path, "-o", tmp_path / "demo.gif")
    assert res.exit_code == 0 and (tmp_path / "demo.gif").stat().st_size > 0, res.output


def test_bad_pose_files_and_demos_files_are_one_line_and_exit_2(recorded, tmp_path):
    from softgpt_cli.demos.record import write_pose_file
    path, poses, recipe = recorded
    record = lambda f, *more: run_cli("demos", "record", "--task", "rolling", "--poses", f,  # noqa: E731
                                      "-o", tmp_path / "x.h5", *SETS, *more)
    bad = poses.copy()
    bad[2, 1] = np.nan
    cases = {
        "not a finite number": bad,
        "outside the rolling-pin's workspace": np.concatenate([poses[:2], poses[2:3] + [0, 0, 0.6, 0, 0, 0, 0]]),
        "at most sim.horizon": np.concatenate([poses, poses[-1:]]),
        "cannot reach this pose": np.concatenate([poses[:2], poses[2:3] + [0.04, 0, 0, 0, 0, 0, 0]]),
    }
    for want, p in cases.items():
        f = tmp_path / "p.csv"
        write_pose_file(f, "rolling-pin", p)
        if want == "not a finite number":
            f.write_text(f.read_text().replace("nan", "NaN"))
        one_error(record(f), want)
    write_pose_file(tmp_path / "knife.csv", "knife", poses)
    one_error(record(tmp_path / "knife.csv"), "is for the knife, not the rolling-pin")
    (tmp_path / "empty.csv").write_text("")
    one_error(record(tmp_path / "empty.csv"), "holds no poses")
    (tmp_path / "junk.json").write_text("{not json")
    one_error(record(tmp_path / "junk.json"), "is not a pose file")
    one_error(record(tmp_path / "missing.csv"), "does not exist")
    assert not (tmp_path / "x.h5").exists() and not list(tmp_path.glob("x.h5*"))  # nothing left behind
    # a demos file of other physics, or of another task, is refused by finetune before anything runs
    out = tmp_path / "p.pt"
    one_error(run_cli("finetune", "--task", "rolling", "--demos", path, "-o", out, *SETS, "--set", "sim.E=4000"),
              "other sim settings")
    one_error(run_cli("finetune", "--task", "rolling", "--demos", tmp_path / "none.h5", "-o", out, *SETS),
              "does not exist")
    one_error(run_cli("finetune", "--task", "rolling", "--episodes", "0", "-o", out, *SETS), "with --demos")
    assert not out.exists()


def test_the_scripted_demonstrator_resumes_and_its_seeds_are_its_own(tmp_path):
    from softgpt_cli import seeds
    from softgpt_cli.config import load_recipe
    from softgpt_cli.demos.record import read_demos
    sets = ["--set", "sim.n_particles=300", "--set", "sim.lqt_points=2", "--set", "sim.surface_points=128"]
    out = tmp_path / "made.h5"
    assert run_cli("demos", "make", "--task", "cutting", "-n", "1", "-o", out, *sets).exit_code == 0
    res = run_cli("demos", "make", "--task", "cutting", "-n", "2", "-o", out, *sets)  # adds the second only
    assert res.exit_code == 0, res.output
    recipe = load_recipe(None, [s for s in sets if s != "--set"])
    demos = read_demos(out, "cutting", recipe.sim)
    assert [d["source"]["kind"] for d in demos] == ["program", "program"]
    assert [seeds.parts_of(d["seed"]) for d in demos] == [("demo", {"index": 0, "seed": 0}),
                                                        ("demo", {"index": 1, "seed": 0})]
    assert demos[0]["source"]["params"] != demos[1]["source"]["params"]
    one_error(run_cli("demos", "make", "--task", "cutting", "-n", "0", "-o", out, *sets), "at least 1")
    one_error(run_cli("finetune", "--task", "rolling", "--demos", out, "-o", tmp_path / "p.pt", *SETS),
              "not 'rolling'")


def test_behaviour_cloning_on_one_demonstration_reproduces_its_final_shape(recorded, finetune_models, tmp_path,
                                                                           monkeypatch):
    """``finetune --demos --episodes 0``: the cloned policy alone, run on the demonstration's own goal,
    ends at its final shape (normalized incremental IoU >= 0.9)."""
    from softgpt_cli.demos.record import demo_goal, read_demos
    from softgpt_cli.finetune.policy import load_policy
    from softgpt_cli.sim.goals import GoalEnv, read_bank
    path, _, recipe = recorded
    model, skel, targets = finetune_models
    monkeypatch.setenv("SOFTGPT_GOALS", str(targets))
    out = tmp_path / "bc.pt"
    res = run_cli("finetune", "--task", "rolling", "--variant", "sac", "--model", model, "--skeleton-model", skel,
                  "--demos", path, "--episodes", "0", "-o", out, *SETS,)
    assert res.exit_code == 0, res.output
    policy = load_policy(out)
    (demo,) = read_demos(path, "rolling", recipe.sim)
    goal = demo_goal(demo, recipe.sim)
    env = GoalEnv("rolling", recipe.sim, read_bank(targets / "rolling.h5", "rolling"))
    obs, info = env.reset(seed=0, options={"goal": goal})
    policy.set_goal(goal)
    acts = []
    for t in range(recipe.sim.horizon):
        acts.append(policy.act(obs, t))
        obs, _, _, _, info = env.step(acts[-1])
    obs, first = env.reset(seed=0, options={"goal": goal})
    for a in demo["action"]:
        obs, _, _, _, mine = env.step(a)
    env.close()
    assert mine["norm_inc_iou"] > 0.99  # the demonstration's own actions reach its own goal
    assert info["norm_inc_iou"] >= 0.9, (info, acts)


def test_a_demos_study_runs_in_parts_and_reports_them(tmp_path):
    """``softgpt run`` with run.demos (issue #37 item 4): per task and seed the scripted demonstrator's
    first K demonstrations, a part per variant and K (bc: cloning alone), kept in run.parts and
    reported beside the references; "bc" without run.demos is refused in one line."""
    from tests.helpers import read_log
    parts = tmp_path / "study" / "parts"
    recipe = Path(__file__).parent / "data" / "tiny.toml"
    sets = ["--set", "run.tasks=rolling", "--set", "run.variants=bc,sac", "--set", "run.demos=1",
            "--set", "run.data=false", "--set", "run.world_model=shipped", "--set", f"run.parts={parts}",
            "--set", "finetune.episodes=1", "--set", "finetune.bc_steps=20", "--quiet"]
    res = run_cli("run", recipe, "-o", tmp_path / "run", *sets)
    assert res.exit_code == 0, res.output
    for part in ("bc+1demos", "sac+1demos", "references"):
        assert (parts / "rolling" / part / "seed0" / "part.json").is_file(), part
    assert len(read_log(parts / "rolling" / "sac+1demos" / "seed0" / "policy.log.jsonl")) == 1
    from softgpt_cli.demos.record import read_demos
    from softgpt_cli.config import load_recipe
    made = read_demos(tmp_path / "run" / "demos" / "rolling" / "seed0_1.h5", "rolling", load_recipe(recipe).sim)
    assert [d["source"]["kind"] for d in made] == ["program"]
    report = (tmp_path / "study" / "report.md").read_text()
    bc = json.loads((parts / "rolling" / "bc+1demos" / "seed0" / "evaluation.json").read_text())
    score = bc["results"]["policy"]["mean"]["norm_inc_iou"]
    assert f"| rolling | 1 | BC alone | 1 | {score:.3f} (" in report
    assert "| rolling | 1 | SAC + demos | 1 |" in report and "| rolling | - | oracle (reference) |" in report
    assert "1 demonstration, BC alone: at least 0.8 of the oracle on" in report
    res = run_cli("run", recipe, "-o", tmp_path / "again", *sets, "--report")  # from the parts alone
    assert res.exit_code == 0, res.output
    one_error(run_cli("run", recipe, "-o", tmp_path / "no", "--set", "run.variants=bc,sac"), "needs run.demos")
    assert not (tmp_path / "no").exists()
