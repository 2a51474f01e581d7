"""Soft actor-critic, written to be read (after CleanRL's sac_continuous_action.py).

Twin Q networks with Polyak-averaged targets, a tanh-squashed Gaussian policy
with the log-probability correction, and automatic entropy tuning. The whole
agent state (networks, optimisers, entropy, replay buffer, step, RNG) is one
dict, so a killed run resumes exactly where its last checkpoint left it.
Explore uses it as is; finetune extends the losses (learned reward, thinking).
"""
from __future__ import annotations

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0


def mlp(inp: int, out: int, hidden: int, dropout: float = 0.0) -> nn.Sequential:
    """Two hidden ReLU layers; with ``dropout`` > 0 each hidden layer is Linear, Dropout, LayerNorm,
    ReLU: DroQ's critic (Hiraoka et al. 2022), whose dropout acts as a small ensemble and keeps the
    value estimates in check at a high update-to-data ratio."""
    def hidden_layer(i):
        extra = [nn.Dropout(dropout), nn.LayerNorm(hidden)] if dropout > 0 else []
        return [nn.Linear(i, hidden), *extra, nn.ReLU()]
    return nn.Sequential(*hidden_layer(inp), *hidden_layer(hidden), nn.Linear(hidden, out))


class SoftQNetwork(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int, hidden: int, view: nn.Module | None = None,
                 dropout: float = 0.0):
        super().__init__()
        self.view = view or nn.Identity()  # what of the observation the network sees (no weights)
        self.net = mlp(getattr(view, "out_dim", obs_dim) + act_dim, 1, hidden, dropout)

    def forward(self, obs, act):
        return self.net(torch.cat([self.view(obs), act], -1)).squeeze(-1)  # (B,)


class Actor(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int, hidden: int, view: nn.Module | None = None):
        super().__init__()
        self.view = view or nn.Identity()
        self.trunk = mlp(getattr(view, "out_dim", obs_dim), 2 * act_dim, hidden)

    def forward(self, obs):
        mean, log_std = self.trunk(self.view(obs)).chunk(2, -1)
        log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (torch.tanh(log_std) + 1)
        return mean, log_std

    @torch.no_grad()
    def act(self, obs: np.ndarray, deterministic: bool = False, generator: torch.Generator | None = None) -> np.ndarray:
        """One action in [-1, 1] for one observation: tanh of a Gaussian draw (noise from ``generator``,
        a CPU generator, when given: an episode's own stream) or of the mean."""
        o = torch.as_tensor(obs, dtype=torch.float32, device=next(self.parameters()).device)[None]
        mean, log_std = self(o)
        if deterministic:
            return torch.tanh(mean)[0].cpu().numpy()
        noise = torch.randn(mean.shape, generator=generator).to(mean.device)
        return torch.tanh(mean + log_std.exp() * noise)[0].cpu().numpy()

    def sample(self, obs):
        """Reparameterised action in [-1, 1], its log-probability, and the mean action."""
        mean, log_std = self(obs)
        normal = torch.distributions.Normal(mean, log_std.exp())
        u = normal.rsample()
        a = torch.tanh(u)
        # change of variables for the tanh squashing
        log_prob = (normal.log_prob(u) - torch.log(1 - a.pow(2) + 1e-6)).sum(-1)
        return a, log_prob, torch.tanh(mean)


