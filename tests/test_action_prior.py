"""finetune.prior = "actions": a closed-loop prior that reads the next action from E(g) against the state now."""
from __future__ import annotations

import json

import numpy as np
import pytest

from tests.helpers import finetune_inputs, run_cli, set_options

SIM = ("sim.n_particles=300", "sim.horizon=8", "sim.lqt_points=2", "sim.surface_points=128")
SETS = (*SIM, "goals.train=3", "goals.test=2",
        "finetune.hidden=32", "finetune.batch_size=16", "finetune.update_every=4",
        "finetune.updates_per_interval=2", "finetune.softgpt_every=4", "finetune.softgpt_updates=2",
        "finetune.think_horizon=2", "finetune.goal_input=embedding", "finetune.prior=actions",
        "finetune.residual=0.3", "finetune.residual_init=zero", "finetune.round_episodes=2")


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """Tiny untrained models, and a bank of goals made by actions at the same sim settings."""
    d = tmp_path_factory.mktemp("action-prior")
    model, skel, _ = finetune_inputs(d, SETS)
    res = run_cli("make-goals", "--task", "cutting", "--source", "perturbed", "-o", d / "goals", "--quiet",
                  *set_options(SETS))
    assert res.exit_code == 0, res.output
    return model, skel, d / "goals" / "cutting.h5"


JOINED = (*SETS, "goals.train=10", "finetune.action_input=program+embedding")  # the goal reader needs 10


@pytest.fixture(scope="module")
def joined_inputs(inputs, tmp_path_factory):
    """The tiny models, and a bank with enough training goals for the joined reader's goal reader."""
    d = tmp_path_factory.mktemp("joined")
    res = run_cli("make-goals", "--task", "cutting", "--source", "perturbed", "-o", d / "goals", "--quiet",
                  *set_options(JOINED))
    assert res.exit_code == 0, res.output
    return inputs[0], inputs[1], d / "goals" / "cutting.h5"


def _finetune(inputs, out, *extra):
    model, skel, bank = inputs
    return run_cli("finetune", "--task", "cutting", "--model", model, "--skeleton-model", skel, "--goals", bank,
                   "-o", out, "--quiet", *set_options(SETS), *extra)


def test_the_action_reader_is_fitted_on_the_goals_paths_kept_and_acts_as_the_policy_before_updates(inputs,
                                                                                                tmp_path):
    import torch

    from softgpt_cli.finetune.policy import load_policy
    out = tmp_path / "policy.pt"
    res = _finetune(inputs, out, "--variant", "sac", "--episodes", "2", "--set", "finetune.learning_starts=100")
    assert res.exit_code == 0, res.output
    ck = torch.load(out, weights_only=True)
    fit = ck["action_reader"]["fit"]
    assert fit["goals"] == 3 and fit["rows"] == 3 * 8  # every step of every training goal's own path
    policy = load_policy(out)
    assert policy.prior.closed_loop and policy.prior.reader is not None
    res = run_cli("evaluate", "--task", "cutting", "--policy", out, "--episodes", "2", "-o", tmp_path / "eval",
                  "--quiet", *set_options(SETS))
    assert res.exit_code == 0, res.output
    results = json.loads((tmp_path / "eval" / "cutting.json").read_text())["results"]
    assert {"policy", "prior", "oracle", "default", "random"} <= set(results)
    # no update yet and a zero-initialised residual: the policy is its prior, the reader alone, step by step
    assert results["policy"]["per_episode"] == results["prior"]["per_episode"]
    assert results["oracle"]["mean"]["norm_inc_iou"] > 0.999


def test_thinking_reads_the_prior_on_imagined_latents(inputs, tmp_path):
    """The full variant's rollouts map each imagined action through R(x) of the imagined state: it trains."""
    from tests.helpers import read_log
    out = tmp_path / "full.pt"
    res = _finetune(inputs, out, "--variant", "full", "--episodes", "4", "--set", "finetune.learning_starts=8")
    assert res.exit_code == 0, res.output
    rows = read_log(out.with_suffix(".log.jsonl"))
    assert len(rows) == 4 and rows[-1]["imagined_steps"] > 0
    assert all(np.isfinite(r["return"]) for r in rows)


