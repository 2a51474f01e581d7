"""What the policy sees of its goal (issue #35): the paper's E(g), or the goal against the start.

The paper conditions the policy on E(g), the pre-trained encoder's embedding of the goal's
skeleton. A probe (benchmarks/goal_probe.py, docs/results/learn/) found that it barely tells
goals apart: where to cut, where to press, how far to roll are close to invisible in it. The
alternatives here compare the goal with the episode's start on the metric's own mass grid
(``sim.metrics.mass_grid``, the grid the score is computed on), so they show what the episode
must change, and where:

* ``embedding``: E(g) (the paper's; seen pooled or per node as ``finetune.policy_input`` says);
* ``height``: the goal's height map seen from above (the top occupied node of each column),
  average-pooled to ``cells`` x ``cells``;
* ``height-diff``: the goal's height map minus the start's;
* ``views-diff``: the goal's mass minus the start's, summed along each axis (three views:
  from above, from the front, from the side), average-pooled to ``cells`` x ``cells`` each;
* ``moments``: where the mass went, to a fraction of a grid cell: of the goal's mass minus the
  start's, the share that moved and the centroid and spread of the mass gained and of the mass
  lost, and the goal's own centroid and extent (5th, 50th, 95th percentile per axis of its
  particles) relative to the start's, with covariances (37 numbers, :func:`moments`);
* ``profiles``: the goal's particle histogram along each axis minus the start's (3 x 64 numbers).

Each is computed once per episode, from the goal and the episode's real start: thinking,
which has no mass grid for its imagined states, reads the same numbers at every imagined
step, as it reads E(g). Values are in units of the workspace (heights) or of a full column
of the dough's mass spread over a view, so one scale fits every task.
"""
from __future__ import annotations

import numpy as np

from softgpt_cli.errors import UserError
from softgpt_cli.sim.metrics import mass_views, pool_cells

GOAL_INPUTS = ("embedding", "height", "height-diff", "views-diff", "moments", "profiles")
"""The goal inputs ``finetune.goal_input`` may name."""


def height_map(particles: np.ndarray, grid: int) -> np.ndarray:
    """(g, g) height of the top occupied node of each (x, z) column, in workspace units (0: empty)."""
    from softgpt_cli.sim.metrics import mass_grid, occupancy
    occ = occupancy(mass_grid(particles, grid))  # (x, y, z)
    top = grid - np.argmax(occ[:, ::-1, :], axis=1)  # first occupied node from above, + 1
    return np.where(occ.any(1), top, 0).astype(np.float32) / grid


_UPPER = np.triu_indices(3)


def _weighted(w: np.ndarray, coords: np.ndarray, centre: np.ndarray) -> list[np.ndarray]:
    """Centroid (relative to ``centre``) and covariance (its 6 upper entries) of ``coords`` weighted by ``w``."""
    total = w.sum()
    if total <= 0:
        return [np.zeros(3), np.zeros(6)]
    c = (w[:, None] * coords).sum(0) / total
    x = coords - c
    cov = (w[:, None, None] * x[:, :, None] * x[:, None, :]).sum(0) / total
    return [c - centre, cov[_UPPER]]


def moments(goal: np.ndarray, start: np.ndarray, grid: int) -> np.ndarray:
    """(37,) where the mass went: the moved share of the mass; centroid and covariance of the mass
    gained and of the mass lost (on the mass grid, centroids relative to the start's centroid);
    the goal particles' percentiles 5/50/95 per axis, centroid and covariance minus the start's.
    Workspace units, to a fraction of a cell; the covariances see turns (a yaw) that centroids miss."""
    from softgpt_cli.sim.metrics import mass_grid
    goal, start = np.asarray(goal, np.float64), np.asarray(start, np.float64)
    mg, ms = mass_grid(goal, grid).astype(np.float64), mass_grid(start, grid).astype(np.float64)
    coords = np.stack(np.meshgrid(*[np.arange(grid) / grid] * 3, indexing="ij"), -1).reshape(-1, 3)
    d = (mg - ms).reshape(-1)
    centre = start.mean(0)
    moved = np.abs(d).sum() / (2 * ms.sum())
    q = [5, 50, 95]
    spread = np.percentile(goal, q, axis=0) - np.percentile(start, q, axis=0)  # (3, 3)
    cov = np.cov(goal.T)[_UPPER] - np.cov(start.T)[_UPPER]
    return np.concatenate([[moved], *_weighted(np.maximum(d, 0), coords, centre),
                           *_weighted(np.maximum(-d, 0), coords, centre), spread.reshape(-1),
                           goal.mean(0) - centre, cov]).astype(np.float32)


