"""The dough simulator: ``init_taichi`` and ``MPMSimulator`` (state, tool poses, stepping).

The physics is in kernels.py (P2G, grid update, G2P; PlasticineLab's MLS-MPM).
What makes it faster than the naive reference (benchmarks/sim_throughput.py):

  * the grid phases run only over the particles' bounding box of nodes;
  * the SVD is a two-sweep one-sided Jacobi warm-started from the previous
    substep's right singular vectors (F changes little in a substep): about 7x
    cheaper than ``ti.svd``, and more accurate;
  * on the CPU the particle-to-grid scatter is one serial loop of plain adds
    (float atomics are compare-and-swap loops on x86; the parallel splat was ten
    times slower). It also fixes the summation order, so CPU results do not
    depend on the thread count. On CUDA the scatter uses atomics, unless
    ``deterministic``.

Three kernel launches per substep: not six, because a Taichi launch costs ~50 us
on this CPU; not one, because Taichi's compile time grows faster than the kernel.
"""

import contextlib
import io
import os
import sys

os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "0")
os.environ.setdefault("TI_LOG_LEVEL", "warn")

import weakref  # noqa: E402

import numpy as np  # noqa: E402
import taichi as ti  # noqa: E402

from softgpt_cli.errors import UserError  # noqa: E402
from softgpt_cli.sim import kernels as K  # noqa: E402
from softgpt_cli.sim.config import SimConfig, lame  # noqa: E402
from softgpt_cli.quat import qconj, qexp, qlog, qmul  # noqa: E402
from softgpt_cli.tools.base import FLOOR_BOUND  # noqa: E402
from softgpt_cli.world import make_tool  # noqa: E402

SETTLED_SPEED = 2e-3
"""RMS particle speed (unit cube per second) under which the dough counts as settled:
it moves less than a hundredth of a cell in an action."""
_TAICHI: dict = {}
"""Settings of the live Taichi runtime and a generation counter (see init_taichi)."""


def init_taichi(device: str = "cpu", deterministic: bool = False, threads: int = 0) -> None:
    """Start Taichi once per process; call before making a simulator.

    ``device``: "cpu" (all cores, or ``threads``) or "cuda". ``deterministic`` forces
    one CPU thread (and the serial scatter on CUDA), so the same seed gives
    bit-identical states. A second call with the same settings is a no-op. A call
    with other settings restarts Taichi: simulators made before it raise
    RuntimeError when used, so make new ones.
    """
    if device not in ("cpu", "cuda", "gpu"):
        raise UserError(f"unknown device {device!r}; use 'cpu' or 'cuda'")
    device = "cuda" if device == "gpu" else device
    n_threads = 1 if deterministic else (threads or os.cpu_count() or 1)
    settings = (device, bool(deterministic), n_threads if device == "cpu" else 0)
    if _TAICHI.get("settings") == settings:
        return
    if "settings" in _TAICHI:
        K.clear_pool()
        ti.reset()
    kw = dict(default_fp=ti.f32, random_seed=0, offline_cache=True)
    from softgpt_cli.console import Console

    # ti.init prints "[Taichi] Starting on arch=..." to stdout: stderr under --verbose, else nowhere
    with contextlib.redirect_stdout(sys.stderr if Console.verbose() else io.StringIO()):
        if device == "cpu":
            ti.init(arch=ti.cpu, cpu_max_num_threads=n_threads, **kw)
        else:
            ti.init(arch=ti.cuda, **kw)
    if device == "cuda" and ti.lang.impl.current_cfg().arch != ti.cuda:  # Taichi fell back to the CPU
        _TAICHI.clear()
        raise UserError("--device cuda was asked for but CUDA is not available; use --device cpu")
    _TAICHI.update(settings=settings, generation=_TAICHI.get("generation", 0) + 1)


def _give_back(engine, generation: int) -> None:
    if _TAICHI.get("generation") == generation:  # engines of a restarted Taichi are dead
        K.release(engine)


