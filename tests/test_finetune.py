"""``softgpt finetune`` end to end at tiny sizes: the four variants, the log, resume, bad inputs.

Tiny SoftGPT and skeleton checkpoints are built with their modules' own save
functions (untrained: the loop does not care), and a tiny rolling
goal bank is written through the dataset module into a folder that SOFTGPT_GOALS points at.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from softgpt_cli.cli import cli
from softgpt_cli.finetune.variants import VARIANTS
from tests.helpers import FINETUNE_TINY as TINY, read_log

ROW_KEYS = {"episode", "return", "iou", "norm_inc_iou", "sdf_loss", "density_loss", "env_steps",
            "imagined_steps", "wall_time", "task", "variant", "seed"}


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_each_variant_trains_logs_and_gives_an_evaluable_policy(variant, finetune_models, tmp_path, monkeypatch):
    from softgpt_cli.config import load_recipe
    from softgpt_cli.finetune.policy import load_policy
    from softgpt_cli.finetune.run import finetune
    from softgpt_cli.sim.env import DoughEnv
    from softgpt_cli.sim.goals import make_task_env

    model, skel, targets = finetune_models
    monkeypatch.setenv("SOFTGPT_GOALS", str(targets))
    sim_steps = []
    step_pose = DoughEnv.step_pose
    monkeypatch.setattr(DoughEnv, "step_pose", lambda self, goal: sim_steps.append(1) or step_pose(self, goal))
    recipe = load_recipe(None, TINY)
    out = finetune("rolling", variant, model, skel, tmp_path / "policy.pt", recipe, seed=0, episodes=2)

    rows = read_log(tmp_path / "policy.log.jsonl")
    assert [r["episode"] for r in rows] == [0, 1]
    assert ROW_KEYS <= set(rows[0]) and all(r["variant"] == variant for r in rows)
    assert all(np.isfinite(r[k]) for r in rows for k in ("return", "iou", "norm_inc_iou", "sdf_loss"))
    # thinking consumes no simulator steps: the env stepped exactly the real steps the log reports
    assert rows[-1]["env_steps"] == len(sim_steps) == 6
    assert (rows[-1]["imagined_steps"] > 0) == VARIANTS[variant].thinking
    assert rows[-1]["updates"] > 0
    # the world model's error on the episode it has not trained on yet, beside persistence's (issue #28)
    assert all("wm/1step_frames" in r for r in rows)
    contact = [r for r in rows if r["wm/1step_frames"] > 0]
    for r in contact:
        assert r["wm/1step_model_sum"] >= 0 and r["wm/1step_persistence_sum"] >= 0
        assert r["wm/1step_frames"] <= r["steps"] and "wm/2step_frames" in r  # think_horizon 2
    # the imagined against the real H-step returns, for the variants that value imagined steps (item 4)
    for r in contact:
        assert ("think/starts" in r) == VARIANTS[variant].reward_model
        if VARIANTS[variant].reward_model:
            assert r["think/starts"] == r["steps"] - 2 + 1 and r["think/abs_gap_sum"] >= 0

    policy = load_policy(out)
    assert (policy.task, policy.variant, policy.episodes) == ("rolling", variant, 2)
    env = make_task_env("rolling", policy.sim, split="test")
    obs, _ = env.reset(seed=123)
    with pytest.raises(RuntimeError, match="set_goal"):
        policy.act(obs, 0)
    policy.set_goal(env.goal)
    a = policy.act(obs, 0)
    assert a.shape == (3,) and np.all(np.abs(a) <= 1)
    np.testing.assert_array_equal(a, policy.act(obs, 0))  # deterministic


def _cli_env(targets: Path) -> dict:
    return {**os.environ, "SOFTGPT_GOALS": str(targets)}


def test_resume_after_kill_continues_the_log_without_gaps_or_repeats(finetune_models, tmp_path):
    model, skel, targets = finetune_models
    out = tmp_path / "policy.pt"
    cmd = [sys.executable, "-m", "softgpt_cli", "finetune", "--task", "rolling", "--variant", "full",
           "--model", str(model), "--skeleton-model", str(skel), "--episodes", "4", "-o", str(out), "--quiet",
           *[a for s in TINY for a in ("--set", s)]]
    log_file = tmp_path / "policy.log.jsonl"
    proc = subprocess.Popen(cmd, env=_cli_env(targets), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.time() + 600  # a loaded machine (two test workers) can take minutes to start
    while time.time() < deadline and proc.poll() is None:
        if log_file.exists() and len(read_log(log_file)) >= 1:
            break
        time.sleep(0.2)
    assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done = len(read_log(log_file))
    assert 1 <= done < 4
    res = subprocess.run(cmd, env=_cli_env(targets), capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    rows = read_log(log_file)
    assert [r["episode"] for r in rows] == list(range(4))
    steps = [r["env_steps"] for r in rows]
    assert steps == sorted(steps) and len(set(steps)) == 4  # buffer/schedule counters never go back


def test_more_episodes_continue_a_run_and_other_settings_are_refused(finetune_models, tmp_path, monkeypatch):
    from softgpt_cli.config import load_recipe
    from softgpt_cli.errors import UserError
    from softgpt_cli.finetune.run import finetune

    model, skel, targets = finetune_models
    monkeypatch.setenv("SOFTGPT_GOALS", str(targets))
    recipe, out = load_recipe(None, TINY), tmp_path / "policy.pt"
    finetune("rolling", "full", model, skel, tmp_path / "once" / "policy.pt", recipe, episodes=2)
    finetune("rolling", "full", model, skel, out, recipe, episodes=1)
    finetune("rolling", "full", model, skel, out, recipe, episodes=2)
    rows, once = read_log(tmp_path / "policy.log.jsonl"), read_log(tmp_path / "once" / "policy.log.jsonl")
    assert [r["episode"] for r in rows] == [0, 1]
    drop = lambda r: {k: v for k, v in r.items() if k != "wall_time"}  # noqa: E731
    assert [drop(r) for r in rows] == [drop(r) for r in once]  # the resumed run is the uninterrupted one
    assert np.isfinite(rows[1]["world_model/latent"])
    finetune("rolling", "full", model, skel, out, recipe, episodes=2)  # done: nothing to add
    assert [r["episode"] for r in read_log(tmp_path / "policy.log.jsonl")] == [0, 1]
    with pytest.raises(UserError, match="other settings .*seed: 0 in the file, 3 now"):
        finetune("rolling", "full", model, skel, out, recipe, seed=3, episodes=3)
    with pytest.raises(UserError, match="other settings .*variant"):
        finetune("rolling", "sr", model, skel, out, recipe, episodes=3)
    finetune("rolling", "sr", model, skel, out, recipe, episodes=1, overwrite=True)
    assert [r["variant"] for r in read_log(tmp_path / "policy.log.jsonl")] == ["sr"]


@pytest.mark.parametrize("args, message", [
    (["--task", "rolling", "--model", "nope.pt"], "does not exist"),
    (["--task", "baking", "--model", "MODEL"], "unknown task"),
    (["--task", "rolling", "--model", "MODEL", "--variant", "xl"], "unknown variant"),
    (["--task", "rolling", "--model", "MODEL", "--skeleton-model", "nope.pt"], "does not exist"),
    (["--task", "rolling", "--model", "MODEL"], "--skeleton-model"),  # none recorded beside the data
    (["--task", "rolling", "--model", "JUNK"], "SoftGPT checkpoint"),
    (["--task", "rolling", "--model", "MODEL", "--episodes", "0"], "at least 1"),
])
def test_bad_inputs_exit_2_with_one_line(args, message, finetune_models, tmp_path, monkeypatch):
    model, skel, targets = finetune_models
    monkeypatch.setenv("SOFTGPT_GOALS", str(targets))
    monkeypatch.chdir(tmp_path)
    (tmp_path / "junk.pt").write_text("not a checkpoint")
    args = [{"MODEL": str(model), "JUNK": "junk.pt"}.get(a, a) for a in args]
    res = CliRunner().invoke(cli, ["finetune", *args, "--quiet", *[a for s in TINY for a in ("--set", s)]])
    assert res.exit_code == 2, res.output
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and message in lines[0]


def test_a_residual_on_a_program_longer_than_the_episode_is_refused_in_one_line(finetune_models, tmp_path, monkeypatch):
    model, skel, targets = finetune_models
    monkeypatch.setenv("SOFTGPT_GOALS", str(targets))
    res = CliRunner().invoke(cli, ["finetune", "--task", "rolling", "--model", str(model), "--skeleton-model",
                                   str(skel), "-o", str(tmp_path / "p.pt"), "--quiet",
                                   *[a for s in (*TINY, "finetune.residual=0.5") for a in ("--set", s)]])
    assert res.exit_code == 2, res.output
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and "finetune.residual" in lines[0] and "sim.horizon" in lines[0], lines
    assert not (tmp_path / "p.pt").exists()


def test_load_policy_refuses_other_files(finetune_models):
    from softgpt_cli.errors import UserError
    from softgpt_cli.finetune.policy import load_policy

    with pytest.raises(UserError, match="not a finetune checkpoint"):
        load_policy(finetune_models[0])
    with pytest.raises(UserError, match="does not exist"):
        load_policy("missing.pt")


def test_default_skeleton_model_is_the_one_the_graph_file_records(finetune_models, tmp_path):
    from softgpt_cli import dataformat as fmt
    from softgpt_cli.errors import UserError
    from softgpt_cli.worldmodel.model import resolve_skeleton
    from softgpt_cli.worldmodel.synthetic import episode

    model, skel, _ = finetune_models
    graphs = tmp_path / "graphs.h5"
    w = fmt.DatasetWriter(graphs, "graph", "{}", 0, fmt.parent_record([skel]), {"t": 1})
    w.write_episode("rolling-pin", "ball", episode("rolling-pin", "ball", 3), {"seed": 0})
    w.finalize()
    ckpt = {"dataset_hashes": [{"path": str(graphs), "sha256": fmt.file_sha256(graphs)}]}
    assert resolve_skeleton(model, ckpt, None) == skel  # recorded among the graph file's parents
    moved = {"dataset_hashes": [{"path": str(tmp_path / "gone" / "g.h5")}]}
    (tmp_path / "g.skel.pt").write_bytes(skel.read_bytes())
    assert resolve_skeleton(tmp_path / "softgpt.pt", moved, None) == tmp_path / "g.skel.pt"  # beside the model
    with pytest.raises(UserError, match="--skeleton-model"):
        resolve_skeleton(model, {"dataset_hashes": []}, None)


def test_the_episode_end_is_terminal_for_the_critic(finetune_models, tmp_path, monkeypatch):
    """The policy sees t/T and the return stops at T: the last transition of every episode is
    stored as done (no bootstrap from a state at t = T), the others are not."""
    from softgpt_cli.config import load_recipe
    from softgpt_cli.finetune.policy import read_checkpoint
    from softgpt_cli.finetune.run import finetune

    model, skel, targets = finetune_models
    monkeypatch.setenv("SOFTGPT_GOALS", str(targets))
    recipe = load_recipe(None, TINY)
    out = finetune("rolling", "sac", model, skel, tmp_path / "policy.pt", recipe, seed=0, episodes=2)
    done = read_checkpoint(out)["agent"]["buffer"]["done"]
    T = recipe.sim.horizon
    assert len(done) == 2 * T
    np.testing.assert_array_equal(done, np.tile([0.0] * (T - 1) + [1.0], 2))


def test_a_residual_policy_acts_on_the_default_program_in_training_and_in_evaluation(finetune_models, tmp_path,
                                                                                     monkeypatch):
    """finetune.residual = s: the env gets clip(program_t + s a) while the buffer keeps the policy's
    own a, and the evaluated policy maps its action through the same program."""
    from softgpt_cli.config import load_recipe
    from softgpt_cli.finetune.agent import policy_obs
    from softgpt_cli.finetune.policy import load_policy, read_checkpoint
    from softgpt_cli.finetune.run import finetune
    from softgpt_cli.sim import programs
    from softgpt_cli.sim.env import DoughEnv
    from softgpt_cli.sim.goals import make_task_env

    model, skel, bank = finetune_models
    monkeypatch.setenv("SOFTGPT_GOALS", str(bank))
    program = [np.array([0.8, -0.6, 0.3], np.float32), np.array([-0.9, 0.0, 0.7], np.float32)]  # fits T = 3
    monkeypatch.setattr(programs, "scripted_actions", lambda task, sim, params=None: list(program))
    sent = []
    step = DoughEnv.step
    monkeypatch.setattr(DoughEnv, "step", lambda self, a: sent.append(np.array(a, np.float32)) or step(self, a))
    recipe = load_recipe(None, TINY + ("finetune.residual=0.5",))
    T = recipe.sim.horizon
    out = finetune("rolling", "sac", model, skel, tmp_path / "policy.pt", recipe, seed=0, episodes=2)
    table = np.zeros((T + 1, 3), np.float32)
    table[:len(program)] = program
    act = np.asarray(read_checkpoint(out)["agent"]["buffer"]["act"], np.float32)
    assert len(sent) == len(act) == 2 * T
    np.testing.assert_allclose(np.stack(sent), np.clip(table[np.arange(2 * T) % T] + 0.5 * act, -1, 1), atol=1e-6)

    policy = load_policy(out)
    env = make_task_env("rolling", policy.sim, split="test")
    obs, _ = env.reset(seed=5)
    policy.set_goal(env.goal)
    for t in range(T):
        own = policy.actor.act(policy_obs(policy.perceive(obs["points"])["eps"], policy.goal, obs["pose"], t, T),
                               deterministic=True)
        np.testing.assert_allclose(policy.act(obs, t), np.clip(table[t] + 0.5 * own, -1, 1), atol=1e-6)

    from softgpt_cli.evaluate.run import evaluate
    summary = evaluate("rolling", out, tmp_path / "eval", recipe, seed=0, device="cpu", episodes=1, references=False)
    assert summary["residual"] == 0.5  # the results say which prior the policy acted through

    # a policy file from before finetune.residual acted without a prior, whatever today's default
    from softgpt_cli.checkpoint import save_checkpoint
    ck = read_checkpoint(out)
    del ck["recipe"]["finetune"]["residual"]
    save_checkpoint(tmp_path / "old.pt", ck)
    old = load_policy(tmp_path / "old.pt")
    old.set_goal(env.goal)
    np.testing.assert_array_equal(old.act(obs, 0), old.actor.act(
        policy_obs(old.perceive(obs["points"])["eps"], old.goal, obs["pose"], 0, T), deterministic=True))


def _wm_row(frames, model1, pers1, model2, pers2):
    return {"wm/1step_frames": frames, "wm/1step_model_sum": model1, "wm/1step_persistence_sum": pers1,
            "wm/2step_frames": frames, "wm/2step_model_sum": model2, "wm/2step_persistence_sum": pers2}


def test_the_think_gate_looks_ahead_as_far_as_the_model_beat_persistence_on_recent_episodes():
    from softgpt_cli.finetune.run import GATE_EPISODES, gated_horizon
    assert gated_horizon([], 2) == 2  # nothing measured yet: the pre-trained model is trusted
    assert gated_horizon([_wm_row(0, 0, 0, 0, 0)], 2) == 2  # an episode without contact steps says nothing
    assert gated_horizon([_wm_row(4, 1.0, 2.0, 3.0, 4.0)], 2) == 2
    assert gated_horizon([_wm_row(4, 1.0, 2.0, 5.0, 4.0)], 2) == 1  # better at 1 step only
    assert gated_horizon([_wm_row(4, 3.0, 2.0, 5.0, 4.0)], 2) == 0  # worse at both: no thinking
    # sums over the last GATE_EPISODES: one bad episode among good ones does not close the gate,
    # and episodes before the window no longer count
    good, bad = _wm_row(4, 1.0, 2.0, 3.0, 4.0), _wm_row(4, 2.5, 2.0, 6.0, 4.0)
    assert gated_horizon([good] * 3 + [bad], 2) == 2
    assert gated_horizon([good] * 20 + [bad] * GATE_EPISODES, 2) == 0


def test_a_gated_run_logs_its_horizon_and_thinks_only_that_far(finetune_models, tmp_path, monkeypatch):
    from softgpt_cli.config import load_recipe
    from softgpt_cli.finetune.run import finetune, gated_horizon

    model, skel, targets = finetune_models
    monkeypatch.setenv("SOFTGPT_GOALS", str(targets))
    recipe = load_recipe(None, TINY + ("finetune.think_gate=true",))
    finetune("rolling", "full", model, skel, tmp_path / "policy.pt", recipe, seed=0, episodes=4)
    rows = read_log(tmp_path / "policy.log.jsonl")
    assert [r["think/horizon"] for r in rows] == [gated_horizon(rows[:i], 2) for i in range(len(rows))]
    before = 0
    for r in rows:  # an episode's updates imagine think/horizon steps per rollout, none when it is 0
        grew = r["imagined_steps"] - before
        assert (grew == 0) == (r["think/horizon"] == 0 or r["updates"] == 0), r
        before = r["imagined_steps"]
    plain = load_recipe(None, TINY)
    finetune("rolling", "full", model, skel, tmp_path / "plain.pt", plain, seed=0, episodes=1)
    assert "think/horizon" not in read_log(tmp_path / "plain.log.jsonl")[0]  # the gate is off by default


def test_a_grid_goal_input_with_hindsight_relabelling_trains_thinks_and_evaluates(finetune_models, tmp_path,
                                                                                   monkeypatch):
    """finetune.goal_input = moments (37 numbers, not E(g)) and finetune.relabel = 0.5: every real
    episode is stored once more against goals it reached itself; thinking, the reward model and the
    evaluated policy all read the same goal input."""
    from softgpt_cli.config import load_recipe
    from softgpt_cli.finetune.policy import load_policy, read_checkpoint
    from softgpt_cli.finetune.run import finetune
    from softgpt_cli.sim.goals import make_task_env

    model, skel, targets = finetune_models
    monkeypatch.setenv("SOFTGPT_GOALS", str(targets))
    recipe = load_recipe(None, TINY + ("finetune.goal_input=moments", "finetune.relabel=0.5"))
    out = finetune("rolling", "full", model, skel, tmp_path / "policy.pt", recipe, seed=0, episodes=2)
    rows = read_log(tmp_path / "policy.log.jsonl")
    assert [r["relabelled_rows"] for r in rows] == [3, 3]  # one copy of each 3-step episode
    ck = read_checkpoint(out)
    buf = ck["agent"]["buffer"]
    assert buf["size"] == 12 and ck["goal_input"]["kind"] == "moments"
    obs = np.asarray(buf["obs"])
    latent = ck["encoder"]["model_config"]["hidden"] * ck["encoder"]["model_config"]["n_object_nodes"]
    goal_part = obs[:, latent:latent + 37]
    assert np.array_equal(goal_part[0], goal_part[2])  # the real rows: the episode's own goal throughout
    assert not np.array_equal(goal_part[0], goal_part[3])  # the copy: goals the episode reached
    assert rows[-1]["imagined_steps"] > 0
    policy = load_policy(out)
    env = make_task_env("rolling", policy.sim, split="test")
    o, _ = env.reset(seed=1)
    policy.set_goal(env.goal)
    assert policy.goal.shape == (37,) and policy.act(o, 0).shape == (3,)
