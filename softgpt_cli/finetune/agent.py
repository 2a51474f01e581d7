"""The goal-oriented agent of paper section II-B: SAC on latent states that thinks.

An observation is one flat vector ``[eps (F), g (G), pose (D), t/T (1)]``: the
frozen encoder's embedding of the dough, the episode's goal input (the paper's E(g), G = F,
or another of finetune/goal_input.py), the current tool pose (the action is an increment,
so the next pose is relative to it) and the normalised time step (the episode has a fixed length T). On top of the
shared :class:`~softgpt_cli.rl.sac.SAC` this agent adds

* a latent goal-oriented reward model eta(eps | E(g)), regressed on the real
  rewards and added to the Q target and to the policy objective (eq. 1);
* thinking (eq. 3): from (eps_t, a_t) the world model and the policy alternate for
  H imagined steps, eps~_{t+1} = SoftGPT(eps_t, p_{t+1}), a_{t+1} = pi(eps~_{t+1}), ...
  consuming no simulator steps;
* the thinking value (eq. 2): Q~ = (1 - lambda) Q(eps_t, a_t) + lambda sum_n w_n V_n with
  V_n the n-step imagined return bootstrapped by Q at eps~_{t+n} and w_n proportional
  to lambda^(n-1), used for the critic target and the actor objective alike.

Which of these are on is the variant (``variants.VARIANTS``); the trainer owns the loop
and the world model's own training, so a variant only changes this agent.
"""
from __future__ import annotations

import contextlib
from typing import Iterable, Protocol

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from softgpt_cli.common import evaluating
from softgpt_cli.rl.sac import SAC, ReplayBuffer, mlp
from softgpt_cli.finetune.variants import VARIANTS