def test_the_actions_prior_needs_the_goal_embedding(inputs, tmp_path):
    res = _finetune(inputs, tmp_path / "p.pt", "--set", "finetune.goal_input=moments")
    assert res.exit_code == 2 and "finetune.prior = 'actions'" in res.output


def test_references_of_a_closed_loop_recipe_include_the_read_program(joined_inputs, tmp_path):
    """Beside a closed-loop prior, the open-loop program the goal reader reads is a reference ("program")."""
    from softgpt_cli.config import load_recipe
    from softgpt_cli.evaluate.run import evaluate
    recipe = load_recipe(None, (*SETS, "goals.train=10", "evaluate.episodes=2"))
    evaluate("cutting", None, tmp_path / "eval", recipe, 0, "cpu", references=True,
             goals=joined_inputs[2])
    results = json.loads((tmp_path / "eval" / "cutting.json").read_text())["results"]
    assert {"program", "oracle", "default", "random", "ceiling"} == set(results)
    assert results["program"]["per_episode"] != results["default"]["per_episode"]  # it reads each goal


def test_a_relabelled_row_keeps_the_env_action_under_the_new_goals_base():
    """Hindsight relabelling under a closed-loop prior: the stored action is re-expressed on the new goal's
    base R(x), so the env action of every kept row is the one the env took; the unreachable are left out."""
    from softgpt_cli.finetune.prior import ActionPrior
    from softgpt_cli.finetune.relabel import Relabeller
    from softgpt_cli.config import load_recipe

    sim = load_recipe(None, SIM).sim
    prior = ActionPrior("cutting", sim, 0.3, "actions")
    W = np.random.default_rng(0).normal(size=(4, prior.table.shape[1])).astype(np.float32)
    prior.reader = lambda eps, goal, pose, t: np.tanh(np.asarray(goal, np.float32)[:4] @ W)  # a goal-dependent base
    F, G, D = 5, 4, 3
    rl = Relabeller(None, F, G, sim, prior)
    rng = np.random.default_rng(1)
    kept = dropped = 0
    for t in range(50):
        o = np.concatenate([rng.normal(size=F + G + D), [0.5]]).astype(np.float32)
        a = rng.uniform(-1, 1, prior.table.shape[1]).astype(np.float32)
        g = rng.normal(size=G).astype(np.float32)
        a2 = rl._action(o, a, g, 3)
        if a2 is None:
            dropped += 1
            continue
        kept += 1
        eps, pose = o[:F], o[F + G:-1]
        assert np.allclose(prior.env_action(3, a2, g, eps, pose), prior.env_action(3, a, o[F:F + G], eps, pose),
                           atol=1e-5)
    assert kept > 0 and dropped > 0


def test_a_demonstration_under_the_closed_loop_prior_is_stored_on_its_own_goals_base():
    """``finetune --demos`` with finetune.prior = "actions": each demonstration step's stored residual is its env
    action against R(x_t) for the demonstration's own goal and state, so the env takes the demonstration's
    action wherever the residual's range reaches it; the other steps are counted as out of reach."""
    from types import SimpleNamespace

    from softgpt_cli.config import load_recipe
    from softgpt_cli.finetune.demos import demo_rows
    from softgpt_cli.finetune.prior import ActionPrior

    sim = load_recipe(None, SIM).sim
    prior = ActionPrior("cutting", sim, 0.3, "actions")
    A, F, D, T = prior.table.shape[1], 5, 3, sim.horizon
    W = np.random.default_rng(0).normal(size=(F, A)).astype(np.float32)
    prior.reader = lambda eps, goal, pose, t: np.tanh(np.asarray(eps, np.float32) @ W + goal[0])  # state-dependent
    rng = np.random.default_rng(2)
    points = [rng.normal(size=(4, 3)) for _ in range(T + 1)]
    eps = [rng.normal(size=F).astype(np.float32) for _ in range(T + 1)]  # each cloud's latent, as perceived
    goal = np.array([0.2, -0.1], np.float32)
    pose = rng.normal(size=(T + 1, D)).astype(np.float32)
    base = np.stack([prior.reader(eps[t], goal, pose[t], t) for t in range(T)])
    action = np.clip(base + rng.uniform(-0.25, 0.25, (T, A)), -1, 1)  # within the residual's reach ...
    action[-2:] = rng.uniform(-1, 1, (2, A))  # ... but for the last two steps
    demo = {"particles": [rng.normal(size=(10, 3)) for _ in range(T + 1)], "points": points, "tool_pose": pose,
            "action": action.astype(np.float32), "reward": np.zeros(T, np.float32), "contact": np.zeros(T, bool)}
    tuner = SimpleNamespace(recipe=SimpleNamespace(sim=sim), prior=prior, goal_input=lambda g, s: goal,
                            perceive=lambda p: {"eps": eps[next(i for i, q in enumerate(points) if q is p)],
                                                "link": None})
    (rows,), graphs, gap = demo_rows([demo], tuner, "demos.h5")
    assert len(rows) == T and graphs == [] and gap["demo_steps"] == T
    reached = 0
    for t, (o, a, *_rest) in enumerate(rows):
        assert np.array_equal(o[:F], eps[t]) and np.array_equal(o[F:F + 2], goal)
        env = prior.env_action(t, a, o[F:F + 2], o[:F], o[F + 2:-1])
        reached += bool(np.allclose(env, action[t], atol=1e-4))
    assert reached == T - gap["demo_steps_out_of_reach"] == T - 2


