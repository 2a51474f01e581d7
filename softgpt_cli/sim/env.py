"""Gymnasium environments: the dough, one tool, a target; pose-driven stepping through LQT.

One agent action (gymnasium ``step``) = one recorded frame:

    action a in [-1, 1]^A  ->  next pose (tool semantics, per-dimension scale, workspace clip)
    LQT plans ``lqt_points`` poses from the current pose and velocity to it
    each planned pose drives one environment step (``substeps`` MPM substeps)

Observation: {"points": surface point cloud (P,3), "pose": tool pose (D,)}.
Reward, per action (it telescopes to PlasticineLab's L(s_0) - L(s_T) over an episode):

    goal target:        r_t = L(s_{t-1}) - L(s_t)           (L = 10 density + 10 SDF + contact)
    target "initial":   r_t = dC_t - d(contact)_t,  C = 10 density + 10 SDF against the
                        initial state: how much the dough changed, with the contact term
                        still pulling the tool towards the dough (explore uses this).

Ids ``softgpt/Rolling-v0`` etc. are registered on import of this module
(``gymnasium.make("softgpt_cli.sim.env:softgpt/Rolling-v0")`` imports it for you).
"""
from __future__ import annotations

import hashlib
from collections import OrderedDict

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding

from softgpt_cli import world
from softgpt_cli.sim import lqt
from softgpt_cli.sim.config import SimConfig
from softgpt_cli.sim.metrics import LOSS_WEIGHTS, Target, Tracker, particle_mass
from softgpt_cli.sim.shapes import make_shape
from softgpt_cli.sim.surface import surface_points


