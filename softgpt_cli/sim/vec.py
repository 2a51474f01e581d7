"""B scenes stepping together: ``make_vec_env`` (a gymnasium VectorEnv) and episodes run over it.

B > 1 runs a pool of one-thread worker processes (gymnasium's AsyncVectorEnv, started with
"spawn": a forked Taichi runtime is not safe), one scene each; B = 1 runs the scene in this
process on all cores (SyncVectorEnv: no worker, no copy through pipes). Why processes and not
a batched engine with a scene axis: README.md.

Seeding is per scene, as for one environment: ``reset(seed=[s_0, ..., s_{B-1}])`` starts
scene i exactly as ``DoughEnv.reset(seed=s_i)`` would. On the CPU the engine's results do not
depend on the thread count, so the same seeds give the same data whatever B (tested).

The stages do not drive the vector env by hand: :class:`Scenes` runs a list of
:class:`Episode` objects on the B scenes, stepping them together. Each episode brings its
scene's seed and reset options (a goal, a start state), picks its actions and records what it
sees; episodes end at different times (a blow-up or a stage's own stop ends one early), and a
scene whose episode ended starts the next one in the list at once (a scene with none left waits,
unstepped). Autoreset is disabled: a new episode starts only when the runner resets it.
"""
from __future__ import annotations

import contextlib
import dataclasses
import functools

import gymnasium
import numpy as np

from softgpt_cli import world
from softgpt_cli.sim.config import SimConfig


def _make_scene(task_or_cell, sim: SimConfig, device: str, threads: int, env_kw=None):
    import multiprocessing
    import signal

    from softgpt_cli.sim.env import DoughEnv
    from softgpt_cli.sim.goals import make_task_env

    if multiprocessing.parent_process() is not None:  # a worker: Ctrl-C is the stage's to handle
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # (blocked until here: sigint_blocked)
    else:  # this process's own scene, or the one gymnasium's AsyncVectorEnv makes here to read the spaces from:
        threads = sim.threads  # on this process's Taichi as it is (a restart would kill its twins: solve.polish)

    sim = dataclasses.replace(sim, threads=threads)
    if isinstance(task_or_cell, str):
        env = make_task_env(task_or_cell, sim, device, **(env_kw or {}))
    else:
        tool, shape = task_or_cell
        env = DoughEnv(tool, shape, sim, target="initial", device=device)
    return Scene(env)


def make_vec_env(task_or_cell, B: int, sim: SimConfig | None = None, device: str = "cpu", **env_kw):
    """``B`` scenes of a task (its goal-conditioned env; ``env_kw``: make_task_env's goals, split)
    or of a (tool, shape) cell (target "initial"). Autoreset is disabled."""
    from gymnasium.vector import AutoresetMode

    sim = sim or SimConfig()
    if isinstance(task_or_cell, str):
        world.get_task(task_or_cell)
    else:
        world.check_pair(*task_or_cell)
    check_envs(B)
    mode = AutoresetMode.DISABLED
    if B == 1:
        fn = functools.partial(_make_scene, task_or_cell, sim, device, sim.threads, env_kw)
        return gymnasium.vector.SyncVectorEnv([fn], autoreset_mode=mode)
    fns = [functools.partial(_make_scene, task_or_cell, sim, device, 1, env_kw) for _ in range(B)]
    with sigint_blocked():  # the workers inherit the mask: a terminal's Ctrl-C reaches this process only
        return gymnasium.vector.AsyncVectorEnv(fns, context="spawn", daemon=True, autoreset_mode=mode)