class LatentDynamics(Protocol):
    """What thinking needs from the world model (torch in, torch out, differentiable)."""

    def next_pose(self, pose: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """(B, D) pose and (B, A) action in [-1, 1] -> (B, D) next pose, as the env maps it."""

    def imagine(self, eps: torch.Tensor, link: torch.Tensor, next_pose: torch.Tensor, memory=None):
        """(B, F) latent, (B, K) links, (B, D) next pose, memory of the rollout so far (None at
        its start) -> ((B, F) predicted next latent, memory to pass to the next step)."""

    def history(self, eps: torch.Tensor, link: torch.Tensor, next_pose: torch.Tensor):
        """The memory of h real steps: (B, h, F) latents, (B, h, K) links, (B, h, D) next poses."""

    def prefix(self, memory, n: int):
        """The memory of the first ``n`` of the real steps ``memory`` remembers (None for 0)."""

    def parameters(self) -> Iterable[nn.Parameter]:
        ...


def obs_dim_of(latent_dim: int, pose_dim: int, goal_dim: int | None = None, goal_extra: int = 0) -> int:
    """Size of the policy's observation [eps, g, pose, t/T] (``goal_dim`` None: g is E(g), F numbers,
    and ``goal_extra`` after it: finetune/goal_input.py's joined reader)."""
    return latent_dim + (latent_dim + goal_extra if goal_dim is None else goal_dim) + pose_dim + 1


def policy_obs(eps, goal, pose, t: int, horizon: int) -> np.ndarray:
    """The policy's observation [eps, E(g), pose, t/T] (obs_dim_of numbers)."""
    return np.concatenate([eps, goal, np.asarray(pose, np.float32), [t / horizon]]).astype(np.float32)


class NodePool(nn.Module):
    """(..., K x h) per-node latent -> (..., 2h): mean and max over the K object nodes.

    The paper's policy sees a 32-number latent; the per-node latent (K x 32, for the world
    model to resolve one step) would give the networks ~2,000 inputs for a few hundred real
    transitions. Pooling keeps the policy's input small and the order of the nodes irrelevant."""

    def __init__(self, latent_dim: int, n_nodes: int):
        super().__init__()
        self.n_nodes, self.out_dim = n_nodes, 2 * (latent_dim // n_nodes)

    def forward(self, eps: torch.Tensor) -> torch.Tensor:
        x = eps.unflatten(-1, (self.n_nodes, -1))
        return torch.cat([x.mean(-2), x.amax(-2)], -1)


class PooledObs(nn.Module):
    """The policy and critics' view of [eps, g, pose, t/T]: eps node-pooled, and g too when it is
    E(g) (``goal_dim`` None; ``goal_extra`` numbers after it seen as they are); another goal input
    (G numbers) is seen as it is."""

    def __init__(self, latent_dim: int, n_nodes: int, pose_dim: int, goal_dim: int | None = None,
                 goal_extra: int = 0):
        super().__init__()
        self.pool, self.latent_dim, self.goal_dim = NodePool(latent_dim, n_nodes), latent_dim, goal_dim
        self.out_dim = self.pool.out_dim + (self.pool.out_dim + goal_extra if goal_dim is None else goal_dim) \
            + pose_dim + 1

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        F_ = self.latent_dim
        if self.goal_dim is not None:
            return torch.cat([self.pool(obs[..., :F_]), obs[..., F_:]], -1)
        return torch.cat([self.pool(obs[..., :F_]), self.pool(obs[..., F_:2 * F_]), obs[..., 2 * F_:]], -1)


class RewardModel(nn.Module):
    """eta(eps | g): the latent goal-oriented reward, an MLP on [eps, g] (node-pooled with ``pool``;
    g too when it is E(g), ``goal_dim`` None, with ``goal_extra`` numbers after it seen as they are)."""

    def __init__(self, latent_dim: int, hidden: int, pool: NodePool | None = None, goal_dim: int | None = None,
                 goal_extra: int = 0):
        super().__init__()
        self.pool = pool or nn.Identity()
        self.pooled_goal, self.latent_dim = goal_dim is None, latent_dim
        seen = pool.out_dim if pool is not None else latent_dim
        self.net = mlp(seen + (seen + goal_extra if goal_dim is None else goal_dim), 1, hidden)

    def forward(self, eps: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        if self.pooled_goal:
            goal = torch.cat([self.pool(goal[..., :self.latent_dim]), goal[..., self.latent_dim:]], -1)
        return self.net(torch.cat([self.pool(eps), goal], -1)).squeeze(-1)  # (...,)


class LatentReplayBuffer(ReplayBuffer):
    """SAC's ring buffer plus the skeleton links of obs and next_obs (thinking needs the topology)
    and each transition's step in its episode (an episode's steps are consecutive rows, so the
    real history that led to a state is the rows before it)."""

    KEYS = ("obs", "act", "rew", "next_obs", "done", "link", "next_link")

    def __init__(self, obs_dim: int, act_dim: int, n_nodes: int, capacity: int):
        super().__init__(obs_dim, act_dim, capacity)
        self.link = np.zeros((capacity, n_nodes), np.int16)
        self.next_link = np.zeros((capacity, n_nodes), np.int16)
        self.step = np.zeros(capacity, np.int32)
        self.pinned = 0  # rows [0, pinned) are demonstrations (finetune/demos.py): the ring never overwrites them
        self.demo_share = 0.0  # the share of a batch drawn from the pinned rows (set by the trainer)

    def add(self, obs, act, rew, next_obs, done, link=None, next_link=None, step: int = 0) -> None:
        i = self.pos
        if link is not None:
            self.link[i], self.next_link[i] = link, next_link
        self.step[i] = step
        super().add(obs, act, rew, next_obs, done)
        if self.pos < self.pinned:  # the ring wrapped: past the demonstrations
            self.pos = self.pinned

    def pin(self) -> None:
        """Keep every row so far (the demonstrations) for good, and oversample them (``demo_share``)."""
        self.pinned = self.size

    def _draw(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """n rows, uniform; with pinned rows, each a pinned one with probability ``demo_share``."""
        idx = rng.integers(0, self.size, n)
        if self.pinned and self.demo_share > 0:
            demo = rng.random(n) < self.demo_share
            idx[demo] = rng.integers(0, self.pinned, int(demo.sum()))
        return idx

    def sample(self, n: int, rng: np.random.Generator) -> dict[str, torch.Tensor]:
        return self.gather(self._draw(n, rng))

    def gather(self, idx: np.ndarray) -> dict[str, torch.Tensor]:
        return {k: torch.as_tensor(getattr(self, k)[idx]) for k in self.KEYS} | {"idx": torch.as_tensor(idx)}

    def sample_same_step(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """n rows at one episode step t (that of a uniformly drawn row), each row still uniform overall.

        A batch whose rows share t shares its history length, so thinking runs it as one batch.
        Rows whose history was overwritten by the ring are left out.
        """
        t = self.step[self._draw(1, rng)[0]] if self.pinned else self.step[rng.integers(0, self.size)]
        age = (self.pos - 1 - np.arange(self.size)) % self.capacity  # 0: newest row
        cand = np.flatnonzero((self.step[:self.size] == t) & ((age + t < self.size) | (np.arange(self.size)
                                                                                     < self.pinned)))
        if not len(cand):
            return self._draw(n, rng)
        pick = rng.choice(cand, n)
        demo = cand[cand < self.pinned]
        if len(demo) and self.demo_share > 0:  # the demonstrations' rows at this step, oversampled
            use = rng.random(n) < self.demo_share
            pick[use] = rng.choice(demo, int(use.sum()))
        return pick

    def state_dict(self) -> dict:
        d = super().state_dict()
        d.update(link=self.link[:self.size].copy(), next_link=self.next_link[:self.size].copy(),
                 step=self.step[:self.size].copy(), pinned=self.pinned)
        return d

    def load_state_dict(self, d: dict) -> None:
        super().load_state_dict(d)
        self.link[:self.size], self.next_link[:self.size] = d["link"], d["next_link"]
        self.step[:self.size] = d["step"]
        self.pinned = int(d.get("pinned", 0))


@contextlib.contextmanager
def frozen(*modules):
    """No parameter gradients for these modules (inputs still carry gradients through them)."""
    params = [p for m in modules if m is not None for p in m.parameters()]
    flags = [p.requires_grad for p in params]
    for p in params:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p, f in zip(params, flags):
            p.requires_grad_(f)


class ThinkingSAC(SAC):
    """SAC acting on [eps, E(g), pose, t/T] with the variant's reward model and thinking."""

    def __init__(self, latent_dim: int, pose_dim: int, act_dim: int, n_nodes: int, variant: str,
                 hidden: int = 256, lr: float = 3e-4, gamma: float = 0.9, tau: float = 0.005,
                 buffer_size: int = 100_000, think_horizon: int = 3, lam: float = 0.5,
                 dynamics: LatentDynamics | None = None, seed: int = 0, device: str = "cpu",
                 horizon: int = 8, alpha0: float = 1.0, target_entropy: float | None = None,
                 pooled: bool = False, prior=None, think_dropout: bool = True, goal_dim: int | None = None,
                 zero_init: bool = False, prior_weight: float = 0.0, critic_dropout: float = 0.0,
                 goal_extra: int = 0):
        """``goal_dim``: the goal input's size, None for E(g) (the latent's size, pooled like eps;
        ``goal_extra``: numbers joined after it, finetune/goal_input.py);
        ``zero_init``: the actor's last layer starts at zero (mean action 0: a residual policy starts
        as its prior); ``prior_weight``: finetune.prior_weight (the actor's pull towards its prior);
        ``critic_dropout``: finetune.critic_dropout (DroQ's critics)."""
        self.variant = VARIANTS[variant]
        if self.variant.thinking and dynamics is None:
            raise ValueError(f"variant {variant!r} thinks and needs a world model")
        obs_dim = obs_dim_of(latent_dim, pose_dim, goal_dim, goal_extra)
        view = PooledObs(latent_dim, n_nodes, pose_dim, goal_dim, goal_extra) if pooled else None
        super().__init__(obs_dim, act_dim, hidden, lr, gamma, tau, buffer_size=1, seed=seed, device=device,
                         alpha0=alpha0, target_entropy=target_entropy, view=view, critic_dropout=critic_dropout)
        self.horizon = horizon  # T: an imagined step advances t/T by 1/T
        self.buffer = LatentReplayBuffer(obs_dim, act_dim, n_nodes, buffer_size)
        if zero_init:
            with torch.no_grad():
                self.actor.trunk[-1].weight.zero_(), self.actor.trunk[-1].bias.zero_()
        self.latent_dim, self.pose_dim = latent_dim, pose_dim
        self.goal_dim = latent_dim + goal_extra if goal_dim is None else goal_dim
        self.H, self.lam = think_horizon, lam
        self.dynamics = dynamics if self.variant.thinking else None
        self.reward_model = self.r_optimizer = None
        if self.variant.reward_model:
            self.reward_model = RewardModel(latent_dim, hidden, view.pool if pooled else None, goal_dim,
                                            goal_extra).to(self.device)
            self.r_optimizer = torch.optim.Adam(self.reward_model.parameters(), lr=lr)
        self.imagined_steps = 0
        self.prior = prior  # finetune/prior.py: the policy's action -> the env's (None: the same)
        self.prior_weight = prior_weight
        self.think_dropout = think_dropout  # False: the world model thinks in eval mode (no dropout)

    # ------------------------------------------------------------ observation layout
    def split(self, obs: torch.Tensor):
        """[..., F + G + D + 1] -> eps (..., F), goal (..., G), pose (..., D), t/T (..., 1)."""
        F_, G = self.latent_dim, self.goal_dim
        return obs[..., :F_], obs[..., F_:F_ + G], obs[..., F_ + G:-1], obs[..., -1:]

    @staticmethod
    def join(eps, goal, pose, time) -> torch.Tensor:
        return torch.cat([eps, goal, pose, time], -1)

    def eta(self, eps, goal) -> torch.Tensor:
        """Learned latent reward (zero for the variants without one)."""
        if self.reward_model is None:
            return torch.zeros(eps.shape[:-1], device=eps.device)
        return self.reward_model(eps, goal)

    # ------------------------------------------------------------ thinking (eq. 3)
    def think(self, obs: torch.Tensor, link: torch.Tensor, act: torch.Tensor, horizon: int | None = None,
              history=None):
        """Roll the world model and the policy H steps from (obs, act); no simulator steps.

        ``history``: the world model's memory of the real steps that led to obs
        (:meth:`real_history`), so the rollout continues at the position the state has in its
        episode, as in pretraining; None starts at position 0.
        Returns obs (B, H, 2F+D+1) of the imagined states eps~_{t+1..t+H} (with their poses),
        the policy's actions there (B, H, A) and their log-probabilities (B, H).
        The link of the starting state is kept: the topology prior of imagined states.
        """
        H = self.H if horizon is None else horizon
        eps, goal, pose, time = self.split(obs)
        a, memory, states, actions, logps = act, history, [], [], []
        for _ in range(H):
            env_a = a if self.prior is None else self.prior.env_action_t(time, a, goal, eps, pose)
            pose = self.dynamics.next_pose(pose, env_a)  # p_{n+1} from p_n and a_n
            eps, memory = self.dynamics.imagine(eps, link, pose, memory)  # eps~_{n+1} = SoftGPT(eps~_n, p_{n+1})
            time = time + 1.0 / self.horizon
            o = self.join(eps, goal, pose, time)
            a, logp, _ = self.actor.sample(o)  # a_{n+1} = pi(eps~_{n+1})
            states.append(o), actions.append(a), logps.append(logp)
        self.imagined_steps += obs.shape[0] * H
        return torch.stack(states, 1), torch.stack(actions, 1), torch.stack(logps, 1)

    @torch.no_grad()
    def real_history(self, idx: np.ndarray, length: int, include_self: bool):
        """World-model memory of the ``length`` real steps before rows ``idx`` (and the rows
        themselves with ``include_self``: the history of their next_obs); None when empty."""
        if length == 0:
            return None
        rows = (np.asarray(idx)[:, None] + np.arange(-length, 0) + int(include_self)) % self.buffer.capacity
        dev = self.device
        obs = torch.as_tensor(self.buffer.obs[rows], device=dev)  # (B, h, O)
        nxt = torch.as_tensor(self.buffer.next_obs[rows], device=dev)
        link = torch.as_tensor(self.buffer.link[rows], device=dev).long()  # (B, h, K)
        return self.dynamics.history(self.split(obs)[0], link, self.split(nxt)[2])  # eps_k, link_k, p_{k+1}

    def values(self, obs, link, act, critics, history=None) -> list[torch.Tensor]:
        """Q~_i(obs, act) for each critic (eq. 2); the plain Q_i when the variant does not think.

        V_n = sum_{k<=n} gamma^(k-1) r~_k + sum_{k<=n} gamma^k (-alpha log pi_k) + gamma^n Q_i(eps~_n, a_n),
        where an imagined step earns r~ = 2 eta: the real reward is replaced by its model eta
        and eta itself is added on top, as for real steps.
        """
        q_real = [q(obs, act) for q in critics]
        if self.dynamics is None or self.H == 0:
            return q_real
        states, actions, logps = self.think(obs, link, act, history=history)
        B, H = actions.shape[:2]
        eps, goal = self.split(states)[:2]
        disc = self.gamma ** torch.arange(H, device=obs.device, dtype=torch.float32)  # gamma^(k-1)
        ret = torch.cumsum(2 * self.eta(eps, goal) * disc, 1)  # (B, H)
        ret = ret + torch.cumsum(-self.alpha * logps * disc * self.gamma, 1)
        w = self.lam ** torch.arange(H, device=obs.device, dtype=torch.float32)
        w = w / w.sum()  # lambda-discounted average over N in [t+1, t+H]
        flat_s, flat_a = states.reshape(B * H, -1), actions.reshape(B * H, -1)
        out = []
        for q, qr in zip(critics, q_real):
            v = ret + disc * self.gamma * q(flat_s, flat_a).view(B, H)  # (B, H): V_1..V_H
            out.append((1 - self.lam) * qr + self.lam * (v * w).sum(1))
        return out

    # ------------------------------------------------------------ losses (eq. 1)
    def q_target(self, batch) -> torch.Tensor:
        """r + eta(eps_{t+1} | E(g)) + gamma (1 - d) (min Q~_targ(eps_{t+1}, a') - alpha log pi(a'))."""
        with torch.no_grad():
            nxt = batch["next_obs"]
            a2, logp2, _ = self.actor.sample(nxt)
            q1, q2 = self.values(nxt, batch["next_link"], a2, (self.qf1_target, self.qf2_target),
                                 batch.get("next_history"))
            eps2, goal = self.split(nxt)[:2]
            r = batch["rew"] + self.eta(eps2, goal)
            return r + self.gamma * (1 - batch["done"]) * (torch.min(q1, q2) - self.alpha * logp2)

    def actor_objective(self, obs, link=None, history=None) -> tuple[torch.Tensor, torch.Tensor]:
        """min Q~(eps_t, a~) + eta(eps_t | E(g)) - alpha log pi(a~), per sample, and log pi; with
        prior_weight, less prior_weight x mean |value| x the mean squared mean action.

        eta(eps_t) does not depend on the action (it only shifts the reported loss);
        the imagined part carries the gradient through the world model into the action.
        """
        a, logp, mean = self.actor.sample(obs)
        q1, q2 = self.values(obs, link, a, (self.qf1, self.qf2), history)
        eps, goal = self.split(obs)[:2]
        value = torch.min(q1, q2) + self.eta(eps, goal).detach() - self.alpha * logp
        if self.prior_weight:  # TD3+BC's term, the prior (a mean residual of 0) as the behaviour
            value = value - self.prior_weight * value.abs().mean().detach() * mean.pow(2).mean(-1)
        return value, logp

    def reward_step(self, batch) -> dict[str, float]:
        """Regress eta(eps_{t+1} | E(g)) on the real reward r_t."""
        eps2, goal = self.split(batch["next_obs"])[:2]
        loss = F.mse_loss(self.reward_model(eps2, goal), batch["rew"])
        self.r_optimizer.zero_grad()
        loss.backward()
        self.r_optimizer.step()
        return {"losses/reward_model": loss.item()}

    def update(self, batch_size: int) -> dict[str, float]:
        """One gradient step of reward model, critics, actor and entropy."""
        thinking = self.dynamics is not None and self.H > 0
        if thinking:  # one step t per batch: its rows share their history length
            idx = self.buffer.sample_same_step(batch_size, self.rng)
            batch = self.buffer.gather(idx)
        else:
            batch = self.buffer.sample(batch_size, self.rng)
        batch = {k: v.to(self.device) for k, v in batch.items()}
        batch["link"], batch["next_link"] = batch["link"].long(), batch["next_link"].long()
        deterministic = self.dynamics is not None and not self.think_dropout  # think without dropout masks
        with evaluating(self.dynamics) if deterministic else contextlib.nullcontext():
            return self._update(batch, idx if thinking else None)

    def _update(self, batch, idx) -> dict[str, float]:
        thinking, history = idx is not None, None
        if thinking:
            t = int(self.buffer.step[idx[0]])
            with frozen(self.dynamics):
                # the memory of the steps before s_{t+1}; that of the steps before s_t is its prefix
                batch["next_history"] = self.real_history(idx, t + 1, include_self=True)
                history = self.dynamics.prefix(batch["next_history"], t)
        info = self.reward_step(batch) if self.reward_model is not None else {}
        with frozen(self.dynamics, self.reward_model):
            info |= self.critic_step(batch["obs"], batch["act"], self.q_target(batch))
            with frozen(self.qf1, self.qf2):
                info |= self.actor_step(*self.actor_objective(batch["obs"], batch["link"], history))
        self.soft_update()
        self.n_updates += 1
        info["charts/imagined_steps"] = float(self.imagined_steps)
        return info

    # ------------------------------------------------------------ state
    def state_dict(self) -> dict:
        d = super().state_dict()
        d.update(variant=self.variant.name, imagined_steps=self.imagined_steps,
                 reward_model=None if self.reward_model is None else self.reward_model.state_dict(),
                 r_optimizer=None if self.r_optimizer is None else self.r_optimizer.state_dict())
        return d

    def load_state_dict(self, d: dict) -> None:
        super().load_state_dict(d)
        self.imagined_steps = d["imagined_steps"]
        if self.reward_model is not None:
            self.reward_model.load_state_dict(d["reward_model"])
            self.r_optimizer.load_state_dict(d["r_optimizer"])

