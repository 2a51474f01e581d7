"""The MLS-MPM substep as three Taichi kernels: P2G, grid update, G2P (PlasticineLab's physics).

    p2g      particle box -> clear those nodes -> F, plasticity, stress -> splat
    grid_op  momentum -> velocity, gravity, tools (SDF, Coulomb), walls, floor
    g2p      gather velocity and APIC C, advect; move the tool primitives

Each phase is one ``ti.func`` with one top-level loop; a kernel's loops run in order.
An :class:`Engine` owns the fields and the compiled kernels for one (particle
capacity, grid, tool); compiling one takes 5-10 s on this CPU, so released
engines go back to a pool and the next simulator with the same key reuses them
(the particle count and the material are runtime values). Ndarray arguments would
share kernels without a pool, but Taichi 1.7 spends 25-100 us per ndarray or
struct argument on every launch, more than the substep itself at small sizes.

Units: the unit cube, seconds, PlasticineLab's density 1 and particle volume (dx/2)^2.
"""
import taichi as ti

from softgpt_cli.sim.ti_math import KINDS, bspline, qmat, qmul, sdf_normal, svd_warm  # noqa: F401 (KINDS: engine.py)

BOUND = 3
"""Wall thickness in cells: nodes closer to a face than this have no outward velocity."""
SOFTNESS = 666.0
"""PlasticineLab's tool softness: a node feels a tool with weight exp(-softness * sdf)."""
SIG_MIN = 0.75
"""Smallest singular value of F (volumetric compression limit, J >= 0.42). Fixed-corotated
elasticity resists compression less and less below J = 0.5 (its pressure lam J (J - 1) goes
back to 0), so pieces only a few cells across could collapse to J ~ 1e-5 while settling and
then blow up; beyond this limit compression is plastic."""
SEPARATION_TIME = 2e-3
"""Seconds in which a node inside a tool is moved out (not in PlasticineLab: without it
dough slides through a thin blade, tangentially to its faces, instead of being cut)."""

Params = ti.types.struct(
    dt=ti.f32,              # substep (s)
    dx=ti.f32,              # cell size
    p_vol=ti.f32,           # particle volume
    p_mass=ti.f32,          # particle mass
    mu=ti.f32,              # Lame mu
    lam=ti.f32,             # Lame lambda
    yield_stress=ti.f32,    # von Mises yield stress
    gravity=ti.f32,         # downward acceleration
    floor_friction=ti.f32,  # Coulomb coefficient of the floor (>= 10: sticky)
    tool_friction=ti.f32,   # Coulomb coefficient of the tools
)


# ================================================================ P2G
@ti.func
def find_box(x: ti.template(), n, box: ti.template(), inv_dx):
    """Node bounding box of every particle's 3x3x3 stencil.

    A serial loop: a few ns per particle, no atomics, and the same box on any thread count.
    """
    box[0] = ti.Vector([1000000, 1000000, 1000000])
    box[1] = ti.Vector([0, 0, 0])
    ti.loop_config(serialize=True)
    for p in range(n):
        base = ti.cast(x[p] * inv_dx - 0.5, ti.i32)
        box[0] = ti.min(box[0], base)
        box[1] = ti.max(box[1], base + 3)


@ti.func
def clear_grid(grid_v: ti.template(), grid_m: ti.template(), box: ti.template()):
    """Zero the box's nodes only.

    Nodes outside the box are stale but never read: P2G, the grid update and G2P
    touch only nodes inside it, and a node is cleared whenever it enters the box.
    """
    lo, hi = box[0], box[1]
    for I in ti.grouped(ti.ndrange((lo[0], hi[0]), (lo[1], hi[1]), (lo[2], hi[2]))):
        grid_v[I] = ti.Vector.zero(float, 3)
        grid_m[I] = 0.0