PROFILE_BINS = 64
"""Bins per axis of :func:`profiles` over the workspace [0, 1] (two per cell of the cpu preset's grid)."""


def profiles(goal: np.ndarray, start: np.ndarray) -> np.ndarray:
    """(3 x PROFILE_BINS,) the goal's particle histogram along x, y and z minus the start's, as shares of
    the particles: where along each axis mass was gained or lost (a cut's gap, a press's spread)."""
    edges = np.linspace(0.0, 1.0, PROFILE_BINS + 1)
    n = float(len(goal))
    return np.concatenate([np.histogram(goal[:, k], edges)[0] / n - np.histogram(start[:, k], edges)[0] / len(start)
                           for k in range(3)]).astype(np.float32)


def goal_features(kind: str, goal: np.ndarray, start: np.ndarray, grid: int, cells: int) -> np.ndarray:
    """The grid goal input ``kind`` (not ``embedding``: that is the encoder's) of a goal's particles
    against the episode's start particles, flat float32."""
    if kind == "height":
        out = pool_cells(height_map(goal, grid), cells)
    elif kind == "height-diff":
        out = pool_cells(height_map(goal, grid) - height_map(start, grid), cells)
    elif kind == "views-diff":
        out = pool_cells(mass_views(goal, grid) - mass_views(start, grid), cells)
    elif kind == "moments":
        out = moments(goal, start, grid)
    elif kind == "profiles":
        out = profiles(goal, start)
    else:
        raise UserError(f"unknown goal input {kind!r}; valid goal inputs: {', '.join(GOAL_INPUTS)}")
    return out.reshape(-1).astype(np.float32)


def feature_dim(kind: str, cells: int, latent_dim: int) -> int:
    """How many numbers the goal input ``kind`` has."""
    return {"embedding": latent_dim, "height": cells ** 2, "height-diff": cells ** 2,
            "views-diff": 3 * cells ** 2, "moments": 37, "profiles": 3 * PROFILE_BINS}[kind]


# ---------------------------------------------------------------- a run's goal input
class GoalInput:
    """What one run's policy sees of a goal: ``goal_input(goal_particles, start_particles)`` -> (dim,).

    ``kind`` "embedding" encodes the goal's surface cloud with ``perceive`` (E(g)); "reader" reads
    the goal's program parameters from its ``reader_input`` features with a fitted
    ``finetune.reader.Probe`` and gives them scaled to [-1, 1] over their ranges (``ranges``); the
    others are :func:`goal_features`. ``joined`` (a "reader" GoalInput, with "embedding") appends the
    read parameters to E(g): the action reader's "program+embedding" input (finetune/action_reader.py),
    ``extra`` numbers after E(g) that the networks see as they are. :meth:`record` and
    :meth:`from_record` keep it as arrays.
    """

    def __init__(self, kind: str, cells: int, grid: int, perceive=None, surface=None, reader=None,
                 reader_input: str = "moments", ranges: dict | None = None, reader_info: dict | None = None,
                 joined: "GoalInput | None" = None):
        if kind not in GOAL_INPUTS + ("reader",):
            raise UserError(f"finetune.goal_input must be one of {', '.join(GOAL_INPUTS + ('reader',))}, got {kind!r}")
        self.kind, self.cells, self.grid = kind, int(cells), int(grid)
        self.perceive, self.surface = perceive, surface  # embedding: goal particles -> cloud -> eps
        self.reader, self.reader_input, self.reader_info = reader, reader_input, reader_info or {}
        self.ranges = ranges or {}
        if kind == "reader":
            self.dim = len(self.ranges)
        else:
            self.dim = feature_dim(kind, self.cells, perceive.latent_dim if perceive is not None else 0)
        self.joined = joined
        self.extra = 0 if joined is None else joined.dim
        self.dim += self.extra

    @property
    def is_embedding(self) -> bool:
        return self.kind == "embedding"

    def features(self, goal: np.ndarray, start: np.ndarray) -> np.ndarray:
        """The reader's input features of a goal against its start."""
        return goal_features(self.reader_input, goal, start, self.grid, self.cells)

    @property
    def layout(self) -> tuple[int | None, int]:
        """(goal_dim, goal_extra) as the networks take them (finetune/agent.py): goal_dim None for E(g),
        which they pool like eps, with ``extra`` numbers after it; else all ``dim`` numbers as they are."""
        return (None if self.is_embedding else self.dim), self.extra

    def __call__(self, goal: np.ndarray, start: np.ndarray) -> np.ndarray:
        out = self._own(goal, start)
        return out if self.joined is None else np.concatenate([out, self.joined(goal, start)])

    def _own(self, goal: np.ndarray, start: np.ndarray) -> np.ndarray:
        if self.kind == "embedding":
            return self.perceive(self.surface(goal))["eps"]
        if self.kind == "reader":
            p = self.reader.predict(self.features(goal, start)[None])[0]
            lo, hi = (np.array([r[i] for r in self.ranges.values()]) for i in (0, 1))
            return (2 * (p - lo) / (hi - lo) - 1).astype(np.float32)
        return goal_features(self.kind, goal, start, self.grid, self.cells)

    def record(self) -> dict:
        return {"kind": self.kind, "cells": self.cells, "grid": self.grid, "reader_input": self.reader_input,
                "ranges": {k: list(v) for k, v in self.ranges.items()}, "reader_info": self.reader_info,
                "reader": None if self.reader is None else self.reader.state_dict(),
                "joined": None if self.joined is None else self.joined.record()}

    @classmethod
    def from_record(cls, d: dict, perceive=None, surface=None) -> "GoalInput":
        from softgpt_cli.finetune.reader import Probe
        reader = None if d.get("reader") is None else Probe.from_state(d["reader"])
        joined = None if d.get("joined") is None else cls.from_record(d["joined"], perceive, surface)
        return cls(d["kind"], d["cells"], d["grid"], perceive, surface, reader, d.get("reader_input", "moments"),
                   {k: tuple(v) for k, v in d.get("ranges", {}).items()}, d.get("reader_info"), joined)


