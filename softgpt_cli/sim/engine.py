"""MLS-MPM elasto-plastic dough with rigid tools, PlasticineLab's physics in Taichi.

One substep (Hu et al. 2018, MLS-MPM; PlasticineLab's material):

    clear grid -> P2G stress -> P2G scatter -> grid update -> G2P -> tool kinematics

Each phase is a ``ti.func`` holding one top-level (parallel) loop. They run as three
kernels, one per MPM phase: ``p2g`` (clear, stress, scatter), ``grid_op`` and ``g2p``
(with the tool's motion). Three launches, not six, because a Taichi launch costs
~50 us on this CPU; not one, because Taichi's compile time grows faster than the
kernel (one fused kernel took 9 s to compile, the three take ~4 s together).

What makes it faster than the naive reference (benchmarks/sim_throughput.py):
  * the grid phases run only over the particles' bounding box of nodes;
  * the SVD is a two-sweep one-sided Jacobi warm-started from the previous
    substep's right singular vectors (F changes little in dt = 1e-4), about 7x
    cheaper than ``ti.svd`` and more accurate;
  * on the CPU the particle-to-grid scatter is one serial loop of plain adds:
    float atomics are compare-and-swap loops on x86 and cost ten times more than
    the serial loop; it also fixes the summation order, so CPU results do not
    depend on the thread count. On CUDA the scatter uses atomics (unless
    ``deterministic``).
"""

import os

os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "0")
os.environ.setdefault("TI_LOG_LEVEL", "warn")

import numpy as np  # noqa: E402
import taichi as ti  # noqa: E402

from softgpt_cli.errors import UserError  # noqa: E402
from softgpt_cli.sim.config import SimConfig  # noqa: E402
from softgpt_cli.sim.ti_math import KINDS, bspline as _bspline, qmat as _qmat, qmul as _qmul, sdf_normal as _sdf_normal, svd_warm as _svd_warm  # noqa: E402
from softgpt_cli.sim.tools import FLOOR_BOUND, ToolModel, qconj, qexp, qlog, qmul  # noqa: E402

SOFTNESS = 666.0
"""PlasticineLab's tool softness: a node feels the tool with weight exp(-softness * sdf)."""

SEPARATION_TIME = 2e-3
"""Seconds in which a node inside a tool is moved out (not in PlasticineLab: without it the
dough passes tangentially through a thin blade instead of being cut)."""

_TAICHI: dict = {}
"""Settings of the live Taichi runtime and a generation counter (see init_taichi)."""


def init_taichi(device: str = "cpu", deterministic: bool = False, threads: int = 0) -> None:
    """Start Taichi once per process; call before making a simulator.

    ``device``: "cpu" (all cores, or ``threads``) or "cuda". ``deterministic`` forces one
    CPU thread (and the serial scatter on CUDA), so the same seed gives bit-identical
    states. A second call with the same settings is a no-op. A call with different
    settings restarts Taichi: simulators made before it become unusable and raise
    RuntimeError if touched; make new ones.
    """
    if device not in ("cpu", "cuda", "gpu"):
        raise UserError(f"unknown device {device!r}; use 'cpu' or 'cuda'")
    device = "cuda" if device == "gpu" else device
    n_threads = 1 if deterministic else (threads or os.cpu_count() or 1)
    settings = (device, bool(deterministic), n_threads if device == "cpu" else 0)
    if _TAICHI.get("settings") == settings:
        return
    if "settings" in _TAICHI:
        ti.reset()
    kw = dict(default_fp=ti.f32, random_seed=0, offline_cache=True)
    if device == "cpu":
        ti.init(arch=ti.cpu, cpu_max_num_threads=n_threads, **kw)
    else:
        ti.init(arch=ti.cuda, **kw)
        if ti.lang.impl.current_cfg().arch != ti.cuda:
            _TAICHI.clear()
            raise UserError("--device cuda was asked for but CUDA is not available; use --device cpu")
    _TAICHI.update(settings=settings, generation=_TAICHI.get("generation", 0) + 1)


