"""Gradients through the simulator: a differentiable twin of the engine, PlasticineLab's way.

    actions (T, A) --torch--> poses (Tool.next_pose_torch, workspace clip)
                   --torch--> LQT plan, lqt_points poses per action (linear: its matrices)
                   --torch--> each primitive's centre, orientation and velocities per substep
                   --Taichi-> x, v, C, F per substep (DiffSim.forward; DiffSim.backward by hand)
                   --torch--> particles after each action -> loss (diff_loss.py)

:class:`DiffSim` (diff_kernels.py) keeps every substep's particle state along a time axis and
runs the substeps in reverse (PlasticineLab's order): recompute the substep's grid (clear, F_tmp = (I + dt C) F and
its SVD, stress, P2G, grid update), then the reverse of G2P, ``grid_op.grad`` (Taichi's
autodiff), the reverse of P2G, and the reverse of the stress and the SVD (PyTorch's SVD
formula, singular-value gaps clamped at 1e-6), folded with that of F_tmp. All but the grid
update are reversed by hand: Taichi's autodiff of the 27-node stencil compiled for minutes
(of a runtime stencil loop it gave wrong gradients), and of the stress for ~30 s; by hand the
whole twin compiles in ~10 s. :func:`episode` wraps it in a torch.autograd.Function.

The physics is the engine's (kernels.py), written so that it differentiates:
  * the whole grid instead of the particles' serial bounding box (the same nodes carry mass);
  * Taichi's plain ``ti.svd`` instead of the warm-started Jacobi SVD: the return mapping and
    the stress are isotropic, so any SVD gives the same F and stress;
  * the separation push and the compression limit as they are: piecewise linear in the SDF and
    in the singular values, so their gradient is exact almost everywhere;
  * norms as sqrt(max(|v|^2, 1e-30)) and the tool weight as exp(-softness max(sdf, 0)): the same
    values, with derivatives that stay finite at a zero vector and deep inside a tool.
A node's soft tool weight switches on at exp(-666 sdf) = 0.1 (PlasticineLab's threshold), a
jump: finite differences must take steps small enough not to cross it (float64, eps ~1e-6).

Precision: float64 by default (``dtype``; float32 runs, its gradient is not checked). The engine
is float32 and the two drift apart as its rounding grows through contact: at the cpu preset the
largest particle difference is ~1e-6 after one action, ~1e-5 after five, and after eight 2.5e-5
(dual flats), 3.8e-5 (rolling ball), 1.3e-4 (rolling pin), 5.1e-4 (knife) - the engine itself,
started 1e-7 away, ends 5.2e-4 away with the knife. Gradients agree with central differences
to ~1e-5 relative over those 8 actions (tests/test_sim_grad.py checks 2 actions at 300 particles).

Memory (float64): 24 numbers (x, v, C, F) per particle per substep, and their gradients: the cpu
preset's 1,500 particles over 640 substeps (8 actions x 10 LQT points x 8) hold 2 x 185 MB
(``DiffSim.nbytes``: 356 MB with the grid); float32 halves it. The grid is per substep, reused.
"""
from dataclasses import dataclass

import numpy as np
import taichi as ti
import torch

from softgpt_cli import quat
from softgpt_cli.sim import lqt
from softgpt_cli.sim.config import SimConfig
from softgpt_cli.sim.diff_kernels import DiffSim
from softgpt_cli.tools.base import Tool

__all__ = ["DiffSim", "Start", "episode", "loss_and_grad", "make_twin", "simulate", "start_of", "tool_path"]


# ================================================================ the tool's path (torch)
def _prim_poses(tool: Tool, pose):
    """Tool.prim_poses in torch: centres (k,3) and unit quaternions (k,4) at pose (D,)."""
    from softgpt_cli.tools.dual_flats import DualFlats
    q = pose[3:7] / pose[3:7].norm()
    k = len(tool.primitives)
    if type(tool).prim_poses is Tool.prim_poses:
        return pose[:3].expand(k, 3), q.expand(k, 4)
    if isinstance(tool, DualFlats):
        off = quat.local_x(q) * (0.5 * pose[7] + tool.primitives[0].size[0])
        return torch.stack([pose[:3] - off, pose[:3] + off]), torch.stack([q, q])
    raise NotImplementedError(f"no torch prim_poses for tool {tool.name!r}")


def _to_plan(tool: Tool, pose, ref):
    r = quat.qlog(quat.qmul(pose[3:7], quat.qconj(ref[3:7])))
    return torch.cat([pose[:3], r, pose[7:8] if tool.has_gap else pose[:0]])


def _from_plan(tool: Tool, x, ref):
    lo, hi = (torch.as_tensor(b, dtype=x.dtype) for b in tool.workspace())
    q = quat.qmul(quat.qexp(x[3:6]), ref[3:7])
    extra = x[6:]
    elo, ehi = tool.extra_bounds()
    if len(elo):
        extra = torch.maximum(torch.minimum(extra, extra.new_tensor(ehi)), extra.new_tensor(elo))
    return torch.cat([torch.maximum(torch.minimum(x[:3], hi), lo), q / q.norm(), extra])