@ti.func
def stress(n, C: ti.template(), F: ti.template(), Vr: ti.template(), affine: ti.template(), prm):
    """F <- (I + dt C) F; von Mises return mapping on log singular values, a compression limit
    (SIG_MIN); fixed-corotated stress."""
    inv_dx = 1.0 / prm.dx
    for p in range(n):
        Fp = (ti.Matrix.identity(float, 3) + prm.dt * C[p]) @ F[p]
        U, sig, V = svd_warm(Fp, Vr[p])
        eps = ti.log(ti.max(sig, 0.05))
        dev = eps - eps.sum() / 3.0
        dgamma = dev.norm() - prm.yield_stress / (2.0 * prm.mu)
        crushed = sig.min() < SIG_MIN
        if dgamma > 0:  # project the deviatoric strain back onto the yield surface
            eps -= dgamma / (dev.norm() + 1e-10) * dev
            sig = ti.exp(eps)
        if dgamma > 0 or crushed:
            sig = ti.max(sig, SIG_MIN)
            Fp = U @ ti.Matrix([[sig[0], 0, 0], [0, sig[1], 0], [0, 0, sig[2]]]) @ V.transpose()
        J = sig[0] * sig[1] * sig[2]
        # Kirchhoff stress of fixed-corotated elasticity: 2 mu (F - R) F^T + lam J (J - 1) I
        tau = 2.0 * prm.mu * (Fp - U @ V.transpose()) @ Fp.transpose() \
            + ti.Matrix.identity(float, 3) * prm.lam * J * (J - 1.0)
        F[p], Vr[p] = Fp, V
        affine[p] = (-prm.dt * prm.p_vol * 4 * inv_dx * inv_dx) * tau + prm.p_mass * C[p]


@ti.func
def scatter(n, x: ti.template(), v: ti.template(), affine: ti.template(), grid_v: ti.template(),
            grid_m: ti.template(), prm, serial: ti.template()):
    """Quadratic B-spline splat of mass and APIC momentum onto each particle's stencil.

    ``serial`` (the CPU): one thread, whose atomics Taichi lowers to plain adds; on x86
    float atomics are compare-and-swap loops that made the parallel splat ten times
    slower, and the fixed order makes results independent of the thread count.
    The 9 (i, j) columns are a runtime loop and only the contiguous k is unrolled:
    fully unrolled it runs ~30% faster but takes Taichi ~7 s to compile.
    """
    inv_dx = 1.0 / prm.dx
    if ti.static(serial):
        ti.loop_config(serialize=True)
    for p in range(n):
        Xp = x[p] * inv_dx
        base = ti.cast(Xp - 0.5, ti.i32)
        fx = Xp - base
        mv, A = prm.p_mass * v[p], affine[p]
        for i, j in ti.ndrange(3, 3):
            for k in ti.static(range(3)):
                off = ti.Vector([i, j, k])
                wv = bspline(off - fx)
                weight = wv[0] * wv[1] * wv[2]
                grid_v[base + off] += weight * (mv + A @ ((off - fx) * prm.dx))
                grid_m[base + off] += weight * prm.p_mass


# ================================================================ grid update
@ti.func
def collide(kind: ti.template(), size: ti.template(), k, pos, vel, prim_c: ti.template(),
            prim_q: ti.template(), prim_v: ti.template(), prim_w: ti.template(), contact: ti.template(),
            friction, touching):
    """Tool primitive k on one node: no inward velocity relative to the tool, Coulomb friction
    on the tangential part, blended in by the soft contact weight (PlasticineLab)."""
    R = qmat(prim_q[k])
    local = R.transpose() @ (pos - prim_c[k])
    d, n_local = sdf_normal(kind, size, local)
    influence = ti.min(ti.exp(-d * SOFTNESS), 1.0)
    if influence > 0.1 or d <= 0:
        if d <= 0 and touching:
            contact[0] = 1
        n = R @ n_local
        v_tool = prim_v[k] + prim_w[k].cross(pos - prim_c[k])
        rel = vel - v_tool
        vn = rel.dot(n)
        rel_t = rel - ti.min(vn, 0.0) * n
        lt = rel_t.norm()
        if vn < 0 and lt > 1e-30:
            rel_t = rel_t / lt * ti.max(0.0, lt + vn * friction)
        vel = v_tool + rel * (1.0 - influence) + rel_t * influence
        if d < 0:  # inside: also move out through the nearest face within SEPARATION_TIME
            out = (vel - v_tool).dot(n)
            vel += ti.max(-d / SEPARATION_TIME - out, 0.0) * n
    return vel


