"""Making goal banks (``softgpt make-goals``): each goal is a program episode on a scene.

A goal (sim/goals.py) is the final state of the task's program (``programs.program``) with
parameters drawn at random, run from a randomised start. The goals are independent
episodes, so B scenes make them B at a time (sim/vec.py); each goal draws its start from its
goal seed and its parameters from its own generator, so a bank does not depend on B.
Resumable: the file is rewritten after each batch and a rerun with the same settings
continues it.
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from softgpt_cli import seeds, world
from softgpt_cli.errors import UserError
from softgpt_cli.sim.config import GoalConfig, SimConfig
from softgpt_cli.sim.goals import Goal, bank_path, bank_settings, goal_seed, sim_settings, task_sim
from softgpt_cli.sim.vec import Episode, Scenes, check_envs
from softgpt_cli.tools.base import FLOOR_BOUND


class GoalAttempt(Episode):
    """One attempt at a goal: a randomised start from the goal's seed, the program with parameters
    drawn from the goal's own generator (after a blow-up the next attempt draws new ones), with
    noise on its actions for goals.source = "perturbed" (from the same generator). The goal keeps
    the actions it was made with."""

    reads = ("particles", "pose")

    def __init__(self, task: str, sim_cfg, split: str, seed: int, index: int, rng: np.random.Generator,
                 goals: GoalConfig = GoalConfig()):
        from softgpt_cli.sim.programs import ActionPolicy, draw_params, perturbed_actions, scripted_actions

        super().__init__(goal_seed(split, seed, index))
        self.split, self.index, self.grid, self.made = split, index, sim_cfg.grid, goals.source
        self.params = draw_params(task, rng)
        actions = scripted_actions(task, sim_cfg, self.params)
        if goals.source == "perturbed":
            actions = perturbed_actions(actions, rng, goals.noise, goals.noise_share)
        self.policy = ActionPolicy(actions, world.get_tool(world.get_task(task).tool).action_dim)
        self.blown = False

    def start(self, obs, info, extra) -> None:
        self.frames = [(extra["particles"], np.asarray(extra["pose"], np.float32))]
        self.actions = []

    def act(self, obs, t: int) -> np.ndarray:
        a = self.policy.act(obs, t)
        self.actions.append(a)
        return a

    def record(self, obs, reward, terminated, truncated, info, extra) -> bool:
        if info["blowup"]:
            self.blown = True
            return True
        self.frames.append((extra["particles"], extra["pose"]))
        return False

    def goal(self) -> Goal:
        (start, pose0), (final, _) = self.frames[0], self.frames[-1]
        return Goal(self.split, self.index, self.seed, self.params, start, pose0, final, self.grid,
                    actions=np.stack(self.actions).astype(np.float32), made=self.made)


def run_goals(scenes: Scenes, task: str, sim_cfg, seed: int, todo: list[tuple[str, int]],
              attempts: int = 3, goals: GoalConfig = GoalConfig()) -> list[tuple[Goal, list]]:
    """The goals ``todo`` ((split, index) pairs) on ``scenes``, in order: (goal, frames (particles, pose))."""
    rngs = {key: seeds.child(goal_seed(key[0], seed, key[1]), "params") for key in todo}
    done: dict = {}
    for _ in range(attempts):
        tries = [GoalAttempt(task, sim_cfg, sp, seed, i, rngs[(sp, i)], goals)
                 for sp, i in todo if (sp, i) not in done]
        if not tries:
            break
        scenes.run(tries)
        done.update({(ep.split, ep.index): (ep.goal(), ep.frames) for ep in tries if not ep.blown})
    missing = [key for key in todo if key not in done]
    if missing:
        raise RuntimeError(f"the {task} program blew the simulation up {attempts} times for goal "
                           f"{missing[0][0]} {missing[0][1]}")
    return [done[key] for key in todo]


def make_bank(path: Path, task: str, recipe, seed: int = 0, device: str = "cpu", picture: bool = True,
              envs: int = 1) -> Path:
    """Make (or continue) the task's goal bank at ``recipe.sim`` and write it to ``path``;
    ``envs`` scenes make goals in parallel (the goals do not depend on it)."""
    from softgpt_cli import dataformat as fmt
    from softgpt_cli.console import Console

    check_envs(envs)
    t = world.get_task(task)
    settings = bank_settings(task, recipe, seed)
    path = Path(path)
    done: list[Goal] = []
    if path.exists():
        try:
            old = fmt.read_bank_record(path)
        except UserError:
            old = None  # an old or foreign file: made anew
        if old is not None and old["settings"] == settings:
            if old["complete"]:
                return path
            done = [Goal(grid=recipe.sim.grid, **g) for g in old["goals"]]
        elif old is not None and old["complete"] and old["settings"].get("source", "program") != recipe.goals.source:
            raise UserError(f"{str(path)!r} holds a finished bank of {old['settings'].get('source', 'program')} goals; "
                            f"make the {recipe.goals.source} goals into another folder (-o), or delete it first")
    want = [(sp, i) for sp, n in (("train", recipe.goals.train), ("test", recipe.goals.test)) for i in range(n)]
    have = {(g.split, g.index) for g in done}
    todo = [key for key in want if key not in have]
    cfg = task_sim(task, recipe.sim)
    first = None
    if todo:
        B = min(envs, len(todo))
        with Scenes((t.tool, t.shape), B, cfg, device) as scenes, Console.progress() as progress:
            bar = progress.add_task(f"goals {t.name}", total=len(want), completed=len(have))
            for k in range(0, len(todo), B):
                made = run_goals(scenes, t.name, cfg, seed, todo[k:k + B], goals=recipe.goals)
                first = first or made[0]
                done += [goal for goal, _ in made]
                fmt.write_bank(path, t.name, settings, [g.record() for g in done], recipe.to_json(), seed,
                               complete=len(done) == len(want))  # rewritten per batch: a kill loses B goals
                progress.update(bar, completed=len(done))
    if picture and first:
        from softgpt_cli.sim.render import render_sequence
        goal, frames = first
        render_sequence(frames, t.tool, path.with_suffix(".png"),
                        [f"{task} {goal.split} goal {goal.index}, t={i}" for i in range(len(frames))])
    return path


# ---------------------------------------------------------------- the gymnasium ids' banks
def make_id_env(task: str, sim=None, device: str = "cpu", goals=None, split: str = "train", **kw):
    """What the gymnasium ids make: ``make_task_env``, with :func:`default_bank`'s bank when no
    ``goals`` are given, so ``gymnasium.make(id)`` works on a fresh clone, with or without ``sim=``."""
    from softgpt_cli.sim.goals import make_task_env

    sim = SimConfig() if sim is None else sim
    return make_task_env(task, sim, device, default_bank(task, sim, device) if goals is None else goals, split, **kw)


ID_GOALS = GoalConfig(train=8, test=4)
"""The goal counts of a gymnasium id's own bank: made in seconds on first use (12 program runs, about
15 s on 2 cores), where a recipe's default bank (96 + 16) takes minutes."""