def goal_surface(sim):
    """particles -> a goal's surface cloud (``sim.goals.goal_cloud`` at ``sim``: what E(g) encodes)."""
    import functools
    from softgpt_cli.sim.goals import goal_cloud
    return functools.partial(goal_cloud, sim_cfg=sim)


def reads_program(ft) -> bool:
    """Whether ``ft`` (a FinetuneConfig) fits the goal reader: as the goal input, or joined to E(g) for
    the action reader (finetune.action_input = "program+embedding")."""
    return ft.goal_input == "reader" or ft.action_input == "program+embedding"  # the latter only with prior "actions"


def check_training_goals(ft, n: int) -> None:
    """One UserError where the goal reader (:func:`reads_program`) would be fitted on fewer
    training goals (``n``) than its cross-validation needs."""
    from softgpt_cli.finetune.reader import MIN_GOALS
    if reads_program(ft) and n < MIN_GOALS:
        key = "goal_input = 'reader'" if ft.goal_input == "reader" else "action_input = 'program+embedding'"
        raise UserError(f"finetune.{key} fits the goal reader on the run's training goals, which are {n}; "
                        f"make a bank with at least {MIN_GOALS} (goals.train), or set finetune.goal_input = "
                        f"'embedding' and finetune.prior = 'default'")


def make_goal_input(ft, task: str, sim, train_goals: list, perceive, seed: int) -> GoalInput:
    """The goal input ``ft`` (a FinetuneConfig) asks for; the goal reader ("reader", or joined to E(g)
    with finetune.action_input = "program+embedding") is fitted on ``train_goals`` (the run's training
    goals: their features against their own starts, and their parameters)."""
    surface = goal_surface(sim)
    if not reads_program(ft):
        return GoalInput(ft.goal_input, ft.goal_cells, sim.grid, perceive, surface)
    from softgpt_cli.finetune.reader import fit_reader
    from softgpt_cli.sim.programs import PARAM_RANGES
    from softgpt_cli.world import get_task
    ranges = PARAM_RANGES[get_task(task).name]
    goals = [g for g in train_goals if not g.imported]
    check_training_goals(ft, len(goals))
    gi = GoalInput("reader", ft.goal_cells, sim.grid, perceive, surface, None, ft.reader_input, dict(ranges))
    X = np.stack([gi.features(g.particles, g.initial_particles) for g in goals])
    Y = np.array([[g.params[k] for k in ranges] for g in goals])
    gi.reader, found = fit_reader(X, Y, seed)
    gi.reader_info = {"goals": len(goals), "chosen": gi.reader.kind, **found}
    if ft.goal_input == "reader":
        return gi
    return GoalInput("embedding", ft.goal_cells, sim.grid, perceive, surface, joined=gi)