class DoughEnv(gymnasium.Env):
    """Dough + one tool; ``target`` is "initial", a :class:`Target` or a task name."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(self, tool: str, shape: str, sim: SimConfig = SimConfig(), target="initial",
                 device: str = "cpu", render_mode: str | None = None):
        from softgpt_cli.sim.engine import MPMSimulator, init_taichi

        world.check_pair(tool, shape)
        self.tool_name, self.shape, self.cfg, self.device = tool, shape, sim, device
        self.render_mode = render_mode
        init_taichi(device, sim.deterministic, sim.threads)
        self.sim = MPMSimulator(sim, tool)
        self.tool = self.sim.tool
        self.max_steps = sim.horizon
        self.scale = self.tool.action_scale(sim.move_scale, sim.rotate_scale, sim.gap_scale)
        self._target = self._resolve_target(target)
        spec = world.get_tool(tool)
        self.action_space = spaces.Box(-1.0, 1.0, (spec.action_dim,), np.float32)
        self.observation_space = spaces.Dict({
            "points": spaces.Box(0.0, 1.0, (sim.surface_points, 3), np.float32),
            "pose": spaces.Box(*self.tool.pose_bounds(), dtype=np.float32),
        })
        self.t = 0
        self._plan_v = np.zeros(self.tool.plan_dim)
        self._blown = False
        self.tracker: Tracker | None = None
        self._film, self._film_frames = False, []
        self.shape_params: dict = {}

    def _resolve_target(self, target):
        if isinstance(target, Target):
            return target.rescaled(self.cfg.n_particles * particle_mass(self.cfg.grid))
        if target == "initial":
            return "initial"
        raise ValueError(f"target must be 'initial' or a Target, not {target!r}; a task's goals: "
                         f"sim.goals.make_task_env")

    # ---------------------------------------------------------------- gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """New episode: shape from the seed (randomised when sim.randomize), tool near the dough.

        The shape settles under gravity first (``sim.settle_time``; settled shapes are cached
        per start shape and settings), so a zero action does not change it.
        options: {"particles": (n,3)} and/or {"pose": (D,)} start from a given state (as given: unsettled);
        {"start_seed": s} starts from the settled shape that ``reset(seed=s)`` starts from (a goal's
        start, deformation included); {"target": Target} sets the target from this episode on
        (goal banks: sim/goals.py); {"clearance": c} starts the tool c above (or around) the dough
        instead of the tool's default gap; {"film": True} keeps the dough and the tool at every LQT point of
        each step (:meth:`film_frames`: ``sim.lqt_points`` frames per step, for videos).
        """
        super().reset(seed=seed)
        options = options or {}
        if options.get("target") is not None:
            self._target = self._resolve_target(options["target"])
        particles = options.get("particles")
        if particles is None:
            start = options.get("start_seed")
            rng = self.np_random if start is None else seeding.np_random(int(start))[0]
            particles = make_shape(self.shape, self.cfg.n_particles, rng, self.cfg.randomize,
                                   floor_y=self.tool.floor_y)
            particles = np.asarray(particles, np.float32)
            rest = settled(self.sim, particles)
        else:
            particles = np.asarray(particles, np.float32)
            rest = None
        pose = options.get("pose")
        self.sim.set_tool_pose(self.sim.tool_pose())
        if rest is None:
            self.sim.reset(particles)
        else:
            particles = rest["x"]
            self.sim.reset(particles, rest["F"], rest["Vr"])
        gap = {} if options.get("clearance") is None else {"clearance": float(options["clearance"])}
        pose = self.tool.initial_pose(particles, **gap) if pose is None else np.asarray(pose, float)
        self.sim.set_tool_pose(pose)
        self._priority = self.np_random.random(len(particles))  # tracked surface: ranks for the episode
        self.t, self._blown = 0, False
        self._film, self._film_frames = bool(options.get("film", False)), []
        self._plan_v = np.zeros(self.tool.plan_dim)
        target = Target.from_particles(particles, self.cfg.grid, "initial") if self._target == "initial" \
            else self._target
        self.tracker = Tracker(target, particles, *self._tool_args())
        lo, hi = particles.min(0), particles.max(0)
        self.shape_params = {"shape": self.shape, "centre": ((lo + hi) / 2).tolist(), "extent": (hi - lo).tolist()}
        self._last = self.tracker.initial
        info = dict(self._last, contact=False, blowup=False, t=0)
        return self._obs(particles), info

    def step(self, action):
        """Turn ``action`` into the next pose and go there (see :meth:`step_pose`)."""
        action = np.clip(np.asarray(action, dtype=np.float64).reshape(-1), -1.0, 1.0)
        return self.step_pose(self.tool.next_pose(self.sim.tool_pose(), action, self.scale))

    def step_pose(self, goal):
        """Lower-level step: plan ``lqt_points`` LQT poses to the explicit tool pose ``goal`` and run them."""
        if self._blown:
            raise RuntimeError("the simulation blew up; call reset() before stepping again")
        ref = self.sim.tool_pose()
        dt_env = self.cfg.step_time
        pos, vel = lqt.plan(self.tool.to_plan(ref, ref), self._plan_v, self.tool.to_plan(goal, ref),
                            self.cfg.lqt_points, dt_env)
        self.sim.take_contact()
        self._film_frames = []
        for x in pos:
            self.sim.step_to(self.tool.from_plan(x, ref))
            if self._film:
                self._film_frames.append((self.sim.particles(), self.sim.tool_pose().astype(np.float32)))
        self._plan_v = vel[-1]
        contact = self.sim.take_contact()
        particles = self.sim.particles()
        self.t += 1
        v = self.sim.velocities()
        # Faster than a cell per substep breaks MPM (CFL): treat as a blow-up too.
        cfl = self.cfg.grid ** -1 / self.cfg.substep
        blowup = not (np.isfinite(particles).all() and np.isfinite(v).all()) or float(np.abs(v).max()) > cfl
        if blowup:
            self._blown = True
            info = dict(self._last, contact=contact, blowup=True, t=self.t)
            return self._empty_obs(), 0.0, True, False, info
        m = self.tracker.measure(particles, *self._tool_args())
        reward = self._reward(self._last, m)
        self._last = m
        info = dict(m, contact=contact, blowup=False, t=self.t)
        return self._obs(particles), reward, False, self.t >= self.max_steps, info

    def _reward(self, before: dict, after: dict) -> float:
        if self._target != "initial":
            return float(before["loss"] - after["loss"])
        w = LOSS_WEIGHTS

        def change(m):
            return w["density"] * m["density_loss"] + w["sdf"] * m["sdf_loss"] - w["contact"] * m["contact_loss"]
        return float(change(after) - change(before))

    def _tool_args(self):
        pose = self.sim.tool_pose()
        centres, _ = self.tool.prim_poses(pose)
        return centres, (lambda pts: self.tool.sdf(pose, pts))

    def _obs(self, particles: np.ndarray) -> dict:
        if self.cfg.tracked_surface:
            pts = surface_points(particles, self.cfg.surface_points, self.cfg.alpha, self.np_random,
                                 priority=self._priority)
        else:
            pts = surface_points(particles, self.cfg.surface_points, self.cfg.alpha, self.np_random)
        return {"points": np.clip(pts, 0.0, 1.0), "pose": self.sim.tool_pose().astype(np.float32)}

    def _empty_obs(self) -> dict:
        return {"points": np.zeros((self.cfg.surface_points, 3), np.float32),
                "pose": self.sim.tool_pose().astype(np.float32)}

    # ---------------------------------------------------------------- extras
    def particles(self) -> np.ndarray:
        """The full particle positions (n,3) float32."""
        return self.sim.particles()

    def film_frames(self) -> list:
        """The last step's (particles, pose) at each of its LQT points, with reset option "film" (else [])."""
        return self._film_frames

    def state(self) -> dict:
        """The full particle state: x, v, C (APIC) and F (deformation gradient), numpy arrays."""
        return self.sim.state()

    def pose(self) -> np.ndarray:
        """The tool pose (D,)."""
        return self.sim.tool_pose()

    @property
    def target(self) -> Target | None:
        return self.tracker.target if self.tracker else None

    def render(self, path=None):
        """Write a PNG to ``path``, or return an RGB array when no path is given."""
        from softgpt_cli.sim.render import render_array, render_state

        if path is None:
            return render_array(self.particles(), self.tool_name, self.pose())
        return render_state(self.particles(), self.tool_name, self.pose(), path, f"t = {self.t}")

    def close(self):
        self.sim.close()