@dataclass(frozen=True)
class BankRecipe:
    """What :func:`make_bank` reads of a recipe, for an env that has none: sim and goal settings."""
    sim: SimConfig
    goals: GoalConfig = ID_GOALS

    def to_json(self) -> str:
        return json.dumps({"sim": asdict(self.sim), "goals": asdict(self.goals)}, sort_keys=True)


def default_bank(task: str, sim_cfg, device: str = "cpu") -> Path:
    """The bank an env uses when none is given: datasets/goals/TASK.h5 if it was made at these sim
    settings, else one made for them on first use (ID_GOALS: 8 + 4 goals, bank seed 0) and cached
    under ``$SOFTGPT_CACHE`` (default ~/.cache/softgpt) by a hash of the settings."""
    import hashlib

    from softgpt_cli.console import log

    name = world.get_task(task).name
    recipe = BankRecipe(sim_cfg)
    key = hashlib.sha256(json.dumps(bank_settings(name, recipe, 0), sort_keys=True).encode()).hexdigest()[:12]
    cached = _cache_dir() / f"{name}-{key}.h5"
    for path in (bank_path(name), cached):
        if path.exists() and _made_for(path, name, sim_cfg):
            return path
    cached.parent.mkdir(parents=True, exist_ok=True)
    log(f"making the {name} goal bank for these sim settings once ({recipe.goals.train} train + "
        f"{recipe.goals.test} test goals), cached in {str(cached)!r}")
    return make_bank(cached, name, recipe, 0, device, picture=False)


def _made_for(path: Path, task: str, sim_cfg) -> bool:
    """Whether the bank at ``path`` is a finished one of ``task`` at these sim settings (its
    attributes only: the goals are read once, by the env)."""
    from softgpt_cli import dataformat as fmt
    try:
        with fmt.Dataset(path, "goals") as ds:
            attrs = ds.f.attrs
            return (attrs.get("task") == task and bool(attrs.get("complete"))
                    and ds.settings().get("sim") == sim_settings(task, sim_cfg))
    except UserError:  # an old or foreign file: not this env's
        return False


