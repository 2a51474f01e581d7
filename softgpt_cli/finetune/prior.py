"""The action prior under a finetuned policy: none (the paper), or the task's default program.

With ``finetune.residual`` = s > 0 the policy learns a residual on top of the task's default
program (residual policy learning: Silver et al. 2018, Johannink et al. 2019): at step t the
env gets clip(program_t + s a, -1, 1), where a in [-1, 1]^A is the policy's own action. The
replay buffer, the critics and the actor see only a; the env, the thinking rollouts (through
the pose the env would reach) and ``softgpt evaluate`` all map a through the same prior, so a
policy is evaluated exactly as it was trained. The program is open loop and t/T is in the
observation, so Q(o, a) stays a function of what the policy sees.

s = 0 is the paper's policy (recipes/paper.toml): the env gets a unchanged. The default is
s = 0.25 (finetune.residual says why).

With ``finetune.prior = "reader"`` the program under the residual is the goal's own program as
the goal reader reads it (finetune/reader.py): the policy's goal input g is the program's
parameters scaled to [-1, 1], and every task program is affine in its parameters, so the
prior's table is base + J p(g), per episode. Q(o, a) stays a function of what the policy sees:
g is in its observation.
"""
from __future__ import annotations

import numpy as np

from softgpt_cli.errors import UserError


def program_affine(task: str, sim_cfg, T: int):
    """The task's program as an affine function of its parameters p (sim.programs.PARAM_RANGES):
    (keys, lo (P,), hi (P,), base (T + 1, A), J (P, T + 1, A)), its table being base + sum_k p_k J_k;
    J is None where the program is not affine at these settings (checked at the corners: an action
    scale that splits a step)."""
    from softgpt_cli.sim.programs import PARAM_RANGES, program_table
    from softgpt_cli.world import get_task
    name = get_task(task).name
    keys = list(PARAM_RANGES[name])
    lo = np.array([PARAM_RANGES[name][k][0] for k in keys], np.float32)
    hi = np.array([PARAM_RANGES[name][k][1] for k in keys], np.float32)

    def table(p):
        return program_table(name, sim_cfg, dict(zip(keys, map(float, p))), rows=T + 1)
    base = table(np.zeros(len(keys)))
    J = np.stack([table(np.eye(len(keys))[k]) - base for k in range(len(keys))])  # (P, T+1, A)
    for p in (lo, hi, (lo + hi) / 2):
        if not np.allclose(table(p), base + np.tensordot(p, J, 1), atol=1e-5):
            return keys, lo, hi, base.astype(np.float32), None
    return keys, lo, hi, base.astype(np.float32), J.astype(np.float32)


def program_rows(lo, hi, base, J, q, idx):
    """Rows ``idx`` of the program's table for parameters q in [-1, 1] over [lo, hi] (:func:`program_affine`'s
    arrays), in numpy or torch alike: base[idx] + sum_k p_k J_k[idx], p = lo + (q + 1) / 2 (hi - lo).
    q (P,) with an int or a slice, or a batch q (B, P) with idx (B,)."""
    p = lo + (q + 1) / 2 * (hi - lo)
    return base[idx] + (p[..., :, None] * J[:, idx].swapaxes(0, -2)).sum(-2)


