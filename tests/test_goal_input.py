"""Issue #35: the goal inputs, the goal reader, hindsight relabelling and the in-class ceiling."""
from __future__ import annotations

import numpy as np
import pytest

from softgpt_cli.sim.config import SimConfig

SIM = SimConfig(n_particles=300, lqt_points=2, surface_points=64, horizon=8)


def _ball(centre, n=300, r=0.08, seed=0):
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(n, 3))
    p = p / np.linalg.norm(p, axis=1, keepdims=True) * r * rng.random((n, 1)) ** (1 / 3)
    return (p + centre).astype(np.float32)


def test_moments_see_where_the_mass_went_to_a_fraction_of_a_cell():
    from softgpt_cli.finetune.goal_input import goal_features
    start = _ball([0.5, 0.1, 0.5])
    for dx in (0.004, 0.01, 0.02):  # an eighth of a 32-grid cell and more
        moved = start + np.array([dx, 0, 0], np.float32)
        f = goal_features("moments", moved, start, 32, 8)
        assert f.shape == (37,)
        # the goal's centroid relative to the start's (the last 9 numbers are centroid, then covariance)
        np.testing.assert_allclose(f[-9:-6], [dx, 0, 0], atol=1e-5)
    assert np.abs(goal_features("moments", start, start, 32, 8)).max() < 1e-6  # a goal equal to the start


def test_grid_inputs_are_pooled_differences_on_the_metric_grid():
    from softgpt_cli.finetune.goal_input import feature_dim, goal_features
    start = _ball([0.5, 0.1, 0.5])
    flat = start.copy()
    flat[:, 1] = start[:, 1] * 0.5  # pressed to half its height
    h = goal_features("height-diff", flat, start, 32, 8)
    assert h.shape == (feature_dim("height-diff", 8, 0),) == (64,)
    assert h.min() < -0.02 and h.max() <= 1e-6  # lower everywhere it changed, never higher
    v = goal_features("views-diff", flat, start, 32, 8)
    assert v.shape == (192,) and abs(v.sum()) < 1e-3  # mass moves, none appears
    with pytest.raises(Exception, match="must divide"):
        goal_features("height", start, start, 32, 5)


def test_the_reader_recovers_parameters_it_can_see_and_loads_as_data():
    from softgpt_cli.finetune.reader import Probe, fit_reader, r2
    rng = np.random.default_rng(0)
    Y = rng.uniform(-1, 1, (80, 2))
    X = np.concatenate([np.tanh(Y @ rng.normal(size=(2, 6))), rng.normal(size=(80, 4)) * 0.01], 1)
    probe, found = fit_reader(X[:60], Y[:60], seed=0)
    assert set(found) == {"linear", "kernel"} and probe.kind in found
    assert r2(Y[60:], probe.predict(X[60:])).min() > 0.9  # a smooth read-out of what it sees
    again = Probe.from_state({k: (np.asarray(v) if isinstance(v, np.ndarray) else v)
                              for k, v in probe.state_dict().items()})
    np.testing.assert_array_equal(again.predict(X[60:]), probe.predict(X[60:]))
    noise = rng.normal(size=(60, 6))  # a goal input that shows nothing of the goal reads nothing
    blind, _ = fit_reader(noise, Y[:60], seed=0)
    assert r2(Y[60:], blind.predict(rng.normal(size=(20, 6)))).max() < 0.3


def test_relabelled_rewards_are_what_the_env_gives_for_that_goal():
    """Hindsight rows: the reward of step t against the state the episode reached at step k equals
    the reward an env with that state as its goal gives for the same step (same seed, same actions)."""
    from softgpt_cli.finetune.relabel import Relabeller, env_target
    from softgpt_cli.sim.engine import init_taichi
    from softgpt_cli.sim.env import DoughEnv
    from softgpt_cli.sim.metrics import Target

    init_taichi("cpu", True, 1)
    env = DoughEnv("rolling-pin", "ball", SIM)
    rng = np.random.default_rng(3)
    actions = [rng.uniform(-1, 1, 3).astype(np.float32) * np.array([0.3, 0.3, 1.0], np.float32) - [0, 0, 0.5]
               for _ in range(4)]
    first = Target.from_particles(_ball([0.5, 0.08, 0.5], 300, 0.1), SIM.grid)
    obs, _ = env.reset(seed=11, options={"target": first})
    particles, steps = [env.particles()], []
    for t, a in enumerate(actions):
        obs, r, *_ = env.step(a)
        particles.append(env.particles())
        o = np.zeros(2 + 3 + 1, np.float32)
        steps.append((o, a, r, o.copy(), 0.0, None, None, t))
    gi = lambda goal, start: np.full(3, float(goal.sum()), np.float32)  # noqa: E731: names the state, as any goal input
    relabeller = Relabeller(gi, 2, 3, SIM)
    copies = relabeller.rows(steps, particles, env_target(first.particles, SIM),
                             np.random.default_rng(0), 3)
    assert len(copies) == 3 and all(len(c) == len(steps) for c in copies)
    checked = set()
    for rows in copies:
        for (o, a, r, o2, *_), t in zip(rows, range(len(steps))):
            k = [j for j in range(t + 1, len(particles)) if o[2] == np.float32(particles[j].sum())]
            assert k, "the new goal is a state the episode reached after step t"
            env.reset(seed=11, options={"target": Target.from_particles(particles[k[0]], SIM.grid)})
            for a_ in actions[:t]:
                env.step(a_)
            _, want, *_ = env.step(actions[t])
            assert r == pytest.approx(want, rel=1e-5, abs=1e-7)
            checked.add((t, k[0]))
    assert len(checked) >= 4