def _cache_dir() -> Path:
    import os
    env = os.environ.get("SOFTGPT_CACHE")
    base = Path(env) if env else Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "softgpt"
    return base / "goals"


# ---------------------------------------------------------------- imported goals (make-goals --from)
def import_goals(path: Path, task: str, recipe, files: list[Path], align: bool = False, seed: int = 0,
                 device: str = "cpu", picture: bool = True) -> list[Goal]:
    """Add the shapes in ``files`` (sim/shape_files.py) to the task's bank at ``path`` as test goals.

    Each imported goal takes the next test index and that index's goal seed, so it starts from a
    randomised start like a program's test goal; its shape gets the start's volume and is put on
    the floor at the start's centre. Every file is read, filled and fitted before anything is
    written (a bad one leaves the bank as it was); a bank that is not there yet (or unfinished)
    is then made (finished) first, and the bank is rewritten once, atomically, with the new goals
    added. A finished bank at this run's sim settings takes imports whatever its goal counts and
    seed. A file already imported the same way (same sha256 and ``align``) is not added twice.
    Returns the goals added."""
    from gymnasium.utils import seeding

    from softgpt_cli import dataformat as fmt
    from softgpt_cli.sim.shape_files import check_fit, fill, normalise, read_solid
    from softgpt_cli.sim.shapes import start_shape

    t = world.get_task(task)
    path = Path(path)
    settings, seed, finished, old, index = _adding_to(path, t.name, recipe, seed)
    cfg = task_sim(t.name, recipe.sim)
    tool = world.make_tool(t.tool, floor_y=FLOOR_BOUND / cfg.grid)
    have = {(g["source"]["sha256"], g["source"]["normalisation"]["align"]) for g in old if g["made"] == "imported"}
    made = []
    for f in files:
        digest = fmt.file_sha256(f) if Path(f).is_file() else ""
        if (digest, align) in have:  # imported already (a missing file has no digest: read_solid says so)
            continue
        solid = read_solid(Path(f))
        s = goal_seed("test", seed, index)
        start, volume = start_shape(t.shape, cfg.n_particles, seeding.np_random(s)[0], cfg.randomize, tool.floor_y)
        lo, hi = start.min(0), start.max(0)
        points, source_volume = fill(solid, cfg.n_particles, seeds.child(s, "import"), str(f))
        particles, norm = normalise(points, source_volume, volume, ((lo[0] + hi[0]) / 2, (lo[2] + hi[2]) / 2),
                                    tool.floor_y, align)
        check_fit(particles, tool, str(f))
        source = {"file": Path(f).name, "path": str(f), "sha256": digest, "kind": solid.kind, "fill": solid.fill,
                  "normalisation": norm}
        made.append(Goal("test", index, s, {}, start, np.zeros(0, np.float32), particles, cfg.grid, source,
                         made="imported"))
        have.add((digest, align))
        index += 1
    if not made:
        return []

    def settle(env):
        for g in made:  # the start as the env settles it, and the tool's pose there: what a GoalEnv starts from
            env.reset(seed=g.seed, options={"start_seed": g.seed})
            g.initial_particles, g.initial_pose = env.particles(), env.pose().astype(np.float32)
    return _add_test_goals(path, t.name, recipe, settings, seed, finished, made, device, picture, "imported", settle)


def demo_goals(path: Path, task: str, recipe, demos: Path, seed: int = 0, device: str = "cpu",
               picture: bool = True) -> list[Goal]:
    """Add the final states of the demonstrations in ``demos`` (a demos file: ``demos record`` from a
    person's poses, or ``demos make``) to the task's bank at ``path`` as test goals made by actions: each
    keeps its demonstration's start seed, first pose and actions, so its oracle is their replay. As
    :func:`import_goals`: the bank is made (finished) first if need be, rewritten once, and a
    demonstration already added (same file sha256 and episode) is not added twice. Returns the goals added."""
    from softgpt_cli import dataformat as fmt
    from softgpt_cli.demos.record import demo_goal, read_demos

    t = world.get_task(task)
    path = Path(path)
    settings, seed, finished, old, index = _adding_to(path, t.name, recipe, seed)
    digest = fmt.file_sha256(demos) if Path(demos).is_file() else ""
    have = {(g["source"]["sha256"], g["source"]["episode"]) for g in old if g["made"] == "demo"}
    made = []
    for d in read_demos(Path(demos), t.name, recipe.sim):  # a missing or foreign file: one line
        if (digest, d["key"]) in have:
            continue
        g = demo_goal(d, recipe.sim)
        g.split, g.index = "test", index
        g.source = {"file": Path(demos).name, "path": str(demos), "sha256": digest, "episode": d["key"],
                    "kind": d["source"].get("kind", "poses")}
        made.append(g)
        index += 1
    return _add_test_goals(path, t.name, recipe, settings, seed, finished, made, device, picture, "demos")