@ti.func
def grid_update(grid_v: ti.template(), grid_m: ti.template(), box: ti.template(), prim_c: ti.template(),
                prim_q: ti.template(), prim_v: ti.template(), prim_w: ti.template(), contact: ti.template(),
                prm, kinds: ti.template(), sizes: ti.template()):
    """Momentum to velocity, gravity, tool collisions, 3-cell walls, floor with Coulomb friction."""
    ng = grid_m.shape[0]
    lo, hi = box[0], box[1]
    for I in ti.grouped(ti.ndrange((lo[0], hi[0]), (lo[1], hi[1]), (lo[2], hi[2]))):
        m = grid_m[I]
        if m > 0:
            vel = grid_v[I] / m + prm.dt * ti.Vector([0.0, -prm.gravity, 0.0])
            pos = I * prm.dx
            for k in ti.static(range(len(kinds))):
                vel = collide(kinds[k], sizes[k], k, pos, vel, prim_c, prim_q, prim_v, prim_w, contact,
                              prm.tool_friction, m >= prm.p_mass)
            # floor (the nodes up to the particles' lowest height): Coulomb, sticky from 10 on
            if I[1] <= BOUND and vel[1] < 0:
                vt = ti.Vector([vel[0], 0.0, vel[2]])
                lt = vt.norm()
                if prm.floor_friction >= 10 or lt + prm.floor_friction * vel[1] <= 0:
                    vel = ti.Vector.zero(float, 3)
                else:
                    vel = vt * (1.0 + prm.floor_friction * vel[1] / lt)
            for d in ti.static(range(3)):  # walls: no velocity out of the box
                if I[d] < BOUND and vel[d] < 0:
                    vel[d] = 0.0
                if I[d] > ng - BOUND and vel[d] > 0:
                    vel[d] = 0.0
            grid_v[I] = vel


# ================================================================ G2P
@ti.func
def gather(n, x: ti.template(), v: ti.template(), C: ti.template(), grid_v: ti.template(), prm):
    """Velocity and APIC C from the stencil, advect, keep particles inside the walls."""
    inv_dx = 1.0 / prm.dx
    lim = BOUND * prm.dx
    for p in range(n):
        Xp = x[p] * inv_dx
        base = ti.cast(Xp - 0.5, ti.i32)
        fx = Xp - base
        new_v = ti.Vector.zero(float, 3)
        new_C = ti.Matrix.zero(float, 3, 3)
        for i, j in ti.ndrange(3, 3):  # same loop shape as the scatter, for compile time
            for k in ti.static(range(3)):
                off = ti.Vector([i, j, k])
                wv = bspline(off - fx)
                weight = wv[0] * wv[1] * wv[2]
                g_v = grid_v[base + off]
                new_v += weight * g_v
                new_C += (4 * inv_dx * weight) * g_v.outer_product(off - fx)
        v[p], C[p] = new_v, new_C
        x[p] = ti.math.clamp(x[p] + prm.dt * new_v, lim, 1.0 - lim)


@ti.func
def advance_tools(prim_c: ti.template(), prim_q: ti.template(), prim_v: ti.template(),
                  prim_w: ti.template(), dt):
    """Move each primitive rigidly by its velocity over one substep (exact rotation step)."""
    ti.loop_config(serialize=True)  # one or two primitives: not worth a parallel launch
    for k in range(prim_c.shape[0]):
        prim_c[k] += dt * prim_v[k]
        r = prim_w[k] * dt
        a = r.norm()
        if a > 1e-12:
            s = ti.sin(0.5 * a) / a
            prim_q[k] = qmul(ti.Vector([ti.cos(0.5 * a), s * r[0], s * r[1], s * r[2]]), prim_q[k]).normalized()