@contextlib.contextmanager
def sigint_blocked():
    """SIGINT blocked in this thread for the block: processes started in it start with it blocked
    (a signal mask survives fork and exec) until their scene ignores it (:func:`_make_scene`),
    so Ctrl-C in a terminal, which goes to the whole process group, never interrupts a scene
    worker halfway. The stage stops its workers itself (:meth:`Scenes.close`); a Ctrl-C that
    lands inside the block is delivered at its end."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    from multiprocessing import resource_tracker

    # The pool's queues start multiprocessing's resource tracker on first use, and starting it
    # unblocks SIGINT in this thread (resource_tracker.py): start it before blocking.
    resource_tracker.ensure_running()
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


def check_envs(B: int) -> int:
    """``B`` if it is a valid number of scenes in parallel, else a UserError."""
    if B < 1:
        from softgpt_cli.errors import UserError

        raise UserError(f"--envs must be at least 1, got {B}")
    return B


class Scene(gymnasium.Wrapper):
    """One of the B scenes: its own reset options and an idle flag, both set with ``set_attr``.

    A vector reset gives every scene the same options and a vector step steps every scene; a
    run of episodes needs each scene's own options (its goal) and lets a finished scene wait
    without stepping (a blown-up DoughEnv refuses to step again)."""

    def __init__(self, env):
        super().__init__(env)
        self.next_options = None  # merged into the next reset's options, then cleared
        self.idle = False
        self._obs = _blank(env.observation_space)

    def reset(self, *, seed=None, options=None):
        options = {**(options or {}), **(self.next_options or {})} or None
        self.next_options = None
        self._obs, info = self.env.reset(seed=seed, options=options)
        return self._obs, info

    def step(self, action):
        if self.idle:
            return self._obs, 0.0, False, False, {}
        out = self.env.step(action)
        self._obs = out[0]
        return out


def _blank(space):
    """Zeros shaped like an observation of ``space`` (what an idle scene that never ran shows)."""
    if hasattr(space, "spaces") and isinstance(space.spaces, dict):
        return {k: _blank(s) for k, s in space.spaces.items()}
    return np.zeros(space.shape, space.dtype)


class Episode:
    """One episode to run on one of the scenes; a stage subclasses it.

    ``seed`` and ``options`` start its scene (``reset(seed=..., options=...)``); ``reads`` names
    scene methods (``particles``, ``pose``) whose values ``start`` and ``record`` get in ``extra``,
    ``start_reads`` those only ``start`` gets.
    The episode is over when the env ends it (terminated: a blow-up or a goal; truncated: the
    horizon) or when ``record`` returns True.
    """

    reads: tuple[str, ...] = ()
    start_reads: tuple[str, ...] = ()
    """Read at the start only (with ``reads``): what does not change during the episode."""

    def __init__(self, seed: int | None, options: dict | None = None):
        self.seed, self.options = seed, options

    def start(self, obs: dict, info: dict, extra: dict) -> None:
        """The scene's first observation."""

    def act(self, obs: dict, t: int) -> np.ndarray:
        raise NotImplementedError

    def record(self, obs: dict, reward: float, terminated: bool, truncated: bool, info: dict,
               extra: dict) -> bool:
        """One step's outcome; True ends the episode here."""
        return False