@ti.data_oriented
class MPMSimulator:
    """The dough (particles), the grid and one tool, stepped by tool poses.

    The fields and kernels live in a pooled ``kernels.Engine``; several simulators
    (any particle counts) can live in one process, and a new one reuses the compiled
    engine of a closed or collected one with the same capacity, grid and tool.
    """

    def __init__(self, cfg: SimConfig, tool: str):
        if "settings" not in _TAICHI:
            init_taichi(deterministic=cfg.deterministic, threads=cfg.threads)
        self._generation = _TAICHI["generation"]
        assert FLOOR_BOUND == K.BOUND, "tools.FLOOR_BOUND and kernels.BOUND must agree"
        self.cfg, self.n, ng = cfg, cfg.n_particles, cfg.grid
        self.dx, self.dt = 1.0 / ng, cfg.substep
        self.bound = K.BOUND
        self.tool = make_tool(tool, floor_y=self.bound * self.dx)
        # Compile-time description of the tool: primitive kinds (ints: ti.static takes no str), sizes.
        self.kinds = tuple(K.KINDS[p.kind] for p in self.tool.prims)
        self.sizes = tuple(tuple(float(s) for s in p.size) for p in self.tool.prims)
        self.serial_scatter = _TAICHI["settings"][0] == "cpu" or cfg.deterministic
        mu, lam = lame(cfg.E, cfg.nu)
        self.p_mass = (self.dx * 0.5) ** 2  # volume (dx/2)^2 x density 1: PlasticineLab's quirk
        self.params = dict(dt=self.dt, dx=self.dx, p_vol=self.p_mass, p_mass=self.p_mass, mu=mu, lam=lam,
                           yield_stress=cfg.yield_stress, gravity=cfg.gravity,
                           floor_friction=cfg.floor_friction, tool_friction=cfg.tool_friction)
        # Fields and compiled kernels come from the engine pool; the finalizer gives them back.
        self.engine = K.acquire(self.n, ng, self.kinds, self.sizes, self.serial_scatter)
        self.engine.prm[None] = self.params
        self._release = weakref.finalize(self, _give_back, self.engine, self._generation)
        self._pose = self.tool.initial_pose(np.array([[0.5, 0.1, 0.5]]))
        self._vel = np.zeros(self.tool.plan_dim)

    def _check(self):
        if _TAICHI.get("generation") != self._generation:
            raise RuntimeError("Taichi was restarted with other settings (init_taichi); make a new simulator")

    # ---------------------------------------------------------------- state
    def reset(self, particles: np.ndarray, F: np.ndarray | None = None, Vr: np.ndarray | None = None) -> None:
        """Put the dough at ``particles`` (n,3), at rest, undeformed or with deformation
        gradients ``F`` (n,3,3) (and their right singular vectors ``Vr``); keeps the tool pose."""
        self._check()
        particles = np.ascontiguousarray(particles, dtype=np.float32)
        if particles.shape != (self.n, 3):
            raise ValueError(f"expected particles of shape ({self.n}, 3), got {particles.shape}")
        if F is None:
            self.engine.reset_particles(particles)
        else:
            eye = np.broadcast_to(np.eye(3, dtype=np.float32), (self.n, 3, 3))
            self.engine.load_state(particles, np.ascontiguousarray(F, np.float32),
                                   np.ascontiguousarray(eye if Vr is None else Vr, np.float32))
        self.set_tool_pose(self._pose)

    def settle(self, seconds: float, check_every: int = 4) -> dict:
        """Let the dough come to rest under gravity, the tool parked out of reach; returns the rest
        state (x, F, Vr) and leaves the dough there, at rest. The tool pose is kept.

        Dynamic relaxation: every ``check_every`` substeps every velocity is zeroed, so the dough
        creeps into its equilibrium sag instead of bouncing (and a ball cannot start to roll).
        Stops after ``seconds``, or earlier once the dough is still (SETTLED_SPEED).
        """
        self._check()
        pose, vel = self._pose, self._vel
        self.set_tool_pose(self.tool.initial_pose(np.array([[0.5, 0.95, 0.5]])))  # parked: no contact
        e = self.engine
        for _ in range(max(1, int(round(seconds / self.dt / check_every)))):
            for _ in range(check_every):
                self.substep()
            v = e.v.to_numpy()[: self.n].astype(np.float64)
            e.stop()
            if np.sqrt((v ** 2).sum() / self.n) < SETTLED_SPEED:
                break
        rest = {k: getattr(e, k).to_numpy()[: self.n] for k in ("x", "F", "Vr")}
        self.reset(rest["x"], rest["F"], rest["Vr"])
        self.set_tool_pose(pose, vel)
        self.take_contact()
        return rest

    def set_tool_pose(self, pose, velocity=None) -> None:
        """Place the tool at ``pose`` moving with generalized ``velocity`` (per second).

        velocity: linear (3), angular in the world frame (3) [, gap rate (1)];
        None means at rest. :meth:`step` integrates the pose with it.
        """
        self._check()
        pose = np.asarray(pose, dtype=np.float64)
        if pose.shape != (self.tool.spec.pose_dim,):
            raise ValueError(f"{self.tool.name} pose has {self.tool.spec.pose_dim} numbers, got {pose.shape}")
        vel = np.zeros(self.tool.plan_dim) if velocity is None else np.asarray(velocity, np.float64)
        self._pose, self._vel = pose.copy(), vel.copy()
        centres, quats = self.tool.prim_poses(pose)
        offsets = centres - pose[:3]
        lin = vel[:3] + np.cross(vel[3:6], offsets)  # rigid motion of each primitive's centre
        if self.tool.has_gap:  # the plates also move apart at half the gap rate each
            lin += offsets / np.maximum(np.linalg.norm(offsets, axis=1, keepdims=True), 1e-12) * 0.5 * vel[6]
        ang = np.repeat(vel[None, 3:6], len(centres), 0)
        self.engine.set_prims(np.concatenate([centres, quats, lin, ang], 1).astype(np.float32))

    # ---------------------------------------------------------------- stepping
    def substep(self) -> None:
        """One MPM substep of length dt (the tool moves with its current velocity)."""
        self._check()
        self.engine.p2g()
        self.engine.grid_op()
        self.engine.g2p()

    def step(self) -> None:
        """One environment step: ``cfg.substeps`` substeps, then the exactly integrated tool pose."""
        for _ in range(self.cfg.substeps):
            self.substep()
        T = self.cfg.substeps * self.dt
        pose = self._pose.copy()
        pose[:3] += T * self._vel[:3]
        pose[3:7] = qmul(qexp(T * self._vel[3:6]), pose[3:7])
        if self.tool.has_gap:
            pose[7] += T * self._vel[6]
        # Re-place the primitives exactly (the kernels moved them one by one in float32).
        self.set_tool_pose(pose, self._vel)

    def step_to(self, pose) -> None:
        """One environment step that moves the tool from its pose to ``pose`` at constant speed."""
        pose = np.asarray(pose, dtype=np.float64)
        T = self.cfg.substeps * self.dt
        vel = np.concatenate([
            (pose[:3] - self._pose[:3]) / T,
            qlog(qmul(pose[3:7], qconj(self._pose[3:7]))) / T,
            [(pose[7] - self._pose[7]) / T] if self.tool.has_gap else [],
        ])
        self.set_tool_pose(self._pose, vel)
        for _ in range(self.cfg.substeps):
            self.substep()
        self.set_tool_pose(pose, vel)

    # ---------------------------------------------------------------- read-out
    def particles(self) -> np.ndarray:
        """Particle positions, (n,3) float32."""
        self._check()
        return self.engine.x.to_numpy()[: self.n]

    def velocities(self) -> np.ndarray:
        """Particle velocities, (n,3) float32."""
        return self.engine.v.to_numpy()[: self.n]

    def state(self) -> dict:
        """The full particle state (x, v, C, F) as numpy arrays, for recording or checks."""
        e = self.engine
        return {k: getattr(e, k).to_numpy()[: self.n] for k in ("x", "v", "C", "F")}

    def grid_mass(self) -> float:
        """Total mass on the grid after the last P2G (equals n x particle mass)."""
        return float(self.engine.grid_m.to_numpy().sum(dtype=np.float64))

    def tool_pose(self) -> np.ndarray:
        """The tool pose: position (3) + quaternion wxyz (4) [+ gap (1)]."""
        return self._pose.copy()

    def take_contact(self) -> bool:
        """Whether a node holding at least one particle's mass lay inside the tool since the last
        call (then cleared). The threshold keeps the stencil's fringe, up to 1.5 cells beyond the
        dough, from counting as contact on a coarse grid."""
        hit = bool(self.engine.contact[0])
        self.engine.contact[0] = 0
        return hit

    def close(self) -> None:
        """Give the engine back to the pool; the simulator cannot be used afterwards."""
        self._release()
        self.engine = None
