"""Goal banks: per task, goals made at the run's own sim settings, and the env that samples them.

A goal is the final state of the task's program (``programs.program``) with parameters
drawn at random in ``programs.PARAM_RANGES``, run from an initial shape of the
training distribution (the env's randomised reset). It keeps its initial state, its
program parameters and actions, and the bank keeps the sim settings that made it,
so an episode can start from the goal's own start (the oracle reaches it by
construction) and a bank made with other settings is refused.

Training and test goals come from disjoint seeds (:func:`goal_seed`). The bank file
is a ``goals`` file (datasets/FORMAT.md, 1.2) written and read by
``softgpt_cli.dataformat``. Making a bank (resumable, B goals at a time on parallel
scenes) is ``sim/banks.py``. Bank files live in ``datasets/goals/TASK.h5`` by default
(``$SOFTGPT_GOALS`` moves the folder); ``softgpt make-goals`` makes them.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import gymnasium
import numpy as np

from softgpt_cli import seeds, world
from softgpt_cli.console import warn
from softgpt_cli.errors import UserError

SPLITS = ("train", "test")


def goals_dir() -> Path:
    """Where goal banks live: ``$SOFTGPT_GOALS``, else datasets/goals beside the package."""
    import os
    env = os.environ.get("SOFTGPT_GOALS")
    return Path(env) if env else Path(__file__).resolve().parents[2] / "datasets" / "goals"


def bank_path(task: str, directory: Path | None = None) -> Path:
    """The task's goal bank file in ``directory`` (default :func:`goals_dir`)."""
    return (directory or goals_dir()) / f"{world.get_task(task).name}.h5"


def bank_or_default(task: str, goals: Path | None) -> Path:
    """The goal bank given, else the task's default file (:func:`bank_path`)."""
    return Path(goals) if goals is not None else bank_path(task)


GOAL_SURFACE_SEED = 0
"""Seed of the surface resampling of a goal (E(g) is encoded once per goal)."""


def goal_cloud(particles: np.ndarray, sim_cfg) -> np.ndarray:
    """Surface cloud (P, 3) of a goal state's particles, resampled like an observation (what E(g) encodes)."""
    from softgpt_cli.sim.surface import surface_points
    return surface_points(particles, sim_cfg.surface_points, sim_cfg.alpha, np.random.default_rng(GOAL_SURFACE_SEED))


def goal_points(goal, sim_cfg) -> np.ndarray:
    """Surface cloud (P, 3) of a goal's state (:func:`goal_cloud` of its particles)."""
    return goal_cloud(goal.particles, sim_cfg)
UNCHECKED = ("deterministic", "threads", "surface_points", "alpha", "tracked_surface", "randomize")
"""Sim fields that do not change the physics of a goal's program (not compared between bank and env)."""


def goal_seed(split: str, seed: int, index: int) -> int:
    """A goal's seed: one stream per split (softgpt_cli/seeds.py: disjoint from every other)."""
    return seeds.seed(f"goal-{split}", seed=seed, index=index)


def task_sim(task: str, sim_cfg):
    """The sim settings of the task's episodes (its yield stress)."""
    return dataclasses.replace(sim_cfg, yield_stress=world.get_task(task).yield_stress)


def sim_settings(task: str, sim_cfg) -> dict:
    """What a bank and an env must agree on: the task's sim settings less UNCHECKED."""
    d = dataclasses.asdict(task_sim(task, sim_cfg))
    return {k: v for k, v in d.items() if k not in UNCHECKED}


