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
"""
from __future__ import annotations

import numpy as np

from softgpt_cli.errors import UserError


class ActionPrior:
    """``env_action(t, a)`` (numpy) and ``env_action_t(time, a)`` (torch, time = t/T) of a policy action."""

    def __init__(self, task: str, sim_cfg, scale: float):
        from softgpt_cli.sim.programs import scripted_actions
        from softgpt_cli.world import get_task, get_tool
        self.scale, self.T = float(scale), int(sim_cfg.horizon)
        table = np.zeros((self.T + 1, get_tool(get_task(task).tool).action_dim), np.float32)  # no-ops after it
        if self.scale > 0:
            try:
                program = scripted_actions(task, sim_cfg)
            except UserError as e:
                raise UserError(f"finetune.residual puts the policy on the task's default program, but {e}; "
                                f"or set finetune.residual=0 (the paper's policy)") from None
            table[:len(program)] = program
        self.table = table
        self._torch = {}

    def env_action(self, t: int, a: np.ndarray) -> np.ndarray:
        """The env's action at step t for the policy's action a (A,)."""
        if self.scale == 0:
            return a
        return np.clip(self.table[min(int(t), self.T)] + self.scale * np.asarray(a, np.float32), -1, 1)

    def env_action_t(self, time, a):
        """The same for a batch: time (B, 1) = t/T, a (B, A) -> (B, A), differentiable in a."""
        if self.scale == 0:
            return a
        import torch
        if a.device not in self._torch:
            self._torch[a.device] = torch.as_tensor(self.table, device=a.device)
        idx = (time.squeeze(-1) * self.T).round().long().clamp(0, self.T)
        return (self._torch[a.device][idx] + self.scale * a).clamp(-1, 1)

    def project(self, program: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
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
        policy, env, carry = np.zeros((self.T, A), np.float32), np.zeros((self.T, A), np.float32), np.zeros(A)
        for t in range(self.T):
            w = want[t] + carry
            a = np.clip(w, -1, 1) if self.scale == 0 else np.clip((w - self.table[t]) / self.scale, -1, 1)
            policy[t] = a
            env[t] = self.env_action(t, a.astype(np.float32))
            carry = w - env[t]
        return policy, env