_SETTLED: "OrderedDict[str, dict]" = OrderedDict()
"""Settled rest states by start shape and settings (most recent last)."""
SETTLED_CACHE = 64
"""Rest states kept per process (~0.1 MB each at the cpu preset)."""


def settled(sim, particles: np.ndarray) -> dict | None:
    """The rest state (x, F, Vr) ``particles`` settle to in ``sim`` (cached); None when settle_time is 0."""
    cfg = sim.cfg
    if cfg.settle_time <= 0:
        return None
    keys = ("grid", "substep", "settle_time", "E", "nu", "yield_stress", "gravity", "floor_friction")
    h = hashlib.sha1(particles.tobytes())
    h.update(repr([getattr(cfg, k) for k in keys]).encode())
    key = h.hexdigest()
    if key not in _SETTLED:
        sim.reset(particles)
        _SETTLED[key] = sim.settle(cfg.settle_time)
        while len(_SETTLED) > SETTLED_CACHE:
            _SETTLED.popitem(last=False)
    _SETTLED.move_to_end(key)
    return _SETTLED[key]


def env_id(task: str) -> str:
    """Registered gymnasium id of a task, e.g. softgpt/Rolling-v0."""
    return f"softgpt/{task.capitalize()}-v0"


def register_envs() -> None:
    """Register one gymnasium id per task (idempotent)."""
    for task in world.TASKS:
        if env_id(task) not in gymnasium.registry:
            gymnasium.register(env_id(task), entry_point="softgpt_cli.sim.banks:make_id_env",
                               kwargs={"task": task}, disable_env_checker=False)


register_envs()