@dataclass
class Goal:
    split: str
    index: int
    seed: int
    params: dict
    """The program parameters that made it (programs.program)."""
    initial_particles: np.ndarray
    initial_pose: np.ndarray
    particles: np.ndarray
    """The goal state: final particles of the program (an imported goal: its shape as particles)."""
    grid: int = 64
    source: dict | None = None
    """The file a goal came from: an imported goal's shape file (banks.import_goals: file name, sha256, how
    it was filled and normalised) or a demonstration's demos file (banks.demo_goals: file, sha256, episode);
    None for a program's goal. An imported goal has no program (``params`` is empty), hence no oracle."""
    actions: np.ndarray | None = None
    """(T, A) the env actions that made the goal from its start (format 1.5): their replay is its oracle.
    None for an imported goal, and for a goal of an older bank (its oracle is then its program)."""
    made: str = "program"
    """What made it: "program" (its program's actions), "perturbed" (those with noise, goals.source), "demo"
    (a demonstration's actions, ``make-goals --demos``) or "imported" (a shape file: no actions)."""
    _target: object = None

    @property
    def target(self):
        """The goal as a metrics Target (made on first use)."""
        if self._target is None:
            from softgpt_cli.sim.metrics import Target
            self._target = Target.from_particles(self.particles, self.grid, f"{self.split} goal {self.index}")
        return self._target

    @property
    def imported(self) -> bool:
        """A shape file's goal: no actions made it, so it has no oracle."""
        return self.made == "imported"

    @property
    def label(self) -> str:
        """``split/index``, with the file name of a goal from a file (a shape, a demonstration)."""
        return f"{self.split}/{self.index}" + (f" ({self.source['file']})" if self.source else "")

    def oracle_actions(self, task: str, sim_cfg) -> list[np.ndarray] | None:
        """The actions that reach the goal from its start (the oracle): the stored ones, else (a bank older
        than 1.5) its program's; None for an imported goal."""
        if self.actions is not None:
            return [a.copy() for a in np.asarray(self.actions, np.float32)]
        if self.imported or not self.params:
            return None
        from softgpt_cli.sim.programs import scripted_actions
        return scripted_actions(task, sim_cfg, self.params)

    def record(self) -> dict:
        return {k: getattr(self, k) for k in ("split", "index", "seed", "params", "initial_particles",
                                               "initial_pose", "particles", "source", "actions", "made")}


@dataclass
class GoalBank:
    task: str
    settings: dict
    """Task, sim settings (sim_settings), goal counts, bank seed and program version."""
    goals: list[Goal]
    path: Path | None = None

    def split(self, name: str) -> list[Goal]:
        return [g for g in self.goals if g.split == name]

    def check_sim(self, sim_cfg) -> None:
        """Refuse an env whose sim settings differ from the bank's, in one line."""
        want = sim_settings(self.task, sim_cfg)
        have = self.settings["sim"]
        diff = [f"{k} {have.get(k)!r} vs {want.get(k)!r}" for k in sorted(set(want) | set(have))
                if have.get(k) != want.get(k)]
        if diff:
            where = f"{str(self.path)!r}" if self.path else "the goal bank"
            raise UserError(f"{where} was made with other sim settings than this run's ({'; '.join(diff[:4])}"
                            f"{'; ...' if len(diff) > 4 else ''}); make one for these settings with "
                            f"softgpt make-goals --task {self.task} and the same recipe/--set options")


def bank_settings(task: str, recipe, seed: int) -> dict:
    from softgpt_cli.sim.programs import PROGRAM_VERSION
    g = recipe.goals
    source = {"source": g.source} | ({"noise": g.noise, "noise_share": g.noise_share} if g.source == "perturbed"
                                     else {})
    return {"seeds": seeds.VERSION, "task": world.get_task(task).name, "sim": sim_settings(task, recipe.sim),
            "train": g.train, "test": g.test, "seed": seed, "program_version": PROGRAM_VERSION, **source}


# ---------------------------------------------------------------- reading a bank (making one: sim/banks.py)
def read_bank(path: Path, task: str, sim_cfg=None) -> GoalBank:
    """The task's goal bank from ``path``; with ``sim_cfg``, refused unless made with those settings."""
    from softgpt_cli import dataformat as fmt

    path = Path(path)
    if not path.exists():
        raise UserError(f"goal file {str(path)!r} does not exist; make it with: softgpt make-goals --task {task} "
                        f"(with the run's recipe)")
    d = fmt.read_bank_record(path)
    if d["task"] != world.get_task(task).name:
        raise UserError(f"{str(path)!r} holds goals of {d['task']!r}, not {task!r}")
    if not d["complete"]:
        raise UserError(f"{str(path)!r} is an unfinished goal bank; rerun softgpt make-goals --task {task}")
    grid = d["settings"]["sim"].get("grid", 64)
    goals = [Goal(grid=grid, **g) for g in d["goals"]]
    bank = GoalBank(d["task"], d["settings"], goals, path)
    if sim_cfg is not None:
        bank.check_sim(sim_cfg)
    return bank


