"""Learning from a few demonstrations (``finetune --demos``, issue #37; MoDem's three phases).

A demos file (softgpt_cli/demos/record.py) holds each demonstration's clouds, poses, actions and
rewards against its own final state. The trainer turns them into the policy's own replay rows:

* the observation is the run's (perception of each cloud, the goal input of the demonstration's
  own final state against its start, the pose, t/T), so each demonstration is goal-conditioned on
  what it reached;
* the action is the residual the policy would take for the demonstration's env action at that step
  (finetune/prior.py: a = (action - base_t) / s, the base the program's step or, under the closed-loop
  prior, the action reader's R(x_t) for the demonstration's own goal and state); where that leaves
  [-1, 1] the policy cannot act as the demonstration did, which :func:`demo_rows` says in one line
  with how far off it is;
* the reward is the demonstration's own.

Then (``Finetuner``): behaviour cloning of the actor on those rows (``finetune.bc_steps``), the rows
pinned at the front of the replay buffer and drawn into every batch at a share that decays per real
episode (``finetune.demo_ratio`` x ``finetune.demo_decay`` ^ episode), so the critics, the reward
model and the thinking rollouts (which start from a batch's states) train on them too, and the
world model of the variants that think trains on their graphs. ``--demos`` with 0 episodes is the
cloned policy alone.
"""
from __future__ import annotations

import numpy as np
import torch

from softgpt_cli.common import log, warn


def demo_rows(demos: list[dict], tuner, where: str) -> tuple[list[list[tuple]], list[dict], dict]:
    """The replay rows (o, a, r, o2, done, link, link2, t) of each demonstration, their graph episodes
    (for the world model) and how far the policy's actions fall short of theirs."""
    from softgpt_cli.finetune.latent import graph_episode
    from softgpt_cli.finetune.agent import policy_obs
    T, prior = tuner.recipe.sim.horizon, tuner.prior
    rows, graphs, short, worst, steps = [], [], 0, 0.0, 0
    for d in demos:
        goal = np.asarray(tuner.goal_input(d["particles"][-1], d["particles"][0]), np.float32)
        frames = [tuner.perceive(p) for p in d["points"]]
        poses = list(d["tool_pose"])
        ep = []
        n = len(d["action"])
        for t in range(n):
            a_env = np.asarray(d["action"][t], np.float32)
            eps, pose = frames[t]["eps"], poses[t]
            base = prior.env_action(t, np.zeros_like(a_env), goal, eps, pose)  # the program's step, or R(x_t)
            a = a_env if prior.scale == 0 else (a_env - base) / prior.scale
            clipped = np.clip(a, -1, 1).astype(np.float32)
            off = float(np.abs(prior.env_action(t, clipped, goal, eps, pose) - a_env).max())
            short += off > 1e-4
            worst, steps = max(worst, off), steps + 1
            o = policy_obs(eps, goal, pose, t, T)
            o2 = policy_obs(frames[t + 1]["eps"], goal, poses[t + 1], t + 1, T)
            ep.append((o, clipped, float(d["reward"][t]), o2, float(t == n - 1 or t + 1 >= T),
                       frames[t]["link"], frames[t + 1]["link"], t))
        rows.append(ep)
        if d["contact"].any():
            graphs.append(graph_episode(frames, poses, list(d["contact"]), tuner.tool))
    gap = {"demo_steps": steps, "demo_steps_out_of_reach": int(short), "demo_action_gap": round(worst, 4)}
    if short:
        warn(f"{where}: the policy cannot act as the demonstrations do on {short} of {steps} steps (their actions "
             f"need a residual outside [-1, 1] on this prior, finetune.residual {prior.scale}); the nearest it can "
             f"take is up to {worst:.3f} action units off")
    return rows, graphs, gap


def clone(agent, rows: list[list[tuple]], steps: int, batch_size: int, rng: np.random.Generator) -> dict:
    """Behaviour cloning: ``steps`` Adam steps of the actor towards the demonstrations' actions (the
    squashed mean action against theirs, squared error, plus the log-likelihood of theirs so that the
    policy's spread narrows where the demonstrations agree). Returns the last losses."""
    flat = [r for ep in rows for r in ep]
    obs = torch.as_tensor(np.stack([r[0] for r in flat]), device=agent.device)
    act = torch.as_tensor(np.stack([r[1] for r in flat]), device=agent.device).clamp(-0.995, 0.995)
    info = {}
    for _ in range(steps):
        idx = torch.as_tensor(rng.integers(0, len(flat), min(batch_size, len(flat))), device=agent.device)
        mean, log_std = agent.actor(obs[idx])
        u = torch.atanh(act[idx])
        nll = -(torch.distributions.Normal(mean, log_std.exp()).log_prob(u)).sum(-1).mean()
        mse = (torch.tanh(mean) - act[idx]).pow(2).sum(-1).mean()
        loss = mse + 0.1 * nll
        agent.actor_optimizer.zero_grad()
        loss.backward()
        agent.actor_optimizer.step()
        info = {"bc/mse": mse.item(), "bc/nll": nll.item()}
    if steps:
        log(f"behaviour cloning: {steps} steps on {len(flat)} demonstration steps, action error "
            f"{info['bc/mse']:.4f} (squared, summed over dimensions)")
    return info