class Scenes:
    """B scenes running :class:`Episode` lists, stepped together (see the module docstring)."""

    def __init__(self, task_or_cell, B: int, sim: SimConfig | None = None, device: str = "cpu", **env_kw):
        self.vec = make_vec_env(task_or_cell, B, sim, device, **env_kw)
        self.B = B
        self._idle = [False] * B

    def run(self, episodes: list[Episode], on_step=None) -> None:
        """Run ``episodes`` in order on the B scenes; ``on_step(episode)`` after each of an episode's steps.

        A scene whose episode ends takes the next one at once (the others go on stepping), so
        episodes that end early (a blow-up, a stage's own stop) keep no core waiting. An episode's
        data depends only on its own seed, options and actions, not on its scene or start time."""
        queue = list(episodes)[::-1]  # pop() takes the next in order
        slots: list[Episode | None] = [None] * self.B
        obs, steps = [None] * self.B, [0] * self.B
        self._refill(slots, queue, obs, steps)
        while any(ep is not None for ep in slots):
            live = [i for i, ep in enumerate(slots) if ep is not None]
            actions = np.zeros((self.B, *self.vec.single_action_space.shape), np.float32)
            for i in live:
                actions[i] = slots[i].act(obs[i], steps[i])
            out, rewards, terminated, truncated, infos = self.vec.step(actions)
            extra = self._read(slots)
            for i in live:
                obs[i], steps[i] = _row(out, i), steps[i] + 1
                stop = slots[i].record(obs[i], float(rewards[i]), bool(terminated[i]), bool(truncated[i]),
                                       _info(infos, i), extra[i])
                ep = slots[i]
                if stop or terminated[i] or truncated[i]:
                    slots[i] = None
                if on_step is not None:
                    on_step(ep)
            self._refill(slots, queue, obs, steps)

    def _refill(self, slots: list, queue: list, obs: list, steps: list) -> None:
        """Start the next queued episodes on the free scenes; the scenes left without one wait."""
        fresh = []
        for i, ep in enumerate(slots):
            if ep is None and queue:
                slots[i], steps[i] = queue.pop(), 0
                fresh.append(i)
        if fresh:
            mask = np.zeros(self.B, bool)
            mask[fresh] = True
            self.vec.set_attr("next_options", [slots[i].options if mask[i] else None for i in range(self.B)])
            first, infos = self.vec.reset(seed=[slots[i].seed if mask[i] else None for i in range(self.B)],
                                          options=None if mask.all() else {"reset_mask": mask})
            extra = self._read([slots[i] if mask[i] else None for i in range(self.B)], start=True)
            for i in fresh:
                obs[i] = _row(first, i)
                slots[i].start(obs[i], _info(infos, i), extra[i])
        self._set_idle([ep is None for ep in slots])

    def _set_idle(self, idle) -> None:
        idle = [bool(x) for x in idle]
        if idle != self._idle:  # one round trip to the workers, only when a scene starts or stops waiting
            self.vec.set_attr("idle", idle)
            self._idle = idle

    def _read(self, slots: list[Episode | None], start: bool = False) -> list[dict]:
        """What each slot's episode ``reads`` (at its ``start``: and ``start_reads``) from its scene
        (an empty dict for an empty slot); one round trip to the workers per name."""
        wanted = [None if ep is None else ep.reads + (ep.start_reads if start else ()) for ep in slots]
        names = sorted({r for w in wanted if w is not None for r in w})
        values = {name: self.vec.call(name) for name in names}
        # in-process scenes return their own arrays
        copy = lambda v: v.copy() if isinstance(v, np.ndarray) else v  # noqa: E731
        return [{name: copy(values[name][i]) for name in w} if w is not None else {}
                for i, w in enumerate(wanted)]

    def call(self, name: str, *args) -> tuple:
        """``name(*args)`` on every scene (e.g. an attribute such as the tool)."""
        return self.vec.call(name, *args)

    def close(self, terminate: bool = False) -> None:
        """Close the scenes. ``terminate`` (after an error or Ctrl-C) stops the workers at once: the
        step they were taking is dropped (its episodes' round is rerun on resume), and a reply the
        stage was reading when it was interrupted may be half read, so a polite close could wait
        for it forever. The workers never see the Ctrl-C themselves (:func:`sigint_blocked`)."""
        import warnings

        with warnings.catch_warnings():  # gymnasium warns that a pending step is dropped: that is the point
            warnings.filterwarnings("ignore", message=".*while waiting for a pending call")
            self.vec.close(terminate=terminate)

    def __enter__(self) -> "Scenes":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(terminate=exc_type is not None)


def _row(obs, i: int):
    """Scene i's observation out of the batched one."""
    return {k: _row(v, i) for k, v in obs.items()} if isinstance(obs, dict) else obs[i]


def _info(infos: dict, i: int) -> dict:
    """Scene i's info dict out of the vector env's batched one (keys it had, plain Python scalars)."""
    out = {}
    for k, v in infos.items():
        if k.startswith("_") or not infos.get("_" + k, np.ones(i + 1, bool))[i]:
            continue
        x = _info(v, i) if isinstance(v, dict) else v[i]
        out[k] = x.item() if isinstance(x, np.generic) else x
    return out