# ================================================================ the engine
@ti.data_oriented
class Engine:
    """Fields and kernels of one (particle capacity, grid, tool kinds and sizes, scatter mode)."""

    def __init__(self, capacity: int, grid: int, kinds: tuple, sizes: tuple, serial: bool):
        self.capacity, self.kinds, self.sizes, self.serial = capacity, kinds, sizes, serial
        k = len(kinds)
        self.x = ti.Vector.field(3, float, capacity)       # particle position (unit cube)
        self.v = ti.Vector.field(3, float, capacity)       # particle velocity
        self.C = ti.Matrix.field(3, 3, float, capacity)    # APIC affine velocity matrix
        self.F = ti.Matrix.field(3, 3, float, capacity)    # deformation gradient
        self.Vr = ti.Matrix.field(3, 3, float, capacity)   # right singular vectors of F (SVD warm start)
        self.affine = ti.Matrix.field(3, 3, float, capacity)  # P2G momentum matrix: -dt vol 4/dx^2 tau + m C
        self.grid_v = ti.Vector.field(3, float, (grid,) * 3)  # node momentum, then velocity
        self.grid_m = ti.field(float, (grid,) * 3)         # node mass
        self.box = ti.Vector.field(3, ti.i32, 2)           # [lo, hi) of the particles' nodes
        self.contact = ti.field(ti.i32, 1)                 # 1 once a node holding a particle's mass lay inside a tool
        self.prim_c = ti.Vector.field(3, float, k)         # primitive centre
        self.prim_q = ti.Vector.field(4, float, k)         # primitive orientation, quaternion wxyz
        self.prim_v = ti.Vector.field(3, float, k)         # primitive linear velocity
        self.prim_w = ti.Vector.field(3, float, k)         # primitive angular velocity (world frame)
        self.n = ti.field(ti.i32, ())                      # particles in use (<= capacity)
        self.prm = Params.field(shape=())                  # material and step constants

    @ti.kernel
    def p2g(self):
        prm, n = self.prm[None], self.n[None]
        find_box(self.x, n, self.box, 1.0 / prm.dx)
        clear_grid(self.grid_v, self.grid_m, self.box)
        stress(n, self.C, self.F, self.Vr, self.affine, prm)
        scatter(n, self.x, self.v, self.affine, self.grid_v, self.grid_m, prm, self.serial)

    @ti.kernel
    def grid_op(self):
        grid_update(self.grid_v, self.grid_m, self.box, self.prim_c, self.prim_q, self.prim_v, self.prim_w,
                    self.contact, self.prm[None], self.kinds, self.sizes)

    @ti.kernel
    def g2p(self):
        prm = self.prm[None]
        gather(self.n[None], self.x, self.v, self.C, self.grid_v, prm)
        advance_tools(self.prim_c, self.prim_q, self.prim_v, self.prim_w, prm.dt)

    @ti.kernel
    def reset_particles(self, pos: ti.types.ndarray(dtype=ti.math.vec3, ndim=1)):
        """Dough at ``pos``, at rest and undeformed."""
        for p in range(self.n[None]):
            self.x[p] = pos[p]
            self.v[p] = ti.Vector.zero(float, 3)
            self.C[p] = ti.Matrix.zero(float, 3, 3)
            self.F[p] = ti.Matrix.identity(float, 3)
            self.Vr[p] = ti.Matrix.identity(float, 3)
        self.contact[0] = 0

    @ti.kernel
    def stop(self):
        """Zero every particle's velocity and APIC matrix (kinetic damping while settling)."""
        for p in range(self.n[None]):
            self.v[p] = ti.Vector.zero(float, 3)
            self.C[p] = ti.Matrix.zero(float, 3, 3)

    @ti.kernel
    def load_state(self, pos: ti.types.ndarray(dtype=ti.math.vec3, ndim=1),
                   F: ti.types.ndarray(dtype=ti.math.mat3, ndim=1), Vr: ti.types.ndarray(dtype=ti.math.mat3, ndim=1)):
        """Dough at ``pos`` with deformation ``F`` (and its SVD warm start ``Vr``), at rest."""
        for p in range(self.n[None]):
            self.x[p] = pos[p]
            self.v[p] = ti.Vector.zero(float, 3)
            self.C[p] = ti.Matrix.zero(float, 3, 3)
            self.F[p] = F[p]
            self.Vr[p] = Vr[p]
        self.contact[0] = 0

    @ti.kernel
    def set_prims(self, s: ti.types.ndarray(dtype=ti.f32, ndim=2)):
        """Primitive state from rows [centre 3, quaternion 4, velocity 3, angular velocity 3]: one launch."""
        for k in range(ti.static(len(self.kinds))):
            self.prim_c[k] = ti.Vector([s[k, 0], s[k, 1], s[k, 2]])
            self.prim_q[k] = ti.Vector([s[k, 3], s[k, 4], s[k, 5], s[k, 6]])
            self.prim_v[k] = ti.Vector([s[k, 7], s[k, 8], s[k, 9]])
            self.prim_w[k] = ti.Vector([s[k, 10], s[k, 11], s[k, 12]])


_POOL: dict = {}
"""Released engines by key, for reuse (emptied when Taichi restarts)."""


def capacity_for(n: int) -> int:
    """Particle capacity of the engine for n particles: a power of two from 1024 on,
    so that nearby particle counts share one compiled engine."""
    return max(1024, 1 << (int(n) - 1).bit_length())


def acquire(n: int, grid: int, kinds: tuple, sizes: tuple, serial: bool) -> Engine:
    """An engine for ``n`` particles: a released one with the same key, else a new one."""
    key = (capacity_for(n), grid, kinds, sizes, serial)
    free = _POOL.get(key)
    engine = free.pop() if free else Engine(*key)
    engine.n[None] = n
    return engine


def release(engine: Engine) -> None:
    key = (engine.capacity, engine.grid_m.shape[0], engine.kinds, engine.sizes, engine.serial)
    _POOL.setdefault(key, []).append(engine)


def clear_pool() -> None:
    _POOL.clear()
