"""The action reader: a closed-loop prior that reads the next action from the goal against the state now.

Issue #45: on goals no program made, the goal reader's program (one reading per episode) reaches a
third less, and a residual of 0.1 on it cannot reach the rest. The closed-loop probe
(benchmarks/closed_loop_probe.py, docs/results/anygoal/) reads the oracle's next action a_t instead,
from the goal compared with the state at step t, and acted on that way it beats the read program on
every task it was run on. Its input here is the one a latent gives (thinking has no particles):

    x_t = [pool(E(g)) - pool(eps_t), one-hot(t), p_t]

with pool the mean and max over the K skeleton nodes, E(g) the goal's embedding, eps_t the state's
and p_t the tool pose. It is a ridge or RBF kernel ridge probe (finetune/reader.py, chosen by 5-fold
cross-validation) fitted on the training goals' own paths: each goal's actions replayed from its
start (its oracle), every step's (x_t, a_t) a row. ``finetune.prior = "actions"`` puts the policy's
residual on it: at every step, real or imagined, the env gets clip(R(x_t) + s a, -1, 1).
Everything it keeps is arrays (``record``), so a saved one loads as data.
"""
from __future__ import annotations

import numpy as np

from softgpt_cli.finetune.reader import Probe, fit_reader


def pooled(eps: np.ndarray, K: int) -> np.ndarray:
    """(..., 2 F/K) mean and max over the K nodes of flat node latents (..., F)."""
    x = np.asarray(eps).reshape(*np.shape(eps)[:-1], K, -1)
    return np.concatenate([x.mean(-2), x.max(-2)], -1)


def features(eps: np.ndarray, goal: np.ndarray, pose: np.ndarray, t: int, T: int, K: int) -> np.ndarray:
    """x_t (module docstring) of one state: node latents eps (F,), goal embedding (F,), pose (D,), step t."""
    step = np.zeros(T, np.float64)
    step[min(int(t), T - 1)] = 1
    return np.concatenate([pooled(goal, K) - pooled(eps, K), step, np.asarray(pose, np.float64)])


def features_t(eps, goal, pose, time, T: int, K: int):
    """x_t of a batch in torch: eps, goal (B, F), pose (B, D), time (B, 1) = t/T -> (B, d)."""
    import torch

    def pool(z):
        x = z.reshape(z.shape[0], K, -1)
        return torch.cat([x.mean(1), x.max(1).values], 1)
    idx = (time.squeeze(-1) * T).round().long().clamp(0, T - 1)
    step = torch.nn.functional.one_hot(idx, T).to(eps.dtype)
    return torch.cat([pool(goal) - pool(eps), step, pose], 1)


class ActionReader:
    """R(x_t): a fitted probe from x_t to the oracle's action, in numpy and in torch (batches)."""

    def __init__(self, probe: Probe, T: int, K: int, fit: dict | None = None):
        self.probe, self.T, self.K, self.fit = probe, int(T), int(K), fit or {}
        self._torch = {}

    def __call__(self, eps, goal, pose, t: int) -> np.ndarray:
        x = features(eps, goal, pose, t, self.T, self.K)
        return np.clip(self.probe.predict(x[None])[0], -1, 1).astype(np.float32)

    def torch(self, eps, goal, pose, time):
        """R(x_t) (B, A) for a batch of states (differentiable in eps, pose, clipped to [-1, 1])."""
        import torch
        p = self.probe
        dev = eps.device
        if dev not in self._torch:
            self._torch[dev] = [torch.as_tensor(a, dtype=torch.float32, device=dev)
                                for a in (p.mu, p.sd, p.X, p.A, p.y_mean)]
        mu, sd, X, A, y = self._torch[dev]
        xs = (features_t(eps, goal, pose, time, self.T, self.K).float() - mu) / sd
        if p.kind == "linear":
            K = xs @ X.T
        else:
            K = torch.exp(-p.gamma * ((xs * xs).sum(1, keepdim=True) + (X * X).sum(1)[None] - 2 * xs @ X.T)
                          .clamp_min(0))
        return (K @ A + y).clamp(-1, 1)

    def record(self) -> dict:
        return {"probe": self.probe.state_dict(), "T": self.T, "K": self.K, "fit": self.fit}

    @classmethod
    def from_record(cls, d: dict) -> "ActionReader":
        return cls(Probe.from_state(d["probe"]), d["T"], d["K"], d.get("fit"))


def fit_action_reader(task: str, sim, goals: list, scenes, perceive, goal_embedding, seed: int) -> ActionReader:
    """Fit R on ``goals`` (a bank's training goals, made by actions): each goal's oracle replayed on
    ``scenes`` from its start (evaluate.episodes.OraclePath), every step's state perceived;
    ``goal_embedding(goal)`` is E(g)."""
    from softgpt_cli.evaluate.episodes import OraclePath

    T, K = sim.horizon, perceive.n_nodes
    paths = [OraclePath(task, sim, g) for g in goals if g.oracle_actions(task, sim) is not None]
    scenes.run(paths)
    X = np.stack([features(perceive(s["points"])["eps"], goal_embedding(p.goal), s["pose"], t, T, K)
                  for p in paths for t, s in enumerate(p.states)])
    Y = np.stack([s["action"] for p in paths for s in p.states]).astype(np.float64)
    probe, found = fit_reader(X, Y, seed)
    return ActionReader(probe, T, K, {"goals": len(paths), "rows": int(len(X)), "cv": found})