class _LQT:
    """lqt.plan as matrices: positions and velocities are linear in (x0, v0, goal)."""

    def __init__(self, n: int, dt: float, r: float = 1e-6):
        Sx, Su = lqt._batch_matrices(n)
        q = np.zeros(2 * n)
        q[-2:] = 1.0  # goal pose and zero velocity at the last step (stop=True)
        QSu = Su * q[:, None]
        Km = np.linalg.solve(Su.T @ QSu + r * np.eye(n), QSu.T)
        self.Sx, self.Su, self.K = (torch.as_tensor(a) for a in (Sx, Su, Km))
        self.n, self.dt = n, dt

    def plan(self, x0, v0, goal):
        start = torch.stack([x0, v0 * self.dt])  # (2, D)
        mu = torch.zeros(2 * self.n, x0.numel(), dtype=x0.dtype)
        mu[-2] = goal
        Sxs = self.Sx.to(x0.dtype) @ start
        traj = (Sxs + self.Su.to(x0.dtype) @ (self.K.to(x0.dtype) @ (mu - Sxs))).reshape(self.n, 2, -1)
        return traj[:, 0], traj[:, 1] / self.dt


def _substep_prims(tool: Tool, pose, vel, substeps: int, dt: float):
    """What MPMSimulator.set_tool_pose(pose, vel) and its substeps give each primitive: (J, k, 13)."""
    centres, quats = _prim_poses(tool, pose)
    offsets = centres - pose[:3]
    w = vel[3:6]
    lin = vel[:3] + torch.cross(w.expand_as(offsets), offsets, dim=-1)
    if tool.has_gap:
        lin = lin + offsets / offsets.norm(dim=1, keepdim=True).clamp_min(1e-12) * 0.5 * vel[6]
    t = torch.arange(substeps, dtype=pose.dtype) * dt  # (J,)
    c = centres + t[:, None, None] * lin  # (J, k, 3)
    q = quat.qmul(quat.qexp(t[:, None, None] * w), quats)  # (J, k, 4)
    J, k = substeps, len(tool.primitives)
    return torch.cat([c, q, lin.expand(J, k, 3), w.expand(J, k, 3)], -1)


def tool_path(tool: Tool, cfg: SimConfig, pose0, plan_v0, actions, scale):
    """The env's stepping in torch: actions (T, A) -> primitive states per substep (S, k, 13),
    the pose after each action (T+1, D) and LQT's last velocity (DoughEnv.step / step_pose /
    MPMSimulator.step_to)."""
    plan = _LQT(cfg.lqt_points, cfg.step_time)
    T_step = cfg.substeps * cfg.substep
    pose, plan_v = pose0, plan_v0
    prims, poses = [], [pose0]
    for a in actions:
        ref = pose
        goal = tool.next_pose_torch(ref, a, scale)
        pos, vel = plan.plan(_to_plan(tool, ref, ref), plan_v, _to_plan(tool, goal, ref))
        for x in pos:
            nxt = _from_plan(tool, x, ref)
            v = torch.cat([(nxt[:3] - pose[:3]) / T_step,
                           quat.qlog(quat.qmul(nxt[3:7], quat.qconj(pose[3:7]))) / T_step,
                           (nxt[7:8] - pose[7:8]) / T_step if tool.has_gap else nxt[:0]])
            prims.append(_substep_prims(tool, pose, v, cfg.substeps, cfg.substep))
            pose = nxt
        plan_v = vel[-1]
        poses.append(pose)
    return torch.cat(prims), torch.stack(poses), plan_v


# ================================================================ the episode (torch.autograd)
@dataclass
class Start:
    """An episode's start: the engine's particle state and the tool's pose and LQT velocity."""
    x: np.ndarray       # (n, 3) positions
    F: np.ndarray       # (n, 3, 3) deformation gradients
    pose: np.ndarray    # (D,) tool pose
    v: np.ndarray | None = None       # (n, 3) velocities (None: at rest)
    C: np.ndarray | None = None       # (n, 3, 3) APIC matrices (None: zero)
    plan_v: np.ndarray | None = None  # (plan_dim,) LQT velocity carried into the next action (None: 0)


def start_of(env) -> Start:
    """The current state of a DoughEnv (e.g. just after reset) as an episode start."""
    st = env.state()
    return Start(x=st["x"], F=st["F"], v=st["v"], C=st["C"], pose=env.pose(),
                 plan_v=np.array(getattr(env, "_plan_v", np.zeros(env.tool.plan_dim))))


