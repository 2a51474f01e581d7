"""Receding-horizon MPPI with SoftGPT: plan the tool's actions toward a goal shape in imagination.

At every real step t the planner (after TD-MPC2's MPPI, Hansen et al. 2024):

1. perceives the real cloud (frozen Point2Skeleton and encoder: eps_t, skeleton, radii, links)
   and remembers the real steps so far (the world model's memory of eps_k, links, p_{k+1});
2. draws ``samples`` action sequences a_t..a_{t+H-1} around a mean: the task's default program
   (or the policy's imagined actions with ``--policy``), warm-started from the last plan;
3. imagines each with SoftGPT from the real history, as thinking does (eps~_{k+1} =
   SoftGPT(eps~_k, p_{k+1}), p_{k+1} from p_k and a_k as the env maps them), batched over the
   samples, and decodes the last imagined latent into a skeleton with radii;
4. scores each by the goal distance of the last imagined latent: the goal head's mass views and
   moments of it against the goal's own (``plan.distance = "terms"``, worldmodel/goal_head.py), or
   the Chamfer distance of its decoded skeleton to the goal's (points (x, y, z, w r)), or both
   (``"both"``), and refits the mean and spread to the best ``elites`` (weights exp(-cost / temperature));
   where the model scores the elites alike, the mean is kept;
5. after ``iterations``, acts with the first action of the mean (seeded by a policy: only where
   the mean is predicted better than the policy's own sequence by ``seed_margin`` of it, or with
   ``plan.margin = "error"`` by the model's own measured error of that prediction, else as the
   policy does), then replans from the next real observation.

The mean of each iteration is always among the samples, so the plan is never predicted to do
worse than the program or policy it started from. A :class:`Persistence` model (nothing
changes) in place of SoftGPT is the control: every sample then costs the same and the planner
falls back to its starting mean.
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np
import torch

from softgpt_cli.errors import UserError
from softgpt_cli.plan.config import PlanConfig
from softgpt_cli.worldmodel.goal_head import both
from softgpt_cli.worldmodel.model import chamfer


class Persistence(torch.nn.Module):
    """The control world model: every imagined latent is the current one ("nothing changes")."""

    def __init__(self, pose_fn):
        super().__init__()
        self.pose_fn = pose_fn

    def next_pose(self, pose, action):
        return self.pose_fn(pose, action)

    def imagine(self, eps, link, next_pose, memory=None):
        return eps, memory

    def history(self, eps, link, next_pose):
        return None


def _expand(memory, n: int):
    """A batch-1 world-model memory for ``n`` samples (views, no copies)."""
    from softgpt_cli.worldmodel.model import Memory
    if memory is None or memory.tokens is None:
        return None if memory is None else Memory(None)
    kv = None if memory.kv is None else [(k.expand(n, *k.shape[1:]), v.expand(n, *v.shape[1:]))
                                         for k, v in memory.kv]
    return Memory(memory.tokens.expand(n, *memory.tokens.shape[1:]), kv)


class Planner:
    """MPPI on a world model for one task: ``episode(goal, seed)`` -> an act(obs, t) for one episode.

    ``dynamics``: finetune.latent.SoftGPTDynamics (or :class:`Persistence`); ``perceive``:
    finetune.latent.Perception; ``model``: the SoftGPT whose decoder reads imagined latents;
    ``start``: (T, A) env actions the plan starts around (the default program), or ``policy``
    (finetune.policy.Policy) whose imagined actions it starts around instead.
    """

    def __init__(self, cfg: PlanConfig, horizon: int, dynamics, perceive, model, start: np.ndarray,
                 goal_surface, policy=None, head=None, grid: int | None = None, error: float | None = None):
        self.cfg, self.T = cfg, int(horizon)
        self.dynamics, self.perceive, self.model, self.policy = dynamics, perceive, model, policy
        self.start = np.asarray(start, np.float32)  # (T, A)
        self.goal_surface = goal_surface
        self.head, self.grid = head, grid  # the goal head (plan.distance "terms") and the metric's grid
        self.error = error  # plan.margin "error": the model's measured end-distance error, in start units
        self.A = self.start.shape[1]
        self.log: list[dict] = []  # per real step: goal distances, real and predicted, seconds
        self.episodes = 0
        self.model_name = "persistence" if isinstance(dynamics, Persistence) else "SoftGPT"

    def goal_target(self, goal) -> dict[str, torch.Tensor]:
        """What each distance compares with: the goal's own terms (1, D) (its particles' mass views and
        moments), and its skeleton with weighted radii (1, K, 4)."""
        out = {}
        if self.head is not None:
            from softgpt_cli.worldmodel.goal_head import state_terms
            out["terms"] = torch.as_tensor(state_terms(goal.particles, self.grid, self.head.cells))[None]
        if self.cfg.distance != "terms":
            f = self.perceive(self.goal_surface(goal.particles))
            out["skeleton"] = self._points(torch.as_tensor(f["skeleton"])[None], torch.as_tensor(f["radius"])[None])
        return out

    def _points(self, skeleton, radius):
        return torch.cat([skeleton, self.cfg.radius_weight * radius.unsqueeze(-1)], -1)

    def distances(self, eps: torch.Tensor, frame: dict, target: dict, real: bool = False) -> dict[str, torch.Tensor]:
        """Each goal distance (N,) of latents ``eps`` (N, F) imagined from the real state ``frame`` (``real``:
        eps is the frame's own, whose skeleton is the perceived one)."""
        out = {}
        if "terms" in target:
            out["terms"] = self.head.distance(self.head(eps), target["terms"])
        if "skeleton" in target:
            N = eps.shape[0]
            skel = torch.as_tensor(frame["skeleton"])[None]
            rad = torch.as_tensor(frame["radius"])[None]
            if real or isinstance(self.dynamics, Persistence):
                s, r = skel.expand(N, -1, -1), rad.expand(N, -1)
            else:
                s, r = self.model.decode_prediction(eps, torch.as_tensor(frame["eps"])[None], skel, rad)
            out["skeleton"] = chamfer(self._points(s, r), target["skeleton"], squared=True)
        return out

    def cost(self, parts: dict[str, torch.Tensor], scale: dict[str, float]) -> torch.Tensor:
        """The distance the samples are ranked by: the one the recipe names, or with plan.distance "both"
        terms_weight x the terms' plus the rest x the skeleton's, each relative to the episode's real start."""
        if len(parts) == 1:
            return next(iter(parts.values()))
        return both(parts["terms"], parts["skeleton"], scale["terms"], scale["skeleton"], self.cfg.terms_weight)

    def episode(self, goal, seed: int):
        """The planner acting on one episode toward ``goal`` (noise from the episode's ``seed``)."""
        from softgpt_cli import seeds
        self.episodes += 1
        return _Episode(self, goal, seeds.child(seed, "actions"), self.episodes - 1)

    def summary(self) -> dict:
        """Settings, time per real step and per episode, and the goal distance the model predicted one
        step ahead against the real one (beside persistence's: the distance now), from the log."""
        from dataclasses import asdict
        rows = self.log
        by = {}
        for r in rows:
            by.setdefault(r["episode"], {})[r["t"]] = r
        pred, pers = [], []
        for steps in by.values():
            for t, r in steps.items():
                if t + 1 in steps:
                    real = steps[t + 1]["distance_now"]
                    pred.append(abs(r["predicted_next"] - real)), pers.append(abs(r["distance_now"] - real))
        secs = [r["seconds"] for r in rows]
        return {"config": asdict(self.cfg), "model": self.model_name, "real_steps": len(rows),
                "seconds_per_step": round(float(np.mean(secs)), 4) if secs else None,
                "seconds_per_episode": round(float(np.sum(secs)) / max(1, len(by)), 3),
                "kept_policy_share": round(float(np.mean([r["kept_start"] for r in rows])), 4)
                if rows and self.policy is not None else None,
                "one_step_distance_error": {"model": round(float(np.mean(pred)), 6) if pred else None,
                                            "persistence": round(float(np.mean(pers)), 6) if pers else None,
                                            "pairs": len(pred)},
                "per_step": rows}

    @torch.inference_mode()
    def rollout_cost(self, frame: dict, pose: np.ndarray, memory, actions: torch.Tensor, target: dict,
                     scale: dict) -> torch.Tensor:
        """Cost (N,) of action sequences (N, H, A) imagined from the real state ``frame`` at ``pose``."""
        N = actions.shape[0]
        eps = torch.as_tensor(frame["eps"])[None].expand(N, -1)
        link = torch.as_tensor(frame["link"]).long()[None].expand(N, -1)
        p = torch.as_tensor(pose, dtype=torch.float32)[None].expand(N, -1)
        mem = _expand(memory, N)
        for h in range(actions.shape[1]):
            p = self.dynamics.next_pose(p, actions[:, h])
            eps, mem = self.dynamics.imagine(eps, link, p, mem)
        return self.cost(self.distances(eps, frame, target), scale)

    def policy_mean(self, frame, pose, memory, t: int, H: int, goal_vec) -> np.ndarray:
        """The policy's deterministic actions (H, A) along its own imagined rollout, through its prior."""
        from softgpt_cli.finetune.agent import policy_obs
        eps = torch.as_tensor(frame["eps"])[None]
        link = torch.as_tensor(frame["link"]).long()[None]
        p = torch.as_tensor(pose, dtype=torch.float32)[None]
        mem, out = memory, []
        with torch.inference_mode():
            for h in range(H):
                o = policy_obs(eps[0].numpy(), goal_vec, p[0].numpy(), t + h, self.T)
                a = self.policy.prior.env_action(t + h, self.policy.actor.act(o, deterministic=True), goal_vec,
                                                 eps[0].numpy(), p[0].numpy())
                out.append(a)
                p = self.dynamics.next_pose(p, torch.as_tensor(a)[None])
                eps, mem = self.dynamics.imagine(eps, link, p, mem)
        return np.stack(out).astype(np.float32)


class _Episode:
    """One episode's planning state: the real history, the last plan, the goal."""

    def __init__(self, planner: Planner, goal, rng: np.random.Generator, index: int):
        self.p, self.goal, self.rng, self.index = planner, goal, rng, index
        self.target = planner.goal_target(goal)
        self.goal_vec = planner.policy.goal_vector(goal) if planner.policy is not None else None
        self.eps, self.links, self.poses = [], [], []  # real eps_k, links_k, and poses p_k
        self.plan: np.ndarray | None = None  # the last plan's actions after the one acted on
        self.scale: dict | None = None  # each distance of the real start (plan.distance "both")

    def memory(self):
        """The world model's memory of the real steps before now: eps_k, links_k, p_{k+1}, k < t."""
        if len(self.poses) < 2:
            return None
        eps = torch.as_tensor(np.stack(self.eps[:-1]))[None]
        link = torch.as_tensor(np.stack(self.links[:-1])).long()[None]
        nxt = torch.as_tensor(np.stack(self.poses[1:]), dtype=torch.float32)[None]
        with torch.inference_mode():
            return self.p.dynamics.history(eps, link, nxt)

    def __call__(self, obs: dict, t: int) -> np.ndarray:
        p, cfg = self.p, self.p.cfg
        t0 = time.perf_counter()
        frame = p.perceive(obs["points"])
        self.eps.append(frame["eps"]), self.links.append(frame["link"]), self.poses.append(np.asarray(obs["pose"]))
        H = min(cfg.horizon, p.T - t)
        memory = self.memory()
        if p.policy is not None:
            mean = p.policy_mean(frame, obs["pose"], memory, t, H, self.goal_vec)
        else:
            mean = p.start[t:t + H].copy()
            if self.plan is not None:  # warm start: the rest of the last plan, the program after it
                k = min(len(self.plan), H)
                mean[:k] = self.plan[:k]
        with torch.inference_mode():
            now_parts = p.distances(torch.as_tensor(frame["eps"])[None], frame, self.target, real=True)
        if self.scale is None:  # the start's distances: the units of "both" for the whole episode
            self.scale = {k: float(v[0]) for k, v in now_parts.items()}
        scale = self.scale
        sd = np.full_like(mean, cfg.noise)
        start, start_cost, best_cost = mean.copy(), None, None
        for _ in range(cfg.iterations):
            noise = self.rng.standard_normal((cfg.samples, H, p.A)).astype(np.float32)
            acts = np.clip(mean[None] + sd[None] * noise, -1, 1)
            acts[0] = mean  # the mean is always a candidate
            cost = p.rollout_cost(frame, obs["pose"], memory, torch.as_tensor(acts), self.target, scale).numpy()
            order = np.argsort(cost, kind="stable")[:cfg.elites]
            c = cost[order]
            span = float(c[-1] - c[0])
            if best_cost is None:
                start_cost = best_cost = float(cost[0])  # the starting mean's
            if span <= 1e-9 * max(1.0, abs(float(c[0]))):  # the model tells the samples apart no more:
                continue  # keep the mean (persistence plans its starting mean exactly)
            w = np.exp(-(c - c[0]) / (cfg.temperature * span))
            w /= w.sum()
            elite = acts[order]
            new_mean = (w[:, None, None] * elite).sum(0)
            sd = np.clip(np.sqrt((w[:, None, None] * (elite - new_mean) ** 2).sum(0)), cfg.min_noise, cfg.noise)
            mean, best_cost = new_mean.astype(np.float32), min(best_cost, float(c[0]))
        acted = float(p.rollout_cost(frame, obs["pose"], memory, torch.as_tensor(mean[None]), self.target, scale)[0])
        margin = p.error if p.error is not None else cfg.seed_margin * start_cost
        kept = p.policy is not None and not acted < start_cost - margin
        if kept:  # the refit is not predicted better than the policy by the margin: act as the policy
            mean, acted = start, start_cost
        self.plan = mean[1:]
        nxt = float(p.rollout_cost(frame, obs["pose"], memory, torch.as_tensor(mean[None, :1]), self.target, scale)[0])
        now = float(p.cost(now_parts, scale)[0])
        p.log.append({"goal": self.goal.label, "episode": self.index, "t": t, "distance_now": now,
                      "predicted_next": nxt, "predicted_end": acted,
                      "predicted_start": start_cost, "kept_start": kept,
                      "best_sample": best_cost, "imagined_steps": H, "seconds": time.perf_counter() - t0})
        return np.clip(mean[0], -1, 1).astype(np.float32)


# ---------------------------------------------------------------- making one
PERSISTENCE = "persistence"
"""The --model that predicts no change: the control a planner that uses its model must beat."""


def check_plan_config(cfg, sim) -> None:
    """One UserError for planner settings that cannot plan an episode of ``sim.horizon`` steps."""
    if cfg.horizon > sim.horizon:
        raise UserError(f"plan.horizon = {cfg.horizon} is longer than the episode (sim.horizon = {sim.horizon}); "
                        f"give at most {sim.horizon}")
    if cfg.samples < 1:
        raise UserError(f"plan.samples must be at least 1, got {cfg.samples}")
    if cfg.elites > cfg.samples:
        raise UserError(f"plan.elites = {cfg.elites} is more than plan.samples = {cfg.samples}")


def make_planner(task: str, recipe, model, device: str = "cpu", skeleton: Path | None = None):
    """make(policy or None) -> a Planner on ``model`` (a SoftGPT path, "shipped"/None, or "persistence")
    for ``evaluate(planner=...)``; the models are loaded (and a wrong file refused) at once."""
    from softgpt_cli.finetune.goal_input import goal_surface
    from softgpt_cli.finetune.latent import Perception, SoftGPTDynamics
    from softgpt_cli.sim.programs import program_table
    from softgpt_cli.tools.base import FLOOR_BOUND
    from softgpt_cli.world import get_task, make_tool
    from softgpt_cli.worldmodel.shipped import world_model_path

    t = get_task(task)
    check_plan_config(recipe.plan, recipe.sim)
    persistence = str(model) == PERSISTENCE
    path = world_model_path(None if persistence else model)  # persistence: the shipped model's perception
    if not path.is_file():
        raise UserError(f"world model {str(path)!r} does not exist; give --model shipped, persistence or a "
                        f"softgpt pretrain checkpoint")
    perceive, softgpt, _ = Perception.of_model(path, device, skeleton)
    sim = recipe.sim
    tool = make_tool(t.tool, floor_y=FLOOR_BOUND / sim.grid)  # the env's own tool (sim/engine.py)
    pose_fn = tool.pose_fn(tool.action_scale(sim.move_scale, sim.rotate_scale, sim.gap_scale))
    dynamics = Persistence(pose_fn) if persistence else SoftGPTDynamics(softgpt.eval(), t.tool, pose_fn)
    start = program_table(t.name, sim)
    from softgpt_cli.common import log
    head, cfg, error = None, recipe.plan, None
    if cfg.distance != "skeleton":
        from softgpt_cli.worldmodel.goal_head import HEAD_FILE, load_goal_head
        if cfg.distance == "both" and not (path.parent / HEAD_FILE).is_file():
            log(f"no goal head beside {str(path)!r}: planning on the skeleton distance alone (softgpt goal-head "
                 f"--model {path} makes one)")
            cfg = dataclasses.replace(cfg, distance="skeleton")
        else:
            head, meta = load_goal_head(path)
            fig = meta["figures"].get(t.name, {}).get("imagined", {}).get("end_error")
            if cfg.margin == "error" and cfg.distance == "both" and fig is not None:
                error = float(fig["model"])
            if meta["grid"] != sim.grid:
                raise UserError(f"the goal head beside {str(path)!r} reads a {meta['grid']}^3 mass grid, the recipe's "
                                f"sim has {sim.grid}^3; fit one at this grid (softgpt goal-head) or plan with "
                                f"plan.distance = \"skeleton\"")
    from softgpt_cli import dataformat as fmt
    sha = fmt.file_sha256(path)

    def make(policy):
        if policy is not None and policy.model_sha256 not in (None, sha):
            raise UserError(f"the policy was trained on another world model's perception than {str(path)!r}; "
                            f"plan with the model it was trained with (--model {policy.model_path})")
        if policy is not None and cfg.margin == "error" and error is None:
            log(f"plan.margin = \"error\": no measured error of the \"both\" distance for {t.name} beside "
                f"{str(path)!r}; the fixed margin (plan.seed_margin {cfg.seed_margin}) instead")
        return Planner(cfg, sim.horizon, dynamics, perceive, softgpt, start, goal_surface(sim), policy, head, sim.grid,
                       error)
    return make