class ReplayBuffer:
    """Fixed-capacity ring buffer of (obs, action, reward, next_obs, done) in numpy."""

    def __init__(self, obs_dim: int, act_dim: int, capacity: int):
        self.obs = np.zeros((capacity, obs_dim), np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), np.float32)
        self.act = np.zeros((capacity, act_dim), np.float32)
        self.rew = np.zeros(capacity, np.float32)
        self.done = np.zeros(capacity, np.float32)
        self.capacity, self.pos, self.size = capacity, 0, 0

    def add(self, obs, act, rew, next_obs, done) -> None:
        i = self.pos
        self.obs[i], self.act[i], self.rew[i], self.next_obs[i], self.done[i] = obs, act, rew, next_obs, done
        self.pos = (self.pos + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, n: int, rng: np.random.Generator) -> dict[str, torch.Tensor]:
        idx = rng.integers(0, self.size, n)
        return {k: torch.as_tensor(getattr(self, k)[idx]) for k in ("obs", "act", "rew", "next_obs", "done")}

    def state_dict(self) -> dict:
        n = self.size
        return {"obs": self.obs[:n].copy(), "next_obs": self.next_obs[:n].copy(), "act": self.act[:n].copy(),
                "rew": self.rew[:n].copy(), "done": self.done[:n].copy(), "pos": self.pos, "size": n}

    def load_state_dict(self, d: dict) -> None:
        n = d["size"]
        for k in ("obs", "next_obs", "act", "rew", "done"):
            getattr(self, k)[:n] = np.asarray(d[k])  # a tensor once saved (checkpoint.as_tensors)
        self.pos, self.size = d["pos"], n


