"""softgpt explore: every Table 1 cell, resume after kill -9, errors."""
import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from softgpt_cli import dataformat as fmt
from softgpt_cli.explore.run import episode_seed
from softgpt_cli.world import cells

TINY = ["--set", "sim.n_particles=300", "--set", "sim.horizon=2", "--set", "sim.lqt_points=2",
        "--set", "sim.surface_points=64", "--set", "explore.learning_starts=1", "--set", "explore.batch_size=4",
        "--set", "explore.hidden=32", "--set", "explore.round_episodes=1",
        "--quiet"]  # R = 1: a kill can land between rounds


def softgpt(*args, **kw):
    return subprocess.run([sys.executable, "-m", "softgpt_cli", *args], capture_output=True, text=True, **kw)


def test_every_table1_cell_records_a_valid_file(tmp_path):
    out = tmp_path / "all.h5"
    proc = softgpt("explore", "--all", "--scale", "1e-9", "-o", str(out), *TINY,
                   "--set", "explore.keep_noncontact=true", "--envs", "1")  # 11 cells: no worker start per cell
    assert proc.returncode == 0, proc.stderr
    assert softgpt("dataset", "validate", str(out)).returncode == 0
    info = json.loads(softgpt("dataset", "info", str(out), "--json").stdout)
    got = {(c["tool"], c["shape"]) for c in info["cells"]}
    assert got == set(cells())
    for c in info["cells"]:  # --all at a tiny scale asks for one contact sample per cell
        assert c["contact"] >= 1 and c["paper"] is not None
    with fmt.open_dataset(out, "interaction") as ds:
        ref = ds.episodes("dual-flats", "random")[0]
        d = ds.read(ref)
        assert d["points"].shape[1:] == (64, 3) and d["tool_pose"].shape[1] == 8 and d["action"].shape[1] == 7
        assert not (tmp_path / "all.h5.parts").exists()


