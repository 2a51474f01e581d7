"""Hindsight goal relabelling (Andrychowicz et al. 2017, the "future" strategy) of a real episode.

A real episode reached states s_1..s_n on its way to its goal. Each relabelled copy stores
the same transitions again, the row of step t against a goal drawn from the states the
episode reached after it (s_t' with t < t' <= n, the final state among them), so every
episode teaches about more goals than the one it was given (``finetune.relabel`` sets the
share of such rows). The reward is the one the env would have given for that goal: the
env's reward is the drop of PlasticineLab's loss (sim/metrics.py), whose contact term does
not depend on the goal, so r' = r - (drop of the shape loss against the real goal) + (its
drop against the new one), the shape loss computed from the states' particles exactly as
the env computes it. The goal input of a new goal is the run's own (finetune/goal_input.py)
of s_t' against the episode's start, as for a bank goal.

Under a closed-loop prior (finetune.prior = "actions") the env's action is R(x_t) + s a, and R reads
the goal: a row relabelled to another goal keeps the env's action, so its stored action becomes
(env action - R(x_t for the new goal)) / s. Where that leaves [-1, 1] (the policy could not have
taken that env action under the new goal) the row is left out of the copy.
"""
from __future__ import annotations

import numpy as np

from softgpt_cli.sim.metrics import LOSS_WEIGHTS, Target, mass_grid, particle_mass


def shape_loss(mass: np.ndarray, target: Target) -> float:
    """The goal-dependent part of PlasticineLab's loss: 10 density + 10 SDF (sim.metrics.measure)."""
    density = float(np.abs(mass - target.mass).sum(dtype=np.float64))
    sdf = float((target.sdf * mass).sum(dtype=np.float64))
    return LOSS_WEIGHTS["density"] * density + LOSS_WEIGHTS["sdf"] * sdf


def env_target(particles: np.ndarray, sim) -> Target:
    """A state as the env holds a goal: its mass grid, rescaled to the scene's particle mass."""
    return Target.from_particles(particles, sim.grid).rescaled(sim.n_particles * particle_mass(sim.grid))


class Relabeller:
    """``rows(steps, particles, goal_target, rng, copies)``: the relabelled replay rows of one episode.

    ``goal_input(goal_particles, start_particles)`` encodes a goal; the observation's goal part
    lies at ``[latent_dim, latent_dim + goal_dim)``."""

    def __init__(self, goal_input, latent_dim: int, goal_dim: int, sim, prior=None):
        self.goal_input, self.F, self.G, self.sim = goal_input, latent_dim, goal_dim, sim
        self.prior = prior if prior is not None and prior.closed_loop else None  # finetune.prior.ActionPrior
        self.dropped = 0  # rows of the last episode a closed-loop prior could not take under their new goal

    def _action(self, o: np.ndarray, a: np.ndarray, g: np.ndarray, t: int):
        """The stored action of row (o, a) under the new goal input ``g``: the same env action (None where
        the policy's range cannot reach it)."""
        if self.prior is None:
            return a
        F, G = self.F, self.G
        eps, old, pose = o[:F], o[F:F + G], o[F + G:-1]
        env = self.prior.env_action(t, a, old, eps, pose)
        base = self.prior.env_action(t, np.zeros_like(a), g, eps, pose)
        new = (env - base) / self.prior.scale
        if np.abs(new).max() > 1 + 1e-4:
            return None
        return np.clip(new, -1, 1).astype(np.float32)

    def _with_goal(self, o: np.ndarray, g: np.ndarray) -> np.ndarray:
        out = o.copy()
        out[self.F:self.F + self.G] = g
        return out

    def rows(self, steps: list[tuple], particles: list[np.ndarray], goal_target: Target,
             rng: np.random.Generator, copies: int) -> list[list[tuple]]:
        """``copies`` relabelled copies of ``steps`` (the episode's replay rows (o, a, r, o2, done, link,
        link2, t), s_0..s_n in ``particles``), each a list of rows in step order."""
        n = len(steps)
        self.dropped = 0
        if n == 0 or copies == 0:
            return []
        masses = [mass_grid(p, self.sim.grid) for p in particles]  # as the env splats them
        old = [shape_loss(m, goal_target) for m in masses]
        targets, goals, losses = {}, {}, {}
        out = []
        for _ in range(copies):
            rows = []
            for (o, a, r, o2, done, link, link2, t) in steps:
                k = int(rng.integers(t + 1, n + 1))  # a state reached after this step: s_k, k in (t, n]
                if k not in targets:
                    targets[k] = env_target(particles[k], self.sim)
                    goals[k] = np.asarray(self.goal_input(particles[k], particles[0]), np.float32)
                    losses[k] = [shape_loss(m, targets[k]) for m in masses]
                new = losses[k]
                r2 = r - (old[t] - old[t + 1]) + (new[t] - new[t + 1])
                a2 = self._action(o, a, goals[k], t)
                if a2 is None:
                    self.dropped += 1
                    continue
                rows.append((self._with_goal(o, goals[k]), a2, float(r2), self._with_goal(o2, goals[k]), done,
                             link, link2, t))
            out.append(rows)
        return out
