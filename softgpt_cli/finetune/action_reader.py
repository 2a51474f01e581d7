"""The action reader: a closed-loop prior that reads the next action from the goal against the state now.

Issue #45: on goals no program made, the goal reader's program (one reading per episode) reaches a
third less, and a residual of 0.1 on it cannot reach the rest. The closed-loop probe
(benchmarks/closed_loop_probe.py, docs/results/anygoal/) reads the oracle's next action a_t instead,
from the goal compared with the state at step t, and acted on that way it beats the read program on
every task it was run on. Its input here is the one a latent gives (thinking has no particles):

    x_t = [pool(E(g)) - pool(eps_t), one-hot(t), p_t]

with pool the mean and max over the K skeleton nodes, E(g) the goal's embedding, eps_t the state's
and p_t the tool pose. With ``finetune.action_input = "program+embedding"`` the goal input is E(g)
joined with the goal reader's program parameters q(g) in [-1, 1] (finetune/goal_input.py, read once
per episode from the goal's mass moments against its start), and x_t gains that program's step t,
base_t + sum_k q_k J_k,t (finetune.prior.program_affine): on a program's goal the probe can keep the
program, on another it corrects it from the state (the closed-loop probe's "read program's a_t +
E(g) - E(s) pooled", docs/results/anygoal/).

R is a ridge or RBF kernel ridge probe (finetune/reader.py, chosen by 5-fold cross-validation)
fitted on the training goals' own paths: each goal's actions replayed from its start (its oracle),
every step's (x_t, a_t) a row. ``finetune.prior = "actions"`` puts the policy's
residual on it: at every step, real or imagined, the env gets clip(R(x_t) + s a, -1, 1).
Everything it keeps is arrays (``record``), so a saved one loads as data.
"""
from __future__ import annotations

import numpy as np

from softgpt_cli.finetune.prior import program_rows
from softgpt_cli.finetune.reader import Probe, fit_reader


def pooled(eps: np.ndarray, K: int) -> np.ndarray:
    """(..., 2 F/K) mean and max over the K nodes of flat node latents (..., F)."""
    x = np.asarray(eps).reshape(*np.shape(eps)[:-1], K, -1)
    return np.concatenate([x.mean(-2), x.max(-2)], -1)


def read_step(program: dict, q: np.ndarray, t: int) -> np.ndarray:
    """The read program's action at step t (A,) for its parameters q in [-1, 1] (``program``: from
    :func:`program_record`)."""
    return program_rows(program["lo"], program["hi"], program["base"], program["J"], np.asarray(q, np.float64), t)


def features(eps: np.ndarray, goal: np.ndarray, pose: np.ndarray, t: int, T: int, K: int,
             program: dict | None = None) -> np.ndarray:
    """x_t (module docstring) of one state: node latents eps (F,), goal input (F,) or (F + P,) with
    ``program``, pose (D,), step t."""
    step = np.zeros(T, np.float64)
    step[min(int(t), T - 1)] = 1
    F = np.shape(eps)[-1]
    parts = [pooled(goal[:F], K) - pooled(eps, K)]
    if program is not None:
        parts.append(read_step(program, goal[F:], min(int(t), T)))
    return np.concatenate(parts + [step, np.asarray(pose, np.float64)])


def features_t(eps, goal, pose, time, T: int, K: int, program: dict | None = None):
    """x_t of a batch in torch: eps (B, F), goal (B, F) or (B, F + P), pose (B, D), time (B, 1) = t/T -> (B, d);
    ``program``: :func:`program_record`'s arrays as tensors on the batch's device."""
    import torch

    def pool(z):
        x = z.reshape(z.shape[0], K, -1)
        return torch.cat([x.mean(1), x.max(1).values], 1)
    F = eps.shape[1]
    idx = (time.squeeze(-1) * T).round().long().clamp(0, T - 1)
    step = torch.nn.functional.one_hot(idx, T).to(eps.dtype)
    parts = [pool(goal[:, :F]) - pool(eps)]
    if program is not None:
        parts.append(program_rows(program["lo"], program["hi"], program["base"], program["J"], goal[:, F:], idx))
    return torch.cat(parts + [step, pose], 1)