class ActionPrior:
    """``env_action(t, a)`` (numpy) and ``env_action_t(time, a)`` (torch, time = t/T) of a policy action."""

    def __init__(self, task: str, sim_cfg, scale: float, program: str = "default"):
        from softgpt_cli.sim.programs import program_table
        from softgpt_cli.world import get_task, get_tool
        self.scale, self.T, self.program = float(scale), int(sim_cfg.horizon), program
        table = np.zeros((self.T + 1, get_tool(get_task(task).tool).action_dim), np.float32)  # no-ops after it
        if self.scale > 0:
            try:
                table = program_table(task, sim_cfg, rows=self.T + 1)
            except UserError as e:
                raise UserError(f"finetune.residual puts the policy on the task's default program, but {e}; "
                                f"or set finetune.residual=0 (the paper's policy)") from None
        self.table = table
        self.J = self.lo = self.hi = None  # reader prior: table(g) = table + sum_k p_k(g) J_k, p in [lo, hi]
        self.reader = None  # actions prior: the action reader (finetune/action_reader.py), attached once fitted
        if self.program == "reader" and self.scale > 0:
            self._reader_program(task, sim_cfg)
        elif self.program == "actions":
            self.table = np.zeros_like(self.table)  # the base is R(x_t), read at every step
        elif self.program != "default":
            raise UserError(f"finetune.prior must be 'default', 'reader' or 'actions', got {self.program!r}")
        self._torch = {}

    @property
    def closed_loop(self) -> bool:
        """Whether the base depends on the state (finetune.prior = "actions"): the callers give eps and pose."""
        return self.program == "actions" and self.scale > 0

    def _reader_program(self, task: str, sim_cfg) -> None:
        self.keys, self.lo, self.hi, self.table, self.J = program_affine(task, sim_cfg, self.T)
        if self.J is None:
            raise UserError(f"finetune.prior = 'reader' needs the {task} program to take one action per step "
                            f"at these sim settings (its action scales split some steps); use prior 'default'")

    def table_for(self, goal=None) -> np.ndarray:
        """(T + 1, A) the program under the residual, for the episode's goal input (the reader prior's)."""
        if self.J is None:
            return self.table
        q = np.asarray(goal, np.float32)[:len(self.keys)]
        return program_rows(self.lo, self.hi, self.table, self.J, q, slice(None))

    def env_action(self, t: int, a: np.ndarray, goal=None, eps=None, pose=None) -> np.ndarray:
        """The env's action at step t for the policy's action a (A,) (``goal``: the episode's goal input;
        ``eps``, ``pose``: the state's latent and tool pose, which a closed-loop prior reads)."""
        if self.scale == 0:
            return a
        if self.closed_loop:
            base = self.reader(eps, goal, pose, t) if t < self.T else np.zeros_like(self.table[0])
            return np.clip(base + self.scale * np.asarray(a, np.float32), -1, 1)
        return np.clip(self.table_for(goal)[min(int(t), self.T)] + self.scale * np.asarray(a, np.float32), -1, 1)

    def env_action_t(self, time, a, goal=None, eps=None, pose=None):
        """The same for a batch: time (B, 1) = t/T, a (B, A), goal (B, G) (eps (B, F), pose (B, D) for a
        closed-loop prior) -> (B, A), differentiable in a."""
        if self.scale == 0:
            return a
        import torch
        if self.closed_loop:
            inside = (time < 1 - 0.5 / self.T).to(a.dtype)  # no base after the episode's last step
            return (self.reader.torch(eps, goal, pose, time) * inside + self.scale * a).clamp(-1, 1)
        if a.device not in self._torch:
            self._torch[a.device] = [None if x is None else torch.as_tensor(x, device=a.device)
                                     for x in (self.table, self.J, self.lo, self.hi)]
        table, J, lo, hi = self._torch[a.device]
        idx = (time.squeeze(-1) * self.T).round().long().clamp(0, self.T)
        base = table[idx] if J is None else program_rows(lo, hi, table, J, goal[..., :len(self.keys)], idx)
        return (base + self.scale * a).clamp(-1, 1)

    def project(self, program: list[np.ndarray], goal=None) -> tuple[np.ndarray, np.ndarray]:
        """A program's env actions projected onto what a policy on this prior can take: the
        in-class ceiling (issue #35). Returns the policy's actions (T, A) and the env's (T, A).

        At step t the policy takes a_t = clip((want_t - program_default_t) / s, -1, 1), with
        want_t the program's step plus whatever earlier steps could not reach (carried on,
        as a policy that observes its tool pose could learn); the env gets clip(default_t +
        s a_t, -1, 1). With s = 0 the policy's action goes to the env as it is (clipped)."""
        A = self.table.shape[1]
        want = np.zeros((self.T, A), np.float64)
        steps = np.asarray(program, np.float64).reshape(-1, A)[:self.T]
        want[:len(steps)] = steps
        table = self.table_for(goal)
        policy, env, carry = np.zeros((self.T, A), np.float32), np.zeros((self.T, A), np.float32), np.zeros(A)
        for t in range(self.T):
            w = want[t] + carry
            a = np.clip(w, -1, 1) if self.scale == 0 else np.clip((w - table[t]) / self.scale, -1, 1)
            policy[t] = a
            env[t] = self.env_action(t, a.astype(np.float32), goal)
            carry = w - env[t]
        return policy, env