def test_finetune_clones_demonstrations_of_goals_made_by_actions_under_the_closed_loop_prior(inputs, tmp_path):
    """``demos make --source perturbed`` then ``finetune --demos --episodes 0``: the cloned policy, on the actions
    prior, is written with what cloning gave."""
    import torch
    demos = tmp_path / "demos.h5"
    res = run_cli("demos", "make", "--task", "cutting", "-n", "2", "--source", "perturbed", "-o", demos, "--quiet",
                  *set_options(SETS))
    assert res.exit_code == 0, res.output
    out = tmp_path / "bc.pt"
    res = _finetune(inputs, out, "--variant", "sac", "--episodes", "0", "--demos", demos,
                    "--set", "finetune.bc_steps=50")
    assert res.exit_code == 0, res.output
    record = torch.load(out, weights_only=True)["demos"]
    assert record["demo_steps"] == 2 * 8 and np.isfinite(record["bc/mse"])


def test_the_joined_readers_numpy_and_torch_features_agree_and_carry_the_read_program_at_each_step():
    """action_input = "program+embedding": x_t holds the read program's step t for the goal input's tail
    q in [-1, 1], in numpy and in torch (thinking's batches) alike; the reader's record loads as data."""
    import torch

    from softgpt_cli.config import load_recipe
    from softgpt_cli.finetune.action_reader import ActionReader, features, program_record, read_step
    from softgpt_cli.finetune.prior import ActionPrior
    from softgpt_cli.finetune.reader import Probe

    sim = load_recipe(None, SIM).sim
    program = program_record("cutting", sim)
    reader_prior = ActionPrior("cutting", sim, 0.1, "reader")  # the open-loop reader prior's own table
    P, T, K, h, D = len(program["keys"]), sim.horizon, 3, 4, 7
    rng = np.random.default_rng(0)
    q = rng.uniform(-1, 1, P)
    for t in range(T):  # the same program as the reader prior's table for these parameters
        assert np.allclose(read_step(program, q, t), reader_prior.table_for(q.astype(np.float32))[t], atol=1e-5)
    n = 40
    eps = rng.normal(size=(n, K * h))
    goal = np.concatenate([rng.normal(size=(n, K * h)), rng.uniform(-1, 1, (n, P))], 1)
    pose, steps = rng.normal(size=(n, D)), rng.integers(0, T, n)
    X = np.stack([features(eps[i], goal[i], pose[i], steps[i], T, K, program) for i in range(n)])
    A = len(program["base"][0])
    assert X.shape[1] == 2 * h + A + T + D
    assert np.allclose(X[:, 2 * h:2 * h + A], [read_step(program, goal[i, K * h:], steps[i]) for i in range(n)])
    for kind in ("linear", "kernel"):
        probe = Probe(kind, X, rng.uniform(-0.5, 0.5, (n, A)), alpha=0.1)
        reader = ActionReader.from_record(ActionReader(probe, T, K, {}, program).record())
        got = reader.torch(*(torch.as_tensor(x, dtype=torch.float32) for x in (eps, goal, pose)),
                           torch.as_tensor(steps[:, None] / T, dtype=torch.float32)).numpy()
        want = np.stack([reader(eps[i], goal[i], pose[i], steps[i]) for i in range(n)])
        assert np.allclose(got, want, atol=1e-4)