def test_the_ceiling_is_the_program_a_residual_policy_can_reach():
    from softgpt_cli.finetune.prior import ActionPrior
    from softgpt_cli.sim.programs import draw_params, scripted_actions
    sim = SimConfig()
    rng = np.random.default_rng(0)
    for task in ("rolling", "cutting", "gathering", "shaping"):
        prior = ActionPrior(task, sim, 0.25)
        default = np.array(scripted_actions(task, sim))
        policy, env = prior.project(default)  # the default program needs no residual
        assert np.abs(policy).max() == 0 and np.allclose(env[:len(default)], default)
        program = np.array(scripted_actions(task, sim, draw_params(task, rng)))
        policy, env = prior.project(program)
        assert np.abs(policy).max() <= 1
        np.testing.assert_allclose(env, [prior.env_action(t, a) for t, a in enumerate(policy)])
        # no residual limit (s = 0): the program itself
        assert np.allclose(ActionPrior(task, sim, 0.0).project(program)[1][:len(program)], program)
    # what one step cannot reach is carried on to the next
    prior = ActionPrior("cutting", sim, 0.25)
    big = np.array(scripted_actions("cutting", sim, {"x": 0.6, "z": 0.0, "depth": 1.0}))
    _, env = prior.project(big)
    assert env[0, 0] == pytest.approx(0.25) and env[1, 0] == pytest.approx(0.25) and env[2, 0] == pytest.approx(0.1)


def test_the_reader_prior_is_the_goal_program_its_goal_input_reads():
    """finetune.prior = reader: g (the parameters scaled to [-1, 1]) gives the goal's own program under the
    residual, in numpy (the env) and torch (thinking) alike; the ceiling on it needs no residual at all."""
    import torch
    from softgpt_cli.finetune.prior import ActionPrior
    from softgpt_cli.sim.programs import PARAM_RANGES, draw_params, scripted_actions
    sim = SimConfig()
    rng = np.random.default_rng(1)
    for task in ("rolling", "cutting", "gathering", "shaping"):
        prior = ActionPrior(task, sim, 0.25, "reader")
        params = draw_params(task, rng)
        g = np.array([2 * (params[k] - lo) / (hi - lo) - 1 for k, (lo, hi) in PARAM_RANGES[task].items()], np.float32)
        program = np.array(scripted_actions(task, sim, params))
        np.testing.assert_allclose(prior.table_for(g)[:len(program)], program, atol=1e-6)
        a = rng.uniform(-1, 1, (8, program.shape[1])).astype(np.float32)
        time = torch.arange(8, dtype=torch.float32)[:, None] / 8
        got = prior.env_action_t(time, torch.as_tensor(a), torch.as_tensor(np.stack([g] * 8))).numpy()
        np.testing.assert_allclose(got, [prior.env_action(t, a[t], g) for t in range(8)], atol=1e-6)
        assert np.abs(prior.project(program, g)[0]).max() < 1e-5  # the read program is the goal's: a = 0
    with pytest.raises(Exception, match="goal_input = 'reader'"):
        from softgpt_cli.config import load_recipe
        load_recipe(None, ["finetune.goal_input=embedding"])  # the default prior reads the goal reader


@pytest.mark.parametrize("levels", ["x", "0.05,-1", "0", ""])
def test_goal_probe_refuses_bad_noise_levels_in_one_line(levels):
    """benchmarks/goal_probe.py --sensitivity takes shares of each parameter's range, in (0, 1]; anything
    else is refused with exit 2 before any model or bank is read."""
    import subprocess
    import sys
    from pathlib import Path
    script = Path(__file__).parent.parent / "benchmarks" / "goal_probe.py"
    res = subprocess.run([sys.executable, str(script), "--sensitivity", levels], capture_output=True, text=True)
    assert res.returncode == 2 and "noise levels in (0, 1]" in res.stderr, res.stderr