def test_kill_minus_9_then_resume_loses_and_duplicates_nothing(tmp_path):
    out = tmp_path / "d.h5"
    args = ["explore", "--tool", "knife", "--shape", "ball", "--episodes", "5", "-o", str(out), *TINY]
    proc = subprocess.Popen([sys.executable, "-m", "softgpt_cli", *args], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    parts = tmp_path / "d.h5.parts"
    deadline = time.time() + 240
    while time.time() < deadline and len(list(parts.glob("*.h5"))) < 2:
        time.sleep(0.2)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert len(list(parts.glob("*.h5"))) >= 2, "the run did not get far enough to be killed mid-way"
    assert not out.exists()
    proc = softgpt(*args)
    assert proc.returncode == 0, proc.stderr
    with fmt.open_dataset(out) as ds:
        refs = ds.episodes("knife", "ball")
        assert [r.name for r in refs] == [fmt.episode_name(i) for i in range(5)]
        seeds = [ds.episode_attrs(r)["seed"] for r in refs]
    cell = cells().index(("knife", "ball"))
    assert len(set(seeds)) == 5 and all(s >= episode_seed(0, 0, cell, 0) for s in seeds)
    # rerunning a finished output changes nothing
    before = fmt.file_sha256(out)
    assert softgpt(*args).returncode == 0
    assert fmt.file_sha256(out) == before


def test_samples_stop_exactly_and_other_settings_refused(tmp_path):
    out = tmp_path / "d.h5"
    base = ["explore", "--tool", "rolling-ball", "--shape", "cuboid", "-o", str(out), *TINY]
    assert softgpt(*base, "--samples", "3").returncode == 0
    with fmt.open_dataset(out) as ds:
        assert ds.composition()[("rolling-ball", "cuboid")]["contact"] == 3
    proc = softgpt(*base, "--samples", "3", "--set", "sim.n_particles=301")
    assert proc.returncode == 2 and "other settings" in proc.stderr and "--overwrite" in proc.stderr
    assert fmt.validate(out) == []


@pytest.mark.parametrize("args, message", [
    (["--tool", "knife", "--shape", "random"], "valid shapes for knife: ball, cuboid"),
    (["--tool", "spoon", "--shape", "ball"], "unknown tool 'spoon'"),
    (["--tool", "knife", "--shape", "ball", "--set", "sim.particles=3"], "unknown recipe key 'sim.particles'"),
    (["--tool", "knife", "--shape", "ball", "--shard", "4/2"], "--shard"),
    (["--tool", "knife", "--shape", "ball", "--episodes", "0"], "--episodes must be at least 1"),
])
def test_bad_input_is_one_line_exit_2(tmp_path, args, message):
    proc = softgpt("explore", *args, "-o", str(tmp_path / "x.h5"))
    assert proc.returncode == 2
    assert message in proc.stderr and proc.stderr.count("\n") == 1
    assert not list(tmp_path.iterdir())


def test_an_episode_ends_when_the_tool_has_left_the_dough_and_the_critic_sees_the_end(tmp_path):
    """explore.release_steps: the tool starts 0.3 above the dough, out of reach of one step, so
    every step ends without contact; release_steps = 1 ends each episode at its first step (a
    terminal transition in the replay), 0 runs the whole horizon."""
    from softgpt_cli.checkpoint import load_checkpoint
    from softgpt_cli.config import load_recipe
    from softgpt_cli.explore.run import Job, explore

    sets = [s for s in TINY[1::2] if "=" in s and "horizon" not in s]
    lengths = {}
    for release in (1, 0):
        recipe = load_recipe(None, [*sets, "sim.horizon=3", "explore.start_clearance=0.3",
                                    f"explore.release_steps={release}", "explore.learning_starts=100"])
        out = explore(tmp_path / f"r{release}.h5", [Job("knife", "ball", 0, 3)], recipe, 0, "cpu", keep_agents=True)
        with fmt.open_dataset(out) as ds:
            contact = [ds.read(r, ("contact",))["contact"] for r in ds.episodes("knife", "ball")]
        assert not any(c.any() for c in contact)
        lengths[release] = [len(c) for c in contact]
        ck = load_checkpoint(tmp_path / f"r{release}.h5.agents" / "knife__ball.pt", "agent")
        # the steps the learner has replayed, then those still to be replayed (one round of lag)
        done = np.concatenate([np.asarray(ck["agent"]["buffer"]["done"]).ravel(),
                               np.asarray([row[4] for row in ck["unlearned"]], np.float32)])
        assert len(done) == sum(lengths[release])
        if release:
            assert done.all()  # leaving the dough ends the episode for the critic too
        else:
            assert not done.any()  # the horizon is a truncation, not an end
    assert lengths == {1: [1, 1, 1], 0: [3, 3, 3]}


def test_a_run_grown_from_inside_a_round_records_what_one_uninterrupted_run_records(tmp_path):
    """Rounds of 2 (explore/run.py): 3 episodes, then grown to 5 with the kept agents, must give the
    5 episodes one run of 5 gives, with the learner overlapping the next round (one round of policy
    lag) and without. The stop falls inside round 1, so the grown run must continue that round with
    its acting copy and replay its steps only once the round is whole. The lag shows: round 1 acts
    with the untrained policy when the updates overlap, with round 0's updates when they do not."""
    from softgpt_cli.config import load_recipe
    from softgpt_cli.explore.run import Job, explore

    sets = [s for s in TINY[1::2] if "=" in s and "round_episodes" not in s]
    runs = {}
    for overlap in ("true", "false"):
        recipe = load_recipe(None, [*sets, "explore.round_episodes=2", "explore.release_steps=0",
                                    f"explore.overlap_updates={overlap}"])
        for name, sizes in (("once", (5,)), ("grown", (3, 5))):
            for n in sizes:
                out = explore(tmp_path / f"{name}-{overlap}.h5", [Job("knife", "ball", 0, n)], recipe, 0, "cpu",
                              keep_agents=True)
            with fmt.open_dataset(out) as ds:
                runs[name, overlap] = [ds.read(r, ("action", "points")) for r in ds.episodes("knife", "ball")]
        assert len(runs["once", overlap]) == len(runs["grown", overlap]) == 5
        for a, b in zip(runs["once", overlap], runs["grown", overlap]):
            assert np.array_equal(a["action"], b["action"]) and np.array_equal(a["points"], b["points"])
    lagged, fresh = runs["once", "true"], runs["once", "false"]
    assert all(np.array_equal(lagged[i]["action"], fresh[i]["action"]) for i in (0, 1))  # round 0: both untrained
    assert not np.array_equal(lagged[2]["action"][1:], fresh[2]["action"][1:])  # round 1 (its first step is random)


def test_an_error_on_the_learner_thread_reaches_the_stage_once():
    from softgpt_cli.rl.rounds import Background

    learner, done = Background(), []
    learner.start(lambda: 1 / 0)
    with pytest.raises(ZeroDivisionError):
        learner.join()
    learner.join()  # reported once
    learner.start(done.append, 1)
    learner.join()
    assert done == [1]