class _Run(torch.autograd.Function):
    """Particles after the chosen substeps, differentiable in the primitives' states and the start."""

    @staticmethod
    def forward(ctx, sim, record, prims, x0, v0, C0, F0):
        sim.forward(*(t.detach().cpu().numpy() for t in (x0, v0, C0, F0, prims)))
        ctx.sim, ctx.record, ctx.run_id = sim, record, sim.run_id
        ctx.save_for_backward(prims, x0, v0, C0, F0)
        return torch.stack([torch.from_numpy(sim.particles(s)) for s in record]).to(x0.dtype)

    @staticmethod
    def backward(ctx, g):
        sim = ctx.sim
        prims, x0, v0, C0, F0 = ctx.saved_tensors
        if sim.run_id != ctx.run_id:  # the fields hold another run: recompute this one
            sim.forward(*(t.detach().cpu().numpy() for t in (x0, v0, C0, F0, prims)))
        g = g.detach().cpu().numpy()
        grads = {}
        for i, s in enumerate(ctx.record):
            grads[s] = grads.get(s, 0) + g[i]
        out = sim.backward(grads)
        t = lambda a, ref: torch.from_numpy(a).to(ref.dtype)  # noqa: E731
        return (None, None, t(out["prims"], prims), t(out["x"], x0), t(out["v"], v0), t(out["C"], C0),
                t(out["F"], F0))


def _tensor(a, shape):
    """float64 tensor of ``a`` (None: zeros); torch tensors keep their graph (start gradients)."""
    if a is None:
        return torch.zeros(shape, dtype=torch.float64)
    return torch.as_tensor(a).to(torch.float64).reshape(shape)


def simulate(sim: DiffSim, start: Start, prims: torch.Tensor, record) -> torch.Tensor:
    """Particles (len(record), n, 3) after the substeps ``record`` of a run with the primitives'
    states ``prims`` (S, k, 13), differentiable in ``prims`` and in the start's x, v, C, F
    (when given as tensors that require grad)."""
    n = sim.n
    x0, v0 = _tensor(start.x, (n, 3)), _tensor(start.v, (n, 3))
    C0, F0 = _tensor(start.C, (n, 3, 3)), _tensor(start.F, (n, 3, 3))
    return _Run.apply(sim, list(record), prims, x0, v0, C0, F0)


def episode(sim: DiffSim, start: Start, actions: torch.Tensor, scale=None):
    """Run the env's episode from ``start`` with ``actions`` (T, A) in the twin.

    Returns (particles (T, n, 3) after each action, poses (T+1, D): the start's and after each
    action), both differentiable w.r.t. ``actions`` (and w.r.t. start.x, v, C, F, pose when they
    are tensors that require grad). ``scale``: per-dimension action scale (default: the env's,
    from sim.cfg). T x lqt_points x substeps must equal ``sim.S``.
    """
    cfg, tool = sim.cfg, sim.tool
    if scale is None:
        scale = tool.action_scale(cfg.move_scale, cfg.rotate_scale, cfg.gap_scale)
    T = actions.shape[0]
    per_action = cfg.lqt_points * cfg.substeps
    if T * per_action != sim.S:
        raise ValueError(f"{T} actions x {per_action} substeps != the twin's {sim.S} substeps")
    pose0 = _tensor(start.pose, (tool.pose_dim,))
    plan_v0 = _tensor(start.plan_v, (tool.plan_dim,))
    prims, poses, _ = tool_path(tool, cfg, pose0, plan_v0, actions.to(torch.float64), scale)
    return simulate(sim, start, prims, [per_action * (t + 1) for t in range(T)]), poses


def loss_and_grad(sim: DiffSim, start: Start, actions, loss_fn) -> tuple[float, np.ndarray]:
    """loss_fn(final particles (n,3), final pose (D,)) and its gradient w.r.t. actions (T, A)."""
    a = torch.as_tensor(np.asarray(actions, np.float64)).requires_grad_(True)
    x, poses = episode(sim, start, a)
    loss = loss_fn(x[-1], poses[-1])
    loss.backward()
    return float(loss.detach()), a.grad.numpy()


_TWINS: dict = {}
"""Every twin made, by its sizes and settings: Taichi keys a data-oriented object's compiled kernels
by its id(), so a collected twin's id reused by a new one would run kernels bound to dead fields;
twins are kept, and reused (Taichi never frees fields of its default root anyway)."""


def make_twin(cfg: SimConfig, tool: str, horizon: int | None = None, n_particles: int | None = None,
              dtype=ti.f64) -> DiffSim:
    """The DiffSim for episodes of ``horizon`` actions (default cfg.horizon) at cfg's sizes (made once)."""
    from softgpt_cli.sim.engine import _TAICHI, init_taichi
    if "settings" not in _TAICHI:
        init_taichi(deterministic=cfg.deterministic, threads=cfg.threads)
    T = cfg.horizon if horizon is None else int(horizon)
    S = T * cfg.lqt_points * cfg.substeps
    key = (_TAICHI.get("generation"), cfg, tool, S, int(n_particles or cfg.n_particles), dtype)
    if key not in _TWINS:
        _TWINS[key] = DiffSim(cfg, tool, S, n_particles, dtype)
    return _TWINS[key]