def test_a_policy_on_the_joined_reader_sees_e_g_and_the_read_parameters_and_acts_as_its_prior(joined_inputs,
                                                                                                tmp_path):
    """finetune with action_input = "program+embedding": the goal input is E(g) joined with the goal reader's
    parameters (fitted on the training goals, as the reference "program" reads them), the action reader
    reads that program at every step, and before any update the policy acts exactly as that prior."""
    import torch

    from softgpt_cli.finetune.action_reader import read_step
    from softgpt_cli.finetune.policy import load_policy
    model, skel, bank = joined_inputs
    out = tmp_path / "policy.pt"
    res = run_cli("finetune", "--task", "cutting", "--model", model, "--skeleton-model", skel, "--goals", bank,
                  "-o", out, "--quiet", "--variant", "sac", "--episodes", "2", *set_options(JOINED),
                  "--set", "finetune.learning_starts=100")
    assert res.exit_code == 0, res.output
    ck = torch.load(out, weights_only=True)
    assert ck["action_reader"]["program"] is not None and ck["goal_input"]["joined"]["kind"] == "reader"
    policy = load_policy(out)
    from softgpt_cli.config import load_recipe
    from softgpt_cli.evaluate.references import reader_prior
    from softgpt_cli.sim.goals import read_bank
    recipe = load_recipe(None, JOINED)
    goals = read_bank(bank, "cutting", recipe.sim)
    read, vector = reader_prior("cutting", recipe, goals, 0)
    F = policy.perceive.latent_dim
    for g in goals.split("test"):
        v = policy.goal_vector(g)
        assert v.shape == (F + len(read.keys),)
        for t in range(recipe.sim.horizon):  # the joined reader's program is the reference "program"'s
            assert np.allclose(read_step(policy.prior.reader.program, v[F:], t), read.table_for(vector(g))[t],
                               atol=1e-5)
    res = run_cli("evaluate", "--task", "cutting", "--policy", out, "--episodes", "2", "-o", tmp_path / "eval",
                  "--quiet", *set_options(JOINED))
    assert res.exit_code == 0, res.output
    results = json.loads((tmp_path / "eval" / "cutting.json").read_text())["results"]
    assert results["policy"]["per_episode"] == results["prior"]["per_episode"]


def test_action_input_is_refused_without_the_actions_prior(inputs, tmp_path):
    res = _finetune(inputs, tmp_path / "p.pt", "--set", "finetune.action_input=program+embedding",
                    "--set", "finetune.prior=default")
    assert res.exit_code == 2 and "finetune.action_input" in res.output
    res = _finetune(inputs, tmp_path / "p.pt", "--set", "finetune.action_input=program")
    assert res.exit_code == 2 and "'embedding' or 'program+embedding'" in res.output
    res = _finetune(inputs, tmp_path / "p.pt", "--set", "finetune.action_input=program+embedding")  # 3 goals
    assert res.exit_code == 2 and "at least 10" in res.output and not (tmp_path / "p.pt").exists()


def test_full_thinks_through_the_joined_reader(joined_inputs, tmp_path):
    """cpu-study-4's policy at test size: variant full on the joined reader (prior_weight 4) imagines steps,
    whose actions are the joined prior's in torch plus the residual, and logs what thinking measured."""
    model, skel, bank = joined_inputs
    res = run_cli("finetune", "--task", "cutting", "--model", model, "--skeleton-model", skel, "--goals", bank,
                  "-o", tmp_path / "full.pt", "--quiet", "--variant", "full", "--episodes", "3",
                  *set_options(JOINED), "--set", "finetune.prior_weight=4", "--set", "finetune.learning_starts=8",
                  "--set", "finetune.softgpt_every=1")
    assert res.exit_code == 0, res.output
    rows = [json.loads(line) for line in (tmp_path / "full.log.jsonl").read_text().splitlines()]
    assert rows[-1]["imagined_steps"] > 0
    assert rows[-1]["think/starts"] > 0 and np.isfinite(rows[-1]["think/imagined_sum"])