class SAC:
    """The agent: act, update, state_dict/load_state_dict. The trainer owns the loop."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: int = 256, lr: float = 3e-4,
                 gamma: float = 0.99, tau: float = 0.005, buffer_size: int = 100_000, seed: int = 0,
                 device: str = "cpu", alpha0: float = 1.0, target_entropy: float | None = None,
                 view: nn.Module | None = None, critic_dropout: float = 0.0):
        """``view``: a weightless module mapping observations to what the networks see (with an
        ``out_dim``), e.g. pooled latents; the buffer keeps whole observations. ``critic_dropout``:
        > 0 gives the critics DroQ's dropout and layer norm (``mlp``)."""
        torch.manual_seed(seed)
        self.device = torch.device(device)
        self.gamma, self.tau = gamma, tau
        self.actor = Actor(obs_dim, act_dim, hidden, view).to(self.device)
        self.qf1, self.qf2, self.qf1_target, self.qf2_target = (
            SoftQNetwork(obs_dim, act_dim, hidden, view, critic_dropout) for _ in range(4))
        self.qf1_target.load_state_dict(self.qf1.state_dict())
        self.qf2_target.load_state_dict(self.qf2.state_dict())
        for m in (self.qf1, self.qf2, self.qf1_target, self.qf2_target):
            m.to(self.device)
        # foreach: one multi-tensor kernel per Adam phase instead of one per parameter (PyTorch only
        # picks it by itself for CUDA tensors)
        self.q_optimizer = torch.optim.Adam([*self.qf1.parameters(), *self.qf2.parameters()], lr=lr, foreach=True)
        self.actor_optimizer = torch.optim.Adam(self.actor.parameters(), lr=lr, foreach=True)
        # Adam moves log alpha by about lr per update, so a run of a few hundred updates ends
        # near alpha0: alpha0 sets the exploration a short run actually gets (issue #16).
        self.target_entropy = -float(act_dim) if target_entropy is None else float(target_entropy)
        self.log_alpha = torch.full((1,), float(np.log(alpha0)), requires_grad=True, device=self.device)
        self.a_optimizer = torch.optim.Adam([self.log_alpha], lr=lr, foreach=True)
        self.buffer = ReplayBuffer(obs_dim, act_dim, buffer_size)
        self.rng = np.random.default_rng(seed)
        self.act_dim = act_dim
        self.global_step = 0
        self.n_updates = 0

    @property
    def alpha(self) -> float:
        return float(self.log_alpha.detach().exp())

    def act(self, obs: np.ndarray, deterministic: bool = False, generator: torch.Generator | None = None) -> np.ndarray:
        return self.actor.act(obs, deterministic, generator)

    def random_action(self, rng: np.random.Generator | None = None) -> np.ndarray:
        """Uniform in [-1, 1]^A, from ``rng`` (an episode's own) or the agent's."""
        return (self.rng if rng is None else rng).uniform(-1, 1, self.act_dim).astype(np.float32)

    # ------------------------------------------------------------ losses
    def q_target(self, batch) -> torch.Tensor:
        """Soft Bellman target r + gamma (1 - d) (min Q_targ(s', a') - alpha log pi(a'|s'))."""
        with torch.no_grad():
            a2, logp2, _ = self.actor.sample(batch["next_obs"])
            q_next = torch.min(self.qf1_target(batch["next_obs"], a2), self.qf2_target(batch["next_obs"], a2))
            return batch["rew"] + self.gamma * (1 - batch["done"]) * (q_next - self.alpha * logp2)

    def actor_objective(self, obs) -> tuple[torch.Tensor, torch.Tensor]:
        """Value the actor maximises, per sample, and log pi (for the entropy tuning)."""
        a, logp, _ = self.actor.sample(obs)
        return torch.min(self.qf1(obs, a), self.qf2(obs, a)) - self.alpha * logp, logp

    def update(self, batch_size: int) -> dict[str, float]:
        """One gradient step of critics, actor and entropy; returns scalars for the log."""
        batch = {k: v.to(self.device) for k, v in self.buffer.sample(batch_size, self.rng).items()}
        info = self.critic_step(batch["obs"], batch["act"], self.q_target(batch))
        info |= self.actor_step(*self.actor_objective(batch["obs"]))
        self.soft_update()
        self.n_updates += 1
        return info

    # The three phases of update(), shared with subclasses that change the targets (finetune).
    def critic_step(self, obs, act, target) -> dict[str, float]:
        """Regress both critics on ``target``; one Adam step."""
        qf1_loss = F.mse_loss(self.qf1(obs, act), target)
        qf2_loss = F.mse_loss(self.qf2(obs, act), target)
        self.q_optimizer.zero_grad()
        (qf1_loss + qf2_loss).backward()
        self.q_optimizer.step()
        return {"losses/qf1": qf1_loss.item(), "losses/qf2": qf2_loss.item()}

    def actor_step(self, value, logp) -> dict[str, float]:
        """Maximise ``value`` (per sample) with the actor, then tune the entropy weight on ``logp``."""
        actor_loss = -value.mean()
        self.actor_optimizer.zero_grad()
        actor_loss.backward()
        self.actor_optimizer.step()

        alpha_loss = (-self.log_alpha.exp() * (logp.detach() + self.target_entropy)).mean()
        self.a_optimizer.zero_grad()
        alpha_loss.backward()
        self.a_optimizer.step()
        return {"losses/actor": actor_loss.item(), "losses/alpha": alpha_loss.item(),
                "losses/alpha_value": self.alpha}

    def soft_update(self) -> None:
        """Polyak-average the target critics towards the online ones."""
        with torch.no_grad():
            for net, targ in ((self.qf1, self.qf1_target), (self.qf2, self.qf2_target)):
                torch._foreach_lerp_(list(targ.parameters()), list(net.parameters()), self.tau)

    # ------------------------------------------------------------ state
    _MODULES = ("actor", "qf1", "qf2", "qf1_target", "qf2_target", "q_optimizer", "actor_optimizer", "a_optimizer")

    def state_dict(self) -> dict:
        d = {m: getattr(self, m).state_dict() for m in self._MODULES}
        d.update(log_alpha=self.log_alpha.detach().cpu(), buffer=self.buffer.state_dict(),
                 rng=self.rng.bit_generator.state, torch_rng=torch.get_rng_state(),
                 global_step=self.global_step, n_updates=self.n_updates)
        return d

    def load_state_dict(self, d: dict) -> None:
        for m in self._MODULES:
            getattr(self, m).load_state_dict(d[m])
        with torch.no_grad():
            self.log_alpha.copy_(d["log_alpha"])
        self.buffer.load_state_dict(d["buffer"])
        self.rng.bit_generator.state = d["rng"]
        torch.set_rng_state(d["torch_rng"])
        self.global_step, self.n_updates = d["global_step"], d["n_updates"]