@ti.data_oriented
class MPMSimulator:
    """The dough (particles), the grid and one tool; pose-driven, one kernel launch per substep."""

    def __init__(self, cfg: SimConfig, tool: str):
        if "settings" not in _TAICHI:
            init_taichi(deterministic=cfg.deterministic, threads=cfg.threads)
        self._generation = _TAICHI["generation"]
        self.cfg, self.n, ng = cfg, cfg.n_particles, cfg.grid
        self.dx, self.inv_dx, self.dt = 1.0 / ng, float(ng), cfg.dt
        self.bound = FLOOR_BOUND
        self.tool = ToolModel(tool, floor_y=self.bound * self.dx)
        self.kinds = tuple(KINDS[p.kind] for p in self.tool.prims)  # ints: ti.static takes no str
        self.sizes = tuple(p.size for p in self.tool.prims)
        # Material constants (PlasticineLab): Lame parameters, volume quirk (dx/2)^2, density 1.
        self.mu = cfg.E / (2 * (1 + cfg.nu))
        self.lam = cfg.E * cfg.nu / ((1 + cfg.nu) * (1 - 2 * cfg.nu))
        self.p_vol = (self.dx * 0.5) ** 2
        self.p_mass = self.p_vol
        on_cpu = _TAICHI["settings"][0] == "cpu"
        self.serial_scatter = on_cpu or cfg.deterministic
        k = self.n_prims = len(self.kinds)

        fb = ti.FieldsBuilder()
        self.x = ti.Vector.field(3, float)        # particle position (unit cube)
        self.v = ti.Vector.field(3, float)        # particle velocity
        self.C = ti.Matrix.field(3, 3, float)     # APIC affine velocity matrix
        self.F = ti.Matrix.field(3, 3, float)     # deformation gradient
        self.Vr = ti.Matrix.field(3, 3, float)    # right singular vectors of F (SVD warm start)
        self.affine = ti.Matrix.field(3, 3, float)  # P2G momentum matrix: -dt vol 4/dx^2 stress + m C
        fb.dense(ti.i, self.n).place(self.x, self.v, self.C, self.F, self.Vr, self.affine)
        self.grid_v = ti.Vector.field(3, float)   # node momentum, then velocity after grid update
        self.grid_m = ti.field(float)             # node mass
        fb.dense(ti.ijk, (ng, ng, ng)).place(self.grid_v, self.grid_m)
        self.lo = ti.Vector.field(3, ti.i32)      # node bounding box of the particles: [lo, hi)
        self.hi = ti.Vector.field(3, ti.i32)
        self.contact = ti.field(ti.i32)           # 1 once a massive node lay inside a tool
        fb.place(self.lo, self.hi, self.contact)
        self.prim_c = ti.Vector.field(3, float)   # primitive centre
        self.prim_q = ti.Vector.field(4, float)   # primitive orientation, quaternion wxyz
        self.prim_R = ti.Matrix.field(3, 3, float)  # same as a rotation matrix (world from local)
        self.prim_v = ti.Vector.field(3, float)   # primitive linear velocity
        self.prim_w = ti.Vector.field(3, float)   # primitive angular velocity (world frame)
        fb.dense(ti.i, k).place(self.prim_c, self.prim_q, self.prim_R, self.prim_v, self.prim_w)
        self._tree = fb.finalize()

        self._pose = self.tool.initial_pose(np.array([[0.5, 0.1, 0.5]]))
        self._vel = np.zeros(self.tool.plan_dim)

    # ================================================================ phases
    @ti.func
    def _clear_grid(self):
        """Zero the nodes of the particles' bounding box [lo, hi) only (G2P or reset found it).

        Nodes outside the box are stale but never read: P2G, the grid update and G2P
        touch only nodes inside it, and a node is cleared whenever it enters the box.
        """
        lo, hi = self.lo[None], self.hi[None]
        for I in ti.grouped(ti.ndrange((lo[0], hi[0]), (lo[1], hi[1]), (lo[2], hi[2]))):
            self.grid_v[I] = ti.Vector.zero(float, 3)
            self.grid_m[I] = 0.0

    @ti.func
    def _reset_box(self):
        self.lo[None] = ti.Vector([self.cfg.grid, self.cfg.grid, self.cfg.grid])
        self.hi[None] = ti.Vector([0, 0, 0])

    @ti.func
    def _grow_box(self, xp):
        """Widen the node box to particle xp's stencil (thread-local min/max, then merged)."""
        base = ti.cast(xp * self.inv_dx - 0.5, ti.i32)
        ti.atomic_min(self.lo[None], base)
        ti.atomic_max(self.hi[None], base + 3)

    @ti.func
    def _p2g_stress(self):
        """F <- (I + dt C) F; von Mises return mapping on log singular values; fixed-corotated stress."""
        for p in range(self.n):
            F = (ti.Matrix.identity(float, 3) + self.dt * self.C[p]) @ self.F[p]
            U, sig, V = _svd_warm(F, self.Vr[p])
            eps = ti.log(ti.max(sig, 0.05))
            dev = eps - eps.sum() / 3.0
            dgamma = dev.norm() - self.cfg.yield_stress / (2.0 * self.mu)
            if dgamma > 0:  # project the deviatoric strain back onto the yield surface
                eps -= dgamma / (dev.norm() + 1e-10) * dev
                sig = ti.exp(eps)
                F = U @ ti.Matrix([[sig[0], 0, 0], [0, sig[1], 0], [0, 0, sig[2]]]) @ V.transpose()
            J = sig[0] * sig[1] * sig[2]
            # Cauchy-scaled stress of fixed-corotated elasticity: 2 mu (F - R) F^T + lam J (J - 1) I
            stress = 2.0 * self.mu * (F - U @ V.transpose()) @ F.transpose() \
                + ti.Matrix.identity(float, 3) * self.lam * J * (J - 1.0)
            self.F[p], self.Vr[p] = F, V
            self.affine[p] = (-self.dt * self.p_vol * 4 * self.inv_dx ** 2) * stress + self.p_mass * self.C[p]

    @ti.func
    def _p2g_scatter(self):
        """Quadratic B-spline splat of mass and APIC momentum onto the 3x3x3 stencil.

        The stencil is a runtime loop over 9 (i, j) columns with the 3 contiguous k
        unrolled: fully unrolled it runs 30% faster but takes Taichi ~7 s to compile.
        """
        if ti.static(self.serial_scatter):
            ti.loop_config(serialize=True)  # Taichi turns the atomics of a serial loop into plain adds
        for p in range(self.n):
            Xp = self.x[p] * self.inv_dx
            base = ti.cast(Xp - 0.5, ti.i32)
            fx = Xp - base
            mv, A = self.p_mass * self.v[p], self.affine[p]
            for i, j in ti.ndrange(3, 3):
                for k in ti.static(range(3)):
                    off = ti.Vector([i, j, k])
                    wv = _bspline(off - fx)
                    weight = wv[0] * wv[1] * wv[2]
                    self.grid_v[base + off] += weight * (mv + A @ ((off - fx) * self.dx))
                    self.grid_m[base + off] += weight * self.p_mass

    @ti.func
    def _collide(self, k: ti.template(), pos, vel):
        """Tool k on one node: remove the inward relative velocity, Coulomb friction on the rest."""
        local = self.prim_R[k].transpose() @ (pos - self.prim_c[k])
        d, n_local = _sdf_normal(ti.static(self.kinds[k]), ti.static(self.sizes[k]), local)
        influence = ti.min(ti.exp(-d * SOFTNESS), 1.0)
        if influence > 0.1 or d <= 0:
            if d <= 0:
                self.contact[None] = 1
            n = self.prim_R[k] @ n_local
            v_tool = self.prim_v[k] + self.prim_w[k].cross(pos - self.prim_c[k])
            rel = vel - v_tool
            vn = rel.dot(n)
            rel_t = rel - ti.min(vn, 0.0) * n
            lt = rel_t.norm()
            if vn < 0 and lt > 1e-30:
                rel_t = rel_t / lt * ti.max(0.0, lt + vn * self.cfg.tool_friction)
            vel = v_tool + rel * (1.0 - influence) + rel_t * influence
            if d < 0:  # inside: also move out through the nearest face within SEPARATION_TIME
                out = (vel - v_tool).dot(n)
                vel += ti.max(-d / SEPARATION_TIME - out, 0.0) * n
        return vel

    @ti.func
    def _grid_update(self):
        """Momentum to velocity, gravity, tool collisions, 3-cell walls, floor with Coulomb friction."""
        lo, hi = self.lo[None], self.hi[None]
        for I in ti.grouped(ti.ndrange((lo[0], hi[0]), (lo[1], hi[1]), (lo[2], hi[2]))):
            m = self.grid_m[I]
            if m > 0:
                vel = self.grid_v[I] / m + self.dt * ti.Vector([0.0, -self.cfg.gravity, 0.0])
                pos = I * self.dx
                for k in ti.static(range(self.n_prims)):
                    vel = self._collide(k, pos, vel)
                if I[1] < self.bound and vel[1] < 0:  # floor
                    if ti.static(self.cfg.floor_friction >= 10):  # sticky
                        vel = ti.Vector.zero(float, 3)
                    else:
                        vt = ti.Vector([vel[0], 0.0, vel[2]])
                        lt = vt.norm()
                        if lt + self.cfg.floor_friction * vel[1] <= 0:
                            vel = ti.Vector.zero(float, 3)
                        else:
                            vel = vt * (1.0 + self.cfg.floor_friction * vel[1] / lt)
                for d in ti.static(range(3)):  # walls: no velocity out of the box
                    if I[d] < self.bound and vel[d] < 0:
                        vel[d] = 0.0
                    if I[d] > self.cfg.grid - self.bound and vel[d] > 0:
                        vel[d] = 0.0
                self.grid_v[I] = vel

    @ti.func
    def _g2p(self):
        """Gather velocity and APIC C from the stencil, advect, keep particles inside the walls."""
        self._reset_box()
        for p in range(self.n):
            Xp = self.x[p] * self.inv_dx
            base = ti.cast(Xp - 0.5, ti.i32)
            fx = Xp - base
            new_v = ti.Vector.zero(float, 3)
            new_C = ti.Matrix.zero(float, 3, 3)
            for i, j in ti.ndrange(3, 3):  # same loop shape as the scatter, for compile time
                for k in ti.static(range(3)):
                    off = ti.Vector([i, j, k])
                    wv = _bspline(off - fx)
                    weight = wv[0] * wv[1] * wv[2]
                    g_v = self.grid_v[base + off]
                    new_v += weight * g_v
                    new_C += (4 * self.inv_dx * weight) * g_v.outer_product(off - fx)
            self.v[p], self.C[p] = new_v, new_C
            lim = self.bound * self.dx
            xp = ti.math.clamp(self.x[p] + self.dt * new_v, lim, 1.0 - lim)
            self.x[p] = xp
            self._grow_box(xp)  # next substep's box, found here to save a pass over the particles

    @ti.func
    def _advance_tools(self):
        """Move each primitive rigidly by its velocity over one substep (exact rotation step)."""
        ti.loop_config(serialize=True)  # one or two primitives: not worth a parallel launch
        for k in range(self.n_prims):
            self.prim_c[k] += self.dt * self.prim_v[k]
            r = self.prim_w[k] * self.dt
            a = r.norm()
            if a > 1e-12:
                s = ti.sin(0.5 * a) / a
                q = _qmul(ti.Vector([ti.cos(0.5 * a), s * r[0], s * r[1], s * r[2]]), self.prim_q[k])
                self.prim_q[k] = q.normalized()
                self.prim_R[k] = _qmat(self.prim_q[k])

    # ---------------------------------------------------------------- the three kernels
    @ti.kernel
    def p2g(self):
        """P2G: clear the particles' nodes, update F and stress, splat onto the grid."""
        self._clear_grid()
        self._p2g_stress()
        self._p2g_scatter()

    @ti.kernel
    def grid_op(self):
        """Grid update: velocities, gravity, tools, walls, floor."""
        self._grid_update()

    @ti.kernel
    def g2p(self):
        """G2P: particles gather from the grid and move; the tool moves with them."""
        self._g2p()
        self._advance_tools()

    # ================================================================ API
    def _check(self):
        if _TAICHI.get("generation") != self._generation:
            raise RuntimeError("Taichi was restarted with other settings (init_taichi); make a new simulator")

    def reset(self, particles: np.ndarray) -> None:
        """Put the dough at ``particles`` (n,3), at rest and undeformed; keeps the tool pose."""
        self._check()
        particles = np.ascontiguousarray(particles, dtype=np.float32)
        if particles.shape != (self.n, 3):
            raise ValueError(f"expected particles of shape ({self.n}, 3), got {particles.shape}")
        self._reset_kernel(particles)
        self.set_tool_pose(self._pose)

    @ti.kernel
    def _reset_kernel(self, pos: ti.types.ndarray(dtype=ti.math.vec3, ndim=1)):
        for p in range(self.n):
            self.x[p] = pos[p]
            self.v[p] = ti.Vector.zero(float, 3)
            self.C[p] = ti.Matrix.zero(float, 3, 3)
            self.F[p] = ti.Matrix.identity(float, 3)
            self.Vr[p] = ti.Matrix.identity(float, 3)
        self.contact[None] = 0
        self._reset_box()
        for p in range(self.n):
            self._grow_box(self.x[p])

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
        lin, ang = vel[:3], vel[3:6]
        state = np.zeros((len(self.kinds), 13), dtype=np.float32)
        for k, (c, q) in enumerate(zip(centres, quats)):
            v = lin + np.cross(ang, c - pose[:3])
            if self.tool.has_gap:  # plates move apart at half the gap rate each
                v = v + (c - pose[:3]) / max(np.linalg.norm(c - pose[:3]), 1e-12) * 0.5 * vel[6]
            state[k] = np.concatenate([c, q, v, ang])
        self._set_prims(state)

    @ti.kernel
    def _set_prims(self, s: ti.types.ndarray(dtype=ti.f32, ndim=2)):
        for k in range(self.n_prims):
            self.prim_c[k] = ti.Vector([s[k, 0], s[k, 1], s[k, 2]])
            self.prim_q[k] = ti.Vector([s[k, 3], s[k, 4], s[k, 5], s[k, 6]])
            self.prim_v[k] = ti.Vector([s[k, 7], s[k, 8], s[k, 9]])
            self.prim_w[k] = ti.Vector([s[k, 10], s[k, 11], s[k, 12]])
            self.prim_R[k] = _qmat(self.prim_q[k])

    def substep(self) -> None:
        """One MPM substep of length dt (the tool moves with its current velocity)."""
        self._check()
        self.p2g()
        self.grid_op()
        self.g2p()

    def step(self) -> None:
        """One environment step: ``cfg.substeps`` substeps, then the exact integrated tool pose."""
        for _ in range(self.cfg.substeps):
            self.substep()
        T = self.cfg.substeps * self.dt
        pose = self._pose.copy()
        pose[:3] += T * self._vel[:3]
        pose[3:7] = qmul(qexp(T * self._vel[3:6]), pose[3:7])
        if self.tool.has_gap:
            pose[7] += T * self._vel[6]
        # Re-place the primitives exactly (they were integrated one by one in float32).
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
        self.step()
        self.set_tool_pose(pose, vel)

    def particles(self) -> np.ndarray:
        """Particle positions, (n,3) float32."""
        self._check()
        return self.x.to_numpy()

    def velocities(self) -> np.ndarray:
        """Particle velocities, (n,3) float32."""
        return self.v.to_numpy()

    def state(self) -> dict:
        """The full particle state (x, v, C, F) as numpy arrays, for recording or checks."""
        return {"x": self.x.to_numpy(), "v": self.v.to_numpy(), "C": self.C.to_numpy(), "F": self.F.to_numpy()}

    def tool_pose(self) -> np.ndarray:
        """The tool pose: position (3) + quaternion wxyz (4) [+ gap (1)]."""
        return self._pose.copy()

    def tool_velocity(self) -> np.ndarray:
        return self._vel.copy()

    def take_contact(self) -> bool:
        """Whether a node with mass lay inside the tool since the last call (then cleared)."""
        hit = bool(self.contact[None])
        self.contact[None] = 0
        return hit

    def close(self) -> None:
        """Free the fields of this simulator (it cannot be used afterwards)."""
        if self._tree is not None and _TAICHI.get("generation") == self._generation:
            self._tree.destroy()
        self._tree = None