def _add_test_goals(path: Path, task: str, recipe, settings: dict, seed: int, finished: bool, made: list[Goal],
                    device: str, picture: bool, what: str, settle=None) -> list[Goal]:
    """Write ``made`` into the bank at ``path`` beside its goals, once, atomically (the bank made or
    finished first if need be); ``settle(env)`` fills in the new goals' starts on the task's env."""
    from softgpt_cli import dataformat as fmt
    if not made:
        return []
    t = world.get_task(task)
    cfg = task_sim(t.name, recipe.sim)
    if not finished:
        make_bank(path, t.name, recipe, seed, device, picture=picture)  # made or finished first
    goals = [Goal(grid=cfg.grid, **g) for g in fmt.read_bank_record(path)["goals"]]
    if settle is not None:
        from softgpt_cli.sim.env import DoughEnv
        env = DoughEnv(t.tool, t.shape, cfg, target="initial", device=device)
        try:
            settle(env)
        finally:
            env.close()
    fmt.write_bank(path, t.name, settings, [g.record() for g in goals + made], recipe.to_json(), seed, complete=True)
    if picture:
        from softgpt_cli.sim.render import render_sequence
        render_sequence([(g.particles, None) for g in made[:5]], None, path.with_name(f"{path.stem}_{what}.png"),
                        [f"{g.split}/{g.index}: {g.source['file']}" for g in made[:5]])
    return made


def _adding_to(path: Path, task: str, recipe, seed: int) -> tuple[dict, int, bool, list[dict], int]:
    """What test goals added to the bank at ``path`` go with: (its settings, its seed, whether it is
    finished, its goal records, the next test index). A finished bank keeps its own settings and seed;
    one not made yet (or unfinished) gets the recipe's, and the added goals come after its test goals."""
    settings = bank_settings(task, recipe, seed)
    record = _bank_for_import(path, settings)
    finished = record is not None and record["complete"]
    if finished:
        settings, seed = record["settings"], record["settings"].get("seed", seed)
    old = record["goals"] if record is not None else []
    index = max([-1 if finished else recipe.goals.test - 1] + [g["index"] for g in old if g["split"] == "test"]) + 1
    return settings, seed, finished, old, index


def _bank_for_import(path: Path, settings: dict) -> dict | None:
    """The bank at ``path`` that imports add to (None when there is none yet). Refused: a bank at other
    sim settings, and an unfinished one of other settings (make-goals would make it anew, dropping
    what it holds)."""
    from softgpt_cli import dataformat as fmt
    if not path.exists():
        return None
    old = fmt.read_bank_record(path)
    have = old["settings"]
    keys = ["sim"] if old["complete"] else sorted(set(settings) | set(have))
    diff = [k for k in keys if settings.get(k) != have.get(k)]
    if diff:
        raise UserError(f"{str(path)!r} was made with other settings ({', '.join(diff)}); import with the recipe "
                        f"{'' if old['complete'] else 'and --seed '}it was made with, or into another folder with -o")
    return old


def shape_in_copy(out_dir: Path, task: str, recipe, bank: Path, goal_file: Path, seed: int = 0,
                  device: str = "cpu") -> tuple[Path, set[str]]:
    """One shape file as a test goal of a copy of ``bank`` in ``out_dir`` (``goals.h5``, made once), as
    ``plan --goal`` and ``solve --goal`` take it: (the copy, the labels of that shape's goals). A missing,
    empty or unreadable shape, and a missing bank or one of other sim settings, are refused before
    anything is written."""
    import shutil

    from softgpt_cli import dataformat as fmt
    from softgpt_cli.sim.goals import read_bank
    from softgpt_cli.sim.shape_files import read_solid
    read_solid(Path(goal_file))
    read_bank(bank, task, recipe.sim)
    out_dir.mkdir(parents=True, exist_ok=True)
    copy = out_dir / "goals.h5"
    if not copy.exists():
        tmp = copy.with_suffix(".h5.part")
        shutil.copyfile(bank, tmp)
        tmp.replace(copy)
    import_goals(copy, task, recipe, [goal_file], seed=seed, device=device, picture=False)
    digest = fmt.file_sha256(goal_file)
    return copy, {g.label for g in read_bank(copy, task).split("test")
                  if g.imported and g.source.get("sha256") == digest}