def program_record(task: str, sim) -> dict:
    """The goal reader's program as arrays (finetune.prior.program_affine): lo, hi (P,), base (T + 1, A),
    J (P, T + 1, A); a UserError where the program is not affine in its parameters at these settings."""
    from softgpt_cli.errors import UserError
    from softgpt_cli.finetune.prior import program_affine
    keys, lo, hi, base, J = program_affine(task, sim, sim.horizon)
    if J is None:
        raise UserError(f"finetune.action_input = 'program+embedding' needs the {task} program to take one action "
                        f"per step at these sim settings; use finetune.action_input = 'embedding'")
    return {"keys": keys, "lo": lo.astype(np.float64), "hi": hi.astype(np.float64),
            "base": base.astype(np.float64), "J": J.astype(np.float64)}


class ActionReader:
    """R(x_t): a fitted probe from x_t to the oracle's action, in numpy and in torch (batches)."""

    def __init__(self, probe: Probe, T: int, K: int, fit: dict | None = None, program: dict | None = None):
        self.probe, self.T, self.K, self.fit, self.program = probe, int(T), int(K), fit or {}, program
        self._torch = {}

    def __call__(self, eps, goal, pose, t: int) -> np.ndarray:
        x = features(eps, goal, pose, t, self.T, self.K, self.program)
        return np.clip(self.probe.predict(x[None])[0], -1, 1).astype(np.float32)

    def torch(self, eps, goal, pose, time):
        """R(x_t) (B, A) for a batch of states (differentiable in eps, pose, clipped to [-1, 1])."""
        import torch
        p = self.probe
        dev = eps.device
        if dev not in self._torch:
            self._torch[dev] = ([torch.as_tensor(a, dtype=torch.float32, device=dev)
                                 for a in (p.mu, p.sd, p.X, p.A, p.y_mean)],
                                None if self.program is None else
                                {k: torch.as_tensor(self.program[k], dtype=torch.float32, device=dev)
                                 for k in ("lo", "hi", "base", "J")})
        (mu, sd, X, A, y), program = self._torch[dev]
        xs = (features_t(eps, goal, pose, time, self.T, self.K, program).float() - mu) / sd
        if p.kind == "linear":
            K = xs @ X.T
        else:
            K = torch.exp(-p.gamma * ((xs * xs).sum(1, keepdim=True) + (X * X).sum(1)[None] - 2 * xs @ X.T)
                          .clamp_min(0))
        return (K @ A + y).clamp(-1, 1)

    def record(self) -> dict:
        return {"probe": self.probe.state_dict(), "T": self.T, "K": self.K, "fit": self.fit, "program": self.program}

    @classmethod
    def from_record(cls, d: dict) -> "ActionReader":
        program = d.get("program")
        if program is not None:
            program = {k: (list(v) if k == "keys" else np.asarray(v, np.float64)) for k, v in program.items()}
        return cls(Probe.from_state(d["probe"]), d["T"], d["K"], d.get("fit"), program)


def fit_action_reader(task: str, sim, goals: list, scenes, perceive, goal_embedding, seed: int,
                      program: bool = False) -> ActionReader:
    """Fit R on ``goals`` (a bank's training goals, made by actions): each goal's oracle replayed on
    ``scenes`` from its start (evaluate.episodes.OraclePath), every step's state perceived;
    ``goal_embedding(goal)`` is the goal input: E(g), or with ``program`` E(g) joined with the read
    program's parameters (finetune.action_input = "program+embedding")."""
    from softgpt_cli.evaluate.episodes import OraclePath

    T, K = sim.horizon, perceive.n_nodes
    table = program_record(task, sim) if program else None
    paths = [OraclePath(task, sim, g) for g in goals if g.oracle_actions(task, sim) is not None]
    scenes.run(paths)
    X = np.stack([features(perceive(s["points"])["eps"], goal_embedding(p.goal), s["pose"], t, T, K, table)
                  for p in paths for t, s in enumerate(p.states)])
    Y = np.stack([s["action"] for p in paths for s in p.states]).astype(np.float64)
    probe, found = fit_reader(X, Y, seed)
    return ActionReader(probe, T, K, {"goals": len(paths), "rows": int(len(X)), "cv": found}, table)
