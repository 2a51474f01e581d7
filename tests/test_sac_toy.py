"""SAC leaves its initial entropy within a quick run's update budget (issue #16, item 3).

A small deterministic task in plain numpy: a point moves by a quarter of the action
per step for T = 8 steps towards a fixed goal; the reward is the decrease of its
distance to the goal (telescoping, like the simulator's). With finetune's temperature
and target entropy and a quick run's budget of real steps, the deterministic policy's
return must move well above uniform random actions.
"""
from __future__ import annotations

import numpy as np
import pytest

from softgpt_cli.rl.sac import SAC
from softgpt_cli.finetune.config import FinetuneConfig

T, A = 8, 3
GOAL = 0.25 * T * np.array([-0.8, 0.5, -0.6])  # reachable by the constant action (-0.8, 0.5, -0.6)


def obs_of(x, t):
    return np.concatenate([x, [t / T]]).astype(np.float32)


def episode(act) -> tuple[float, list]:
    x, ret, steps = np.zeros(A), 0.0, []
    for t in range(T):
        o = obs_of(x, t)
        a = np.clip(act(o), -1, 1)
        x2 = x + 0.25 * a
        r = float(np.linalg.norm(x - GOAL) - np.linalg.norm(x2 - GOAL))
        steps.append((o, a, r, obs_of(x2, t + 1), float(t + 1 == T)))
        x, ret = x2, ret + r
    return ret, steps


def train(episodes: int, cfg: FinetuneConfig, seed: int = 0) -> SAC:
    agent = SAC(A + 1, A, cfg.hidden, cfg.lr, cfg.gamma, cfg.tau, 10_000, seed=seed,
                alpha0=cfg.alpha0, target_entropy=cfg.target_entropy * A)
    for _ in range(episodes):
        learning = agent.global_step >= cfg.learning_starts
        _, steps = episode(agent.act if learning else (lambda o: agent.random_action()))
        for s in steps:
            agent.buffer.add(*s)
            agent.global_step += 1
            if agent.global_step >= cfg.learning_starts:
                for _ in range(cfg.plain_updates_per_step):
                    agent.update(cfg.batch_size)
    return agent


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_sac_beats_random_on_a_toy_task_within_a_quick_budget():
    rng = np.random.default_rng(0)
    random_ret = np.mean([episode(lambda o: rng.uniform(-1, 1, A))[0] for _ in range(200)])
    best = float(np.linalg.norm(GOAL))
    cfg = FinetuneConfig(hidden=64)
    agent = train(12, cfg)  # recipes/quick.toml's finetune.episodes
    ret, _ = episode(lambda o: agent.act(o, deterministic=True))
    assert ret > random_ret + 0.6 * (best - random_ret), (ret, random_ret, best)
