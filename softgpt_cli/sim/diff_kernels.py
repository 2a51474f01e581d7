"""The differentiable twin's Taichi side: every substep's particle state, and the substep reversed.

:class:`DiffSim` is kernels.py's Engine with a time axis (x, v, C, F per substep) and a reverse
pass; sim/diff.py drives it from torch (actions -> tool path -> DiffSim -> particles) and says
how it differs from the engine and what it costs.
"""
import numpy as np
import taichi as ti

from softgpt_cli.sim import kernels as K
from softgpt_cli.sim.config import SimConfig, lame
from softgpt_cli.world import make_tool

SVD_GAP = 1e-6
"""Smallest |sigma_j^2 - sigma_i^2| in the SVD backward (PlasticineLab's clamp)."""
TINY = 1e-30
"""Floor of a squared norm: sqrt keeps a finite derivative at a zero vector."""


# ================================================================ the Taichi twin
@ti.data_oriented
class DiffSim:
    """The engine's substep with every substep's particle state kept, and its reverse pass.

    One per (tool, particle count, substeps); compiling takes ~10 s on 2 cores (cached on
    disk by Taichi afterwards for the same sizes). ``dtype``: ti.f64 (default, for gradients checked against
    finite differences) or ti.f32 (the engine's precision, half the memory).
    """

    def __init__(self, cfg: SimConfig, tool: str, substeps: int, n_particles: int | None = None,
                 dtype=ti.f64):
        from softgpt_cli.sim.engine import _TAICHI, init_taichi
        if "settings" not in _TAICHI:
            init_taichi(deterministic=cfg.deterministic, threads=cfg.threads)
        self.cfg, self.S, self.dtype = cfg, int(substeps), dtype
        self.n = int(n_particles or cfg.n_particles)
        self.np_dtype = np.float64 if dtype == ti.f64 else np.float32
        ng = cfg.grid
        self.ng, self.dx, self.dt = ng, 1.0 / ng, cfg.substep
        self.tool = make_tool(tool, floor_y=K.BOUND / ng)
        self.kinds = tuple(K.KINDS[p.kind] for p in self.tool.prims)
        self.sizes = tuple(tuple(float(s) for s in p.size) for p in self.tool.prims)
        self.mu, self.lam = lame(cfg.E, cfg.nu)
        self.p_mass = (self.dx * 0.5) ** 2  # = p_vol (engine.py: PlasticineLab's quirk)
        # Nodes lighter than this are left out of the grid update. In float32 the gradient of
        # momentum / m at a node holding ~1e-18 of a stencil's fringe overflows (1 / m^2); such a
        # node moves its particles by under 1e-8 of its velocity. float64 keeps every node (m > 0).
        self.m_min = 0.0 if dtype == ti.f64 else 1e-12
        S, n, k, DT = self.S, self.n, len(self.kinds), dtype
        # particle state per substep s = 0..S (the time axis)
        self.x = ti.Vector.field(3, DT, (S + 1, n), needs_grad=True)     # position (unit cube)
        self.v = ti.Vector.field(3, DT, (S + 1, n), needs_grad=True)     # velocity
        self.C = ti.Matrix.field(3, 3, DT, (S + 1, n), needs_grad=True)  # APIC affine velocity
        self.F = ti.Matrix.field(3, 3, DT, (S + 1, n), needs_grad=True)  # deformation gradient
        # the substep being computed (recomputed in the reverse pass)
        self.F_tmp = ti.Matrix.field(3, 3, DT, n)  # (I + dt C) F before plasticity
        self.U = ti.Matrix.field(3, 3, DT, n)      # F_tmp = U diag(sig) V^T
        self.sig = ti.Vector.field(3, DT, n)
        self.V = ti.Matrix.field(3, 3, DT, n)
        self.affine = ti.Matrix.field(3, 3, DT, n, needs_grad=True)      # P2G momentum matrix
        self.grid_v_in = ti.Vector.field(3, DT, (ng,) * 3, needs_grad=True)   # node momentum
        self.grid_m = ti.field(DT, (ng,) * 3, needs_grad=True)                # node mass
        self.grid_v_out = ti.Vector.field(3, DT, (ng,) * 3, needs_grad=True)  # node velocity after the update
        # tool primitives per substep (set from torch)
        self.prim_c = ti.Vector.field(3, DT, (S, k), needs_grad=True)  # centre
        self.prim_q = ti.Vector.field(4, DT, (S, k), needs_grad=True)  # orientation, unit quaternion wxyz
        self.prim_v = ti.Vector.field(3, DT, (S, k), needs_grad=True)  # linear velocity
        self.prim_w = ti.Vector.field(3, DT, (S, k), needs_grad=True)  # angular velocity (world)
        self.run_id = 0
        """Counts forward runs: a backward needs the fields of its own forward."""

    def nbytes(self) -> int:
        """Bytes held in the fields (values and gradients)."""
        item = 8 if self.dtype == ti.f64 else 4
        values_and_grads = (self.S + 1) * self.n * 24 + self.n * 9 + self.ng ** 3 * 7 + self.S * len(self.kinds) * 13
        return item * (2 * values_and_grads + self.n * 30)  # + F_tmp, U, sig, V

    # ---------------------------------------------------------------- helpers
    @ti.func
    def norm(self, a):
        return ti.sqrt(ti.max(a.dot(a), TINY))

    @ti.func
    def weights(self, Xp):
        """Base node and the quadratic B-spline weights per axis (kernels.bspline, offsets 0, 1, 2)."""
        base = ti.cast(Xp - 0.5, ti.i32)
        fx = Xp - ti.cast(base, self.dtype)
        w = [0.5 * (1.5 - fx) ** 2, 0.75 - (fx - 1.0) ** 2, 0.5 * (fx - 0.5) ** 2]
        return base, fx, w

    @ti.func
    def sdf_normal(self, kind: ti.template(), size: ti.template(), p):
        """ti_math.sdf_normal with norms that differentiate at zero."""
        DT = self.dtype
        d = ti.cast(0.0, DT)
        n = ti.Vector([0.0, 1.0, 0.0], dt=DT)
        if ti.static(kind == K.KINDS["sphere"]):
            r = self.norm(p)
            d = r - size[0]
            n = p / r
        elif ti.static(kind == K.KINDS["capsule"]):
            q = p
            q[0] -= ti.math.clamp(q[0], -size[0], size[0])
            r = self.norm(q)
            d = r - size[1]
            n = q / r
        else:  # box
            h = ti.Vector([size[0], size[1], size[2]], dt=DT)
            q = ti.abs(p) - h
            outside = ti.max(q, 0.0)
            on = self.norm(outside)
            d = on + ti.min(q.max(), 0.0)
            if q.max() > 0:
                n = ti.math.sign(p) * outside / on
            elif q[0] >= q[1] and q[0] >= q[2]:  # inside: out through the nearest face
                n = ti.Vector([ti.select(p[0] >= 0, 1.0, -1.0), 0.0, 0.0], dt=DT)
            elif q[1] >= q[2]:
                n = ti.Vector([0.0, ti.select(p[1] >= 0, 1.0, -1.0), 0.0], dt=DT)
            else:
                n = ti.Vector([0.0, 0.0, ti.select(p[2] >= 0, 1.0, -1.0)], dt=DT)
        return d, n

    @ti.func
    def collide(self, kind: ti.template(), size: ti.template(), s, k, pos, vel):
        """kernels.collide: no inward velocity relative to the tool, Coulomb friction, soft weight,
        and the separation push of a node inside."""
        c = self.prim_c[s, k]
        R = K.qmat(self.prim_q[s, k])
        d, n_local = self.sdf_normal(kind, size, R.transpose() @ (pos - c))
        influence = ti.exp(-K.SOFTNESS * ti.max(d, 0.0))  # = min(exp(-softness d), 1)
        if influence > 0.1 or d <= 0:
            n = R @ n_local
            v_tool = self.prim_v[s, k] + self.prim_w[s, k].cross(pos - c)
            rel = vel - v_tool
            vn = rel.dot(n)
            rel_t = rel - ti.min(vn, 0.0) * n
            lt = self.norm(rel_t)
            if vn < 0 and lt > 1e-30:
                rel_t = rel_t / lt * ti.max(0.0, lt + vn * self.cfg.tool_friction)
            vel = v_tool + rel * (1.0 - influence) + rel_t * influence
            if d < 0:
                out = (vel - v_tool).dot(n)
                vel += ti.max(-d / K.SEPARATION_TIME - out, 0.0) * n
        return vel

    # ---------------------------------------------------------------- the substep
    @ti.kernel
    def prepare(self, s: ti.i32):
        """Clear the grid and the substep's gradients; F_tmp = (I + dt C) F and its SVD (no autodiff)."""
        for I in ti.grouped(self.grid_m):
            self.grid_v_in[I] = ti.Vector.zero(self.dtype, 3)
            self.grid_m[I] = 0.0
            self.grid_v_out[I] = ti.Vector.zero(self.dtype, 3)
            self.grid_v_in.grad[I] = ti.Vector.zero(self.dtype, 3)
            self.grid_m.grad[I] = 0.0
            self.grid_v_out.grad[I] = ti.Vector.zero(self.dtype, 3)
        for p in range(self.n):
            Ft = (ti.Matrix.identity(self.dtype, 3) + self.dt * self.C[s, p]) @ self.F[s, p]
            U, S, V = ti.svd(Ft, self.dtype)
            self.F_tmp[p], self.U[p], self.V[p] = Ft, U, V
            self.sig[p] = ti.Vector([S[0, 0], S[1, 1], S[2, 2]])
            self.affine.grad[p] = ti.Matrix.zero(self.dtype, 3, 3)

    @ti.kernel
    def stress(self, s: ti.i32):
        """kernels.stress: return mapping, compression limit, fixed-corotated stress -> affine."""
        dt, inv_dx, mu, lam = ti.static(self.dt, 1.0 / self.dx, self.mu, self.lam)
        for p in range(self.n):
            Fp, U, sig, V = self.F_tmp[p], self.U[p], self.sig[p], self.V[p]
            eps = ti.log(ti.max(sig, 0.05))
            dev = eps - eps.sum() / 3.0
            dn = self.norm(dev)
            dgamma = dn - self.cfg.yield_stress / (2.0 * mu)
            plastic = dgamma > 0
            changed = plastic or sig.min() < K.SIG_MIN
            # project the deviatoric strain back onto the yield surface, then the compression limit
            sig_p = ti.exp(eps - ti.max(dgamma, 0.0) / (dn + 1e-10) * dev)
            sig_n = ti.select(changed, ti.max(ti.select(plastic, sig_p, sig), K.SIG_MIN), sig)
            D = ti.Matrix([[sig_n[0], 0.0, 0.0], [0.0, sig_n[1], 0.0], [0.0, 0.0, sig_n[2]]], dt=self.dtype)
            Fn = ti.select(changed, U @ D @ V.transpose(), Fp)
            J = sig_n[0] * sig_n[1] * sig_n[2]
            # Kirchhoff stress 2 mu (F - R) F^T + lam J (J - 1) I, with F = U D V^T and R = U V^T
            d = 2.0 * mu * (sig_n - 1.0) * sig_n
            T = ti.Matrix([[d[0], 0.0, 0.0], [0.0, d[1], 0.0], [0.0, 0.0, d[2]]], dt=self.dtype)
            tau = U @ T @ U.transpose() + ti.Matrix.identity(self.dtype, 3) * lam * J * (J - 1.0)
            self.F[s + 1, p] = Fn
            self.affine[p] = (-dt * self.p_mass * 4 * inv_dx * inv_dx) * tau + self.p_mass * self.C[s, p]

    @ti.kernel
    def p2g(self, s: ti.i32):
        """kernels.scatter: B-spline splat of mass and APIC momentum."""
        dx, inv_dx = ti.static(self.dx, 1.0 / self.dx)
        for p in range(self.n):
            mv, A = self.p_mass * self.v[s, p], self.affine[p]
            base, fx, w = self.weights(self.x[s, p] * inv_dx)
            for i, j, k in ti.static(ti.ndrange(3, 3, 3)):
                off = ti.Vector([i, j, k])
                weight = w[i][0] * w[j][1] * w[k][2]
                self.grid_v_in[base + off] += weight * (mv + A @ ((off - fx) * dx))
                self.grid_m[base + off] += weight * self.p_mass

    @ti.kernel
    def grid_op(self, s: ti.i32):
        """kernels.grid_update over the whole grid: velocity, gravity, tools, floor, walls."""
        ng, dt, dx = ti.static(self.ng, self.dt, self.dx)
        ff = ti.static(self.cfg.floor_friction)
        for I in ti.grouped(self.grid_m):
            m = self.grid_m[I]
            if m > self.m_min:
                vel = self.grid_v_in[I] / m + dt * ti.Vector([0.0, -self.cfg.gravity, 0.0], dt=self.dtype)
                pos = ti.cast(I, self.dtype) * dx
                for k in ti.static(range(len(self.kinds))):
                    vel = self.collide(self.kinds[k], self.sizes[k], s, k, pos, vel)
                if I[1] <= K.BOUND and vel[1] < 0:  # floor: Coulomb, sticky from 10 on
                    vt = ti.Vector([vel[0], 0.0, vel[2]], dt=self.dtype)
                    lt = self.norm(vt)
                    if ti.static(ff >= 10):
                        vel = ti.Vector.zero(self.dtype, 3)
                    elif lt + ff * vel[1] <= 0:
                        vel = ti.Vector.zero(self.dtype, 3)
                    else:
                        vel = vt * (1.0 + ff * vel[1] / lt)
                for d in ti.static(range(3)):  # walls: no velocity out of the box
                    if I[d] < K.BOUND and vel[d] < 0:
                        vel[d] = 0.0
                    if I[d] > ng - K.BOUND and vel[d] > 0:
                        vel[d] = 0.0
                self.grid_v_out[I] = vel

    @ti.kernel
    def g2p(self, s: ti.i32):
        """kernels.gather: velocity and APIC C from the stencil, advect, keep inside the walls."""
        dt, inv_dx = ti.static(self.dt, 1.0 / self.dx)
        lim = ti.static(K.BOUND * self.dx)
        for p in range(self.n):
            base, fx, w = self.weights(self.x[s, p] * inv_dx)
            new_v = ti.Vector.zero(self.dtype, 3)
            new_C = ti.Matrix.zero(self.dtype, 3, 3)
            for i, j, k in ti.static(ti.ndrange(3, 3, 3)):
                off = ti.Vector([i, j, k])
                weight = w[i][0] * w[j][1] * w[k][2]
                g_v = self.grid_v_out[base + off]
                new_v += weight * g_v
                new_C += (4 * inv_dx * weight) * g_v.outer_product(off - fx)
            self.v[s + 1, p], self.C[s + 1, p] = new_v, new_C
            self.x[s + 1, p] = ti.math.clamp(self.x[s, p] + dt * new_v, lim, 1.0 - lim)

    # ---------------------------------------------------------------- the reverse pass
    # The splat and the gather are reversed by hand: Taichi's autodiff of the unrolled 27-node
    # stencil compiles for minutes, and of a runtime stencil loop it gave wrong gradients.
    @ti.func
    def node_weight(self, off, fx):
        """A node's B-spline weight and its gradient w.r.t. fx (runtime offsets: quick to compile)."""
        d = off - fx
        a = ti.abs(d)
        w = ti.select(a < 0.5, 0.75 - a * a, 0.5 * (1.5 - a) ** 2)
        dw = ti.select(a < 0.5, 2.0 * d, (1.5 - a) * ti.math.sign(d))  # -dw/dd = dw/dfx
        return w[0] * w[1] * w[2], ti.Vector([dw[0] * w[1] * w[2], w[0] * dw[1] * w[2], w[0] * w[1] * dw[2]])

    @ti.kernel
    def p2g_grad(self, s: ti.i32):
        """Reverse of p2g: node gradients -> v.grad, affine.grad, x.grad."""
        dx, inv_dx, m = ti.static(self.dx, 1.0 / self.dx, self.p_mass)
        for p in range(self.n):
            mv, A = m * self.v[s, p], self.affine[p]
            base, fx, w = self.weights(self.x[s, p] * inv_dx)
            g_mv = ti.Vector.zero(self.dtype, 3)
            g_A = ti.Matrix.zero(self.dtype, 3, 3)
            g_fx = ti.Vector.zero(self.dtype, 3)
            for i, j, k in ti.ndrange(3, 3, 3):
                off = ti.Vector([i, j, k])
                weight, dweight = self.node_weight(off, fx)
                dpos = (off - fx) * dx
                G, Gm = self.grid_v_in.grad[base + off], self.grid_m.grad[base + off]
                g_mv += weight * G
                g_A += weight * G.outer_product(dpos)
                g_fx += (G.dot(mv + A @ dpos) + Gm * m) * dweight \
                    - (weight * dx) * (A.transpose() @ G)
            self.v.grad[s, p] += m * g_mv
            self.affine.grad[p] += g_A
            self.x.grad[s, p] += inv_dx * g_fx

    @ti.kernel
    def g2p_grad(self, s: ti.i32):
        """Reverse of g2p: x.grad, v.grad, C.grad at s + 1 -> node velocity gradients, x.grad at s."""
        dt, inv_dx = ti.static(self.dt, 1.0 / self.dx)
        lim = ti.static(K.BOUND * self.dx)
        for p in range(self.n):
            base, fx, w = self.weights(self.x[s, p] * inv_dx)
            new_v = ti.Vector.zero(self.dtype, 3)
            for i, j, k in ti.static(ti.ndrange(3, 3, 3)):
                new_v += w[i][0] * w[j][1] * w[k][2] * self.grid_v_out[base + ti.Vector([i, j, k])]
            xn = self.x[s, p] + dt * new_v
            g_in = self.x.grad[s + 1, p]
            for a in ti.static(range(3)):  # the clamp to the walls
                if xn[a] < lim or xn[a] > 1.0 - lim:
                    g_in[a] = 0.0
            g_v = self.v.grad[s + 1, p] + dt * g_in
            gC = (4 * inv_dx) * self.C.grad[s + 1, p]
            g_fx = ti.Vector.zero(self.dtype, 3)
            for i, j, k in ti.ndrange(3, 3, 3):
                off = ti.Vector([i, j, k])
                weight, dweight = self.node_weight(off, fx)
                gv_node = self.grid_v_out[base + off]
                gCd = gC @ (off - fx)
                self.grid_v_out.grad[base + off] += weight * (g_v + gCd)
                g_fx += gv_node.dot(g_v + gCd) * dweight \
                    - weight * (gC.transpose() @ gv_node)
            self.x.grad[s, p] += g_in + inv_dx * g_fx

    @ti.func
    def svd_backward(self, gU, gs, gV, U, s, V):
        """dL/dA of A = U diag(s) V^T from dL/dU, dL/ds, dL/dV (PyTorch's formula, square A)."""
        Vt, Ut = V.transpose(), U.transpose()
        Sm = ti.Matrix([[s[0], 0.0, 0.0], [0.0, s[1], 0.0], [0.0, 0.0, s[2]]], dt=self.dtype)
        Gs = ti.Matrix([[gs[0], 0.0, 0.0], [0.0, gs[1], 0.0], [0.0, 0.0, gs[2]]], dt=self.dtype)
        s2 = s * s
        Fm = ti.Matrix.zero(self.dtype, 3, 3)
        for i, j in ti.static(ti.ndrange(3, 3)):
            if ti.static(i != j):
                gap = s2[j] - s2[i]
                Fm[i, j] = 1.0 / ti.select(gap >= 0, ti.max(gap, SVD_GAP), ti.min(gap, -SVD_GAP))
        u_term = U @ ((Fm * (Ut @ gU - gU.transpose() @ U)) @ Sm) @ Vt
        v_term = U @ (Sm @ ((Fm * (Vt @ gV - gV.transpose() @ V)) @ Vt))
        return u_term + v_term + U @ Gs @ Vt

    @ti.kernel
    def stress_grad(self, s: ti.i32):
        """Reverse of prepare + stress by hand: affine.grad and F.grad at s + 1 -> C.grad, F.grad at s
        (through the return mapping, the compression limit, the stress and the SVD)."""
        dt, inv_dx, mu, lam, m = ti.static(self.dt, 1.0 / self.dx, self.mu, self.lam, self.p_mass)
        DT = self.dtype
        for p in range(self.n):
            U, sig, V = self.U[p], self.sig[p], self.V[p]
            # the forward, again (stress)
            eps = ti.log(ti.max(sig, 0.05))
            dev = eps - eps.sum() / 3.0
            dn = self.norm(dev)
            dgamma = dn - self.cfg.yield_stress / (2.0 * mu)
            plastic = dgamma > 0
            changed = plastic or sig.min() < K.SIG_MIN
            h = ti.max(dgamma, 0.0) / (dn + 1e-10)
            sig_p = ti.exp(eps - h * dev)
            sel = ti.select(plastic, sig_p, sig)
            sn = ti.select(changed, ti.max(sel, K.SIG_MIN), sig)
            J = sn[0] * sn[1] * sn[2]
            d = 2.0 * mu * (sn - 1.0) * sn
            # affine = k tau + m C,  tau = U diag(d) U^T + lam J (J - 1) I
            gA = self.affine.grad[p]
            gT = (-dt * m * 4 * inv_dx * inv_dx) * gA
            Dd = ti.Matrix([[d[0], 0.0, 0.0], [0.0, d[1], 0.0], [0.0, 0.0, d[2]]], dt=DT)
            gU = (gT + gT.transpose()) @ U @ Dd
            gV = ti.Matrix.zero(DT, 3, 3)
            UgU = U.transpose() @ gT @ U
            gJ = lam * (2.0 * J - 1.0) * (gT[0, 0] + gT[1, 1] + gT[2, 2])
            Jd = ti.Vector([sn[1] * sn[2], sn[0] * sn[2], sn[0] * sn[1]], dt=DT)
            gsn = ti.Vector([UgU[0, 0], UgU[1, 1], UgU[2, 2]], dt=DT) * 2.0 * mu * (2.0 * sn - 1.0) + gJ * Jd
            gFn = self.F.grad[s + 1, p]
            gFp = ti.Matrix.zero(DT, 3, 3)
            gsig = gsn
            if changed:  # F = U diag(sn) V^T
                Ds = ti.Matrix([[sn[0], 0.0, 0.0], [0.0, sn[1], 0.0], [0.0, 0.0, sn[2]]], dt=DT)
                gU += gFn @ V @ Ds
                gV += gFn.transpose() @ U @ Ds
                UgV = U.transpose() @ gFn @ V
                gsn += ti.Vector([UgV[0, 0], UgV[1, 1], UgV[2, 2]], dt=DT)
                gsel = ti.select(sel > K.SIG_MIN, gsn, 0.0)
                gsig = gsel
                if plastic:  # sel = exp(eps - h dev),  h = (|dev| - c) / (|dev| + 1e-10)
                    g_ep = gsel * sig_p
                    g_dev = -h * g_ep
                    g_dn = -dev.dot(g_ep) * (1e-10 + self.cfg.yield_stress / (2.0 * mu)) / (dn + 1e-10) ** 2
                    g_dev += g_dn * dev / dn
                    g_eps = g_ep + g_dev - g_dev.sum() / 3.0
                    gsig = ti.select(sig > 0.05, g_eps / sig, 0.0)
            else:
                gFp = gFn
            g = gFp + self.svd_backward(gU, gsig, gV, U, sig, V)
            # F_tmp = (I + dt C) F
            C, F = self.C[s, p], self.F[s, p]
            self.C.grad[s, p] += m * gA + dt * g @ F.transpose()
            self.F.grad[s, p] += (ti.Matrix.identity(DT, 3) + dt * C).transpose() @ g

    # ---------------------------------------------------------------- in and out
    @ti.kernel
    def _load(self, x: ti.types.ndarray(), v: ti.types.ndarray(), C: ti.types.ndarray(),
              F: ti.types.ndarray(), prims: ti.types.ndarray()):
        for p in range(self.n):
            for a in ti.static(range(3)):
                self.x[0, p][a] = x[p, a]
                self.v[0, p][a] = v[p, a]
                for b in ti.static(range(3)):
                    self.C[0, p][a, b] = C[p, a, b]
                    self.F[0, p][a, b] = F[p, a, b]
        for s, k in self.prim_c:
            for a in ti.static(range(3)):
                self.prim_c[s, k][a] = prims[s, k, a]
                self.prim_v[s, k][a] = prims[s, k, 7 + a]
                self.prim_w[s, k][a] = prims[s, k, 10 + a]
            for a in ti.static(range(4)):
                self.prim_q[s, k][a] = prims[s, k, 3 + a]

    @ti.kernel
    def _get_x(self, s: ti.i32, out: ti.types.ndarray()):
        for p in range(self.n):
            for a in ti.static(range(3)):
                out[p, a] = self.x[s, p][a]

    @ti.kernel
    def _add_x_grad(self, s: ti.i32, g: ti.types.ndarray()):
        for p in range(self.n):
            for a in ti.static(range(3)):
                self.x.grad[s, p][a] += g[p, a]

    @ti.kernel
    def _clear_grads(self):
        for s, p in self.x:
            self.x.grad[s, p] = ti.Vector.zero(self.dtype, 3)
            self.v.grad[s, p] = ti.Vector.zero(self.dtype, 3)
            self.C.grad[s, p] = ti.Matrix.zero(self.dtype, 3, 3)
            self.F.grad[s, p] = ti.Matrix.zero(self.dtype, 3, 3)
        for s, k in self.prim_c:
            self.prim_c.grad[s, k] = ti.Vector.zero(self.dtype, 3)
            self.prim_q.grad[s, k] = ti.Vector.zero(self.dtype, 4)
            self.prim_v.grad[s, k] = ti.Vector.zero(self.dtype, 3)
            self.prim_w.grad[s, k] = ti.Vector.zero(self.dtype, 3)

    @ti.kernel
    def _get_grads(self, x: ti.types.ndarray(), v: ti.types.ndarray(), C: ti.types.ndarray(),
                   F: ti.types.ndarray(), prims: ti.types.ndarray()):
        for p in range(self.n):
            for a in ti.static(range(3)):
                x[p, a] = self.x.grad[0, p][a]
                v[p, a] = self.v.grad[0, p][a]
                for b in ti.static(range(3)):
                    C[p, a, b] = self.C.grad[0, p][a, b]
                    F[p, a, b] = self.F.grad[0, p][a, b]
        for s, k in self.prim_c:
            for a in ti.static(range(3)):
                prims[s, k, a] = self.prim_c.grad[s, k][a]
                prims[s, k, 7 + a] = self.prim_v.grad[s, k][a]
                prims[s, k, 10 + a] = self.prim_w.grad[s, k][a]
            for a in ti.static(range(4)):
                prims[s, k, 3 + a] = self.prim_q.grad[s, k][a]

    # ---------------------------------------------------------------- forward and reverse
    def forward(self, x0, v0, C0, F0, prims) -> None:
        """Run all S substeps from particles (n,3), (n,3), (n,3,3), (n,3,3) with the primitives'
        states per substep ``prims`` (S, k, 13): centre 3, quaternion 4, velocity 3, angular velocity 3."""
        f = lambda a: np.ascontiguousarray(a, self.np_dtype)  # noqa: E731
        prims = f(prims)
        if prims.shape != (self.S, len(self.kinds), 13):
            raise ValueError(f"prims must be ({self.S}, {len(self.kinds)}, 13), got {prims.shape}")
        self._load(f(x0), f(v0), f(C0), f(F0), prims)
        for s in range(self.S):
            self.prepare(s)
            self.stress(s)
            self.p2g(s)
            self.grid_op(s)
            self.g2p(s)
        self.run_id += 1

    def particles(self, s: int) -> np.ndarray:
        """Positions (n,3) after substep s (0: the start)."""
        out = np.zeros((self.n, 3), self.np_dtype)
        self._get_x(int(s), out)
        return out

    def backward(self, x_grads: dict) -> dict:
        """Gradients of a loss given dL/dx at some substeps {s: (n,3)}, after :meth:`forward`.

        Returns {"x", "v", "C", "F"}: dL/d(start state), and "prims": dL/d(prims) (S, k, 13).
        """
        self._clear_grads()
        for s, g in x_grads.items():
            self._add_x_grad(int(s), np.ascontiguousarray(g, self.np_dtype))
        for s in reversed(range(self.S)):
            self.prepare(s)  # recompute the substep's grid
            self.stress(s)
            self.p2g(s)
            self.grid_op(s)
            self.g2p_grad(s)
            self.grid_op.grad(s)
            self.p2g_grad(s)
            self.stress_grad(s)
        n, z = self.n, self.np_dtype
        out = dict(x=np.zeros((n, 3), z), v=np.zeros((n, 3), z), C=np.zeros((n, 3, 3), z),
                   F=np.zeros((n, 3, 3), z), prims=np.zeros((self.S, len(self.kinds), 13), z))
        self._get_grads(out["x"], out["v"], out["C"], out["F"], out["prims"])
        return out