# ---------------------------------------------------------------- the goal-conditioned env
class GoalEnv(gymnasium.Env):
    """A task's DoughEnv whose episodes are (start, goal) pairs of a goal bank.

    ``reset(seed)`` draws a goal of ``split`` from the seed (``options={"goal": Goal}``
    picks one) and starts from the goal's own initial state, with the goal as target.
    Everything else is the inner DoughEnv's public API (step, particles, pose, ...). An env of
    its own, not a gymnasium Wrapper: it is what the task ids make (``unwrapped`` is itself, so
    gymnasium's checker checks the goal-conditioned episodes).
    """

    def __init__(self, task: str, sim_cfg, bank: GoalBank | Path | str | None = None, device: str = "cpu",
                 split: str = "train", **kw):
        from softgpt_cli.sim.env import DoughEnv

        t = world.get_task(task)
        cfg = task_sim(task, sim_cfg)
        if not isinstance(bank, GoalBank):
            bank = read_bank(Path(bank) if bank is not None else bank_path(t.name), t.name)
        bank.check_sim(cfg)
        self.task, self.bank, self.split = t.name, bank, split
        self.goals = bank.split(split)
        if not self.goals:
            raise UserError(f"{str(bank.path)!r} holds no {split} goals")
        self.env = DoughEnv(t.tool, t.shape, cfg, target="initial", device=device, **kw)
        self.observation_space, self.action_space = self.env.observation_space, self.env.action_space
        self.metadata, self.render_mode = self.env.metadata, self.env.render_mode
        self.goal: Goal | None = None
        self._warned = False

    def __getattr__(self, name):
        if name.startswith("_") or name == "env":
            raise AttributeError(name)
        return getattr(self.env, name)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)  # np_random: default_rng(seed) for a seed, else the stream goes on
        options = dict(options or {})
        goal = options.pop("goal", None)
        if goal is None:
            goal = self.goals[int(self.np_random.integers(len(self.goals)))]
        self.goal = goal
        # The goal's own start: its seed's settled shape, deformation gradient included, so that
        # the goal's program reproduces the goal (the stored positions alone would start at F = I:
        # an unsettled dough that sags, and scattered pieces that relax differently).
        obs, info = self.env.reset(seed=seed, options={**options, "start_seed": goal.seed,
                                                       "pose": goal.initial_pose, "target": goal.target})
        if np.abs(self.env.particles() - goal.initial_particles).max() > 1e-5:  # other engine or code version
            if not self._warned:
                warn(f"the goals of {str(self.bank.path)!r} do not start where their seeds start here; "
                     f"episodes start from the stored positions (unsettled)")
                self._warned = True
            obs, info = self.env.reset(seed=seed, options={**options, "particles": goal.initial_particles,
                                                           "pose": goal.initial_pose, "target": goal.target})
        return obs, info | {"goal": f"{goal.split}/{goal.index}"}

    def step(self, action):
        return self.env.step(action)

    def render(self):
        return self.env.render()

    def close(self):
        self.env.close()


def make_task_env(task: str, sim=None, device: str = "cpu", goals=None, split: str = "train", **kw) -> GoalEnv:
    """The environment of one of the paper's tasks: its yield stress, episodes drawn from a goal bank
    (``goals``: a GoalBank or its file, default datasets/goals/TASK.h5). The gymnasium ids
    ``softgpt/{Rolling,Cutting,Gathering,Shaping}-v0`` make it through ``sim.banks.make_id_env``,
    which finds or makes a bank for the env's settings when none is given."""
    from softgpt_cli.sim.config import SimConfig
    return GoalEnv(task, SimConfig() if sim is None else sim, goals, device, split, **kw)

