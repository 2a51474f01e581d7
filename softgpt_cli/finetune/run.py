"""The finetune trainer: the loop around a ThinkingSAC agent, its schedule, log and checkpoint.

Each real step: the dough's surface cloud -> skeleton -> eps = E(s_t) (frozen
perception), the agent picks an action (the next tool pose, relative to the
current one), the env drives the tool there through LQT. Every ``update_every``
real steps the actor, critics and reward model take ``updates_per_interval``
gradient steps; every ``softgpt_every`` the variant's world model (sr, full)
takes ``softgpt_updates`` steps of its own loss on the run's real episodes.

Episodes run in rounds of ``round_episodes`` (rl/rounds.py): a round's episodes act with
the policy as at its start and run on ``envs`` scenes at once; then their steps are replayed
in episode order, each real step followed by the updates above, so the log does not depend
on ``envs``.

Resumable: after each round its log rows are appended, then one checkpoint dict
(agent with buffer and RNG, the round's acting policy, world model, the log rows, counters,
settings, model hashes) is written over the output atomically. A rerun with the same settings
restores it and rewrites the log from the checkpoint's rows, so the log, the buffer and the
schedule continue without gaps or repeats (a kill mid-round redoes that round).
"""
from __future__ import annotations

import json
import os
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from softgpt_cli import dataformat as fmt
from softgpt_cli import seeds
from softgpt_cli.checkpoint import as_numpy, atomic_write, save_checkpoint
from softgpt_cli.common import Console, log, warn
from softgpt_cli.config import Recipe
from softgpt_cli.errors import UserError
from softgpt_cli.sim.metrics import METRICS
from softgpt_cli.finetune.agent import policy_obs  # noqa: F401 (also imported from here)
from softgpt_cli.finetune.policy import CHECKPOINT_KIND, CHECKPOINT_VERSION, read_checkpoint
from softgpt_cli.finetune.variants import get_variant
from softgpt_cli.sim.vec import Episode
from softgpt_cli.world import TOOLS, get_task



def episode_seed(seed: int, episode: int) -> int:
    """A real episode's seed (softgpt_cli/seeds.py: disjoint from every other stream)."""
    return seeds.seed("finetune", seed=seed, episode=episode)


def log_path_for(output: Path) -> Path:
    """policy.pt -> policy.log.jsonl, beside the checkpoint."""
    return output.with_name(output.stem + ".log.jsonl")


def settings_of(task: str, variant: str, recipe: Recipe, seed: int, hashes: dict) -> dict:
    """What must match for a rerun to continue a run (more episodes may be asked for)."""
    ft = replace(recipe.finetune, episodes=0, variant="", threads=0)
    return {"stage": "finetune", "task": task, "variant": variant, "seed": seed, "seeds": seeds.VERSION, **hashes,
            "recipe": Recipe(sim=recipe.sim, finetune=ft).section_hash("sim", "finetune")}


GATE_EPISODES = 10
"""finetune.think_gate: the last real episodes with contact steps whose world-model error sets the horizon."""


def gated_horizon(rows: list[dict], H: int) -> int:
    """finetune.think_gate's horizon before the next episode's updates: H where the world model's
    H-step latent error summed over the last GATE_EPISODES logged episodes with contact steps (their
    wm/* columns) is below persistence's, else 1 where its 1-step error is, else 0; H while none
    is logged. Read from the log rows alone, so a resumed run gates as the uninterrupted one."""
    recent = [r for r in rows if r.get("wm/1step_frames")][-GATE_EPISODES:]
    if not recent:
        return H
    for h in (H, 1):
        model = sum(r.get(f"wm/{h}step_model_sum", 0.0) for r in recent)
        persistence = sum(r.get(f"wm/{h}step_persistence_sum", 0.0) for r in recent)
        if model < persistence:  # both 0 where no episode had h steps of contact
            return h
    return 0


def _append_row(path: Path, row: dict) -> None:
    with open(path, "a") as f:
        f.write(json.dumps(row) + "\n")
        f.flush()
        os.fsync(f.fileno())


def _write_rows(path: Path, rows: list[dict]) -> None:
    atomic_write(path, "".join(json.dumps(r) + "\n" for r in rows))


class Models:
    """The pre-trained SoftGPT (loaded) and the skeleton model file, with both files' hashes."""

    def __init__(self, model_path: Path, skeleton_path: Path | None, device: str, goals_path: Path | None = None):
        from softgpt_cli.worldmodel.model import load_softgpt, resolve_skeleton
        self.model_path, self.goals_path = model_path, goals_path
        self.encoder, self.ckpt = load_softgpt(model_path, device)
        self.skeleton_path = resolve_skeleton(model_path, self.ckpt, skeleton_path)
        self.hashes = {"model_sha256": fmt.file_sha256(model_path),
                       "skeleton_sha256": fmt.file_sha256(self.skeleton_path)}
        if goals_path is not None and Path(goals_path).is_file():  # a missing bank: refused just after
            self.hashes["goals_sha256"] = fmt.file_sha256(goals_path)


class RealEpisode(Episode):
    """One real episode as its scene runs it: the policy's observations, actions and rewards, and the
    perception of each frame, kept for the replay after the round (``Finetuner.replay``); with
    hindsight relabelling (``finetune.relabel``) also the particles of each state."""

    def __init__(self, tuner: "Finetuner", index: int, act):
        super().__init__(episode_seed(tuner.seed, index))  # the seed draws a (start, goal) pair of the bank
        self.tuner, self.index, self.policy = tuner, index, act
        self.steps: list[tuple] = []  # (o, a, r, o2, done, link, link2, t): the replay buffer's rows
        self.reads = ("particles",) if tuner.recipe.finetune.relabel > 0 else ()
        self.particles: list[np.ndarray] = []  # s_0 .. s_n, with reads only

    def start(self, obs, info, extra) -> None:
        self.goal = self.tuner.goals[info["goal"]]
        self.goal_eps = self.tuner.goal_embedding(self.goal)
        self.frame = self.tuner.perceive(obs["points"])
        self.frames, self.poses, self.contacts, self.ret, self.info = [self.frame], [obs["pose"]], [], 0.0, info
        if self.reads:
            self.particles = [extra["particles"]]

    def obs_vector(self, frame: dict, pose, t: int) -> np.ndarray:
        return policy_obs(frame["eps"], self.goal_eps, pose, t, self.tuner.recipe.sim.horizon)

    def act(self, obs, t: int) -> np.ndarray:
        self.o = self.obs_vector(self.frame, obs["pose"], t)
        self.a = self.policy(self.o, t)  # the policy's action: what the buffer keeps
        return self.tuner.prior.env_action(t, self.a, self.goal_eps, self.frame["eps"], obs["pose"])

    def record(self, obs, reward, terminated, truncated, info, extra) -> bool:
        t = len(self.steps)
        if info.get("blowup", False):
            warn(f"episode {self.index}: the simulator blew up at step {t}; the episode ends there")
            return True
        frame2 = self.tuner.perceive(obs["points"])
        # The episode's end at T is terminal for the critic: the task's return stops there and the
        # policy sees t/T, so bootstrapping from a state at t = T (never the start of a stored
        # transition) would add a value the critic only extrapolates.
        done = float(terminated or truncated)
        self.steps.append((self.o, self.a, reward, self.obs_vector(frame2, obs["pose"], t + 1), done,
                           self.frame["link"], frame2["link"], t))
        self.ret += reward
        self.frames.append(frame2)
        self.poses.append(obs["pose"])
        self.contacts.append(bool(info.get("contact", False)))
        self.frame, self.info = frame2, info
        if self.reads:
            self.particles.append(extra["particles"])
        return False


class Finetuner:
    """One run: scenes, frozen perception, the agent, the world model and the counters."""

    def __init__(self, task: str, variant: str, models: Models, recipe: Recipe, seed: int, device: str,
                 bank, prior, envs: int = 1, demos: list[dict] | None = None):
        import torch
        from softgpt_cli.finetune.agent import ThinkingSAC
        from softgpt_cli.finetune.latent import Perception, SoftGPTDynamics, world_model_for
        from softgpt_cli.finetune.latent import pose_fn
        from softgpt_cli.rl.rounds import Acting
        from softgpt_cli.sim.vec import Scenes
        from softgpt_cli.skeleton.train import load_skeleton_model, skeleton_record

        self.task, self.variant, self.recipe, self.seed = task, get_variant(variant), recipe, seed
        self.device = device
        self.tool = get_task(task).tool
        encoder = models.encoder
        skeleton_model = load_skeleton_model(models.skeleton_path, device)
        self.skeleton_record = skeleton_record(skeleton_model)
        self.paths = {"model": str(models.model_path), "skeleton": str(models.skeleton_path),
                      "goals": str(models.goals_path)}
        self.hashes = models.hashes
        self.encoder_record = {k: models.ckpt[k] for k in ("model_config", "model")}
        self.encoder_record["sim"] = models.ckpt.get("sim")  # what the world model was trained on (evaluate warns)
        self.perceive = Perception(skeleton_model, encoder, device)
        ft, spec = recipe.finetune, TOOLS[self.tool]
        self.prior = prior  # finetune/prior.py: the policy's action -> the env's
        # no more scenes than a round has episodes: the others would idle
        self.scenes = Scenes(task, min(envs, ft.round_episodes), recipe.sim, device, goals=models.goals_path,
                             split="train")
        self.goals = {f"{g.split}/{g.index}": g for g in bank.split("train")}
        from softgpt_cli.finetune.goal_input import make_goal_input
        self.goal_input = make_goal_input(ft, task, recipe.sim, bank.split("train"), self.perceive, seed)
        self._goal_eps = {}  # the goal input per goal, encoded once
        self.world_model = self.wm_optimizer = dynamics = None
        self.pretrained = encoder  # the pre-trained SoftGPT: measured on the real episodes when none thinks
        if self.variant.thinking:
            self.world_model = world_model_for(self.variant, encoder, seed)
            params = [p for p in self.world_model.parameters() if p.requires_grad]
            self.wm_optimizer = torch.optim.Adam(params, lr=ft.softgpt_lr)
            dynamics = SoftGPTDynamics(self.world_model, self.tool, pose_fn(self.scenes))
        goal_dim, goal_extra = self.goal_input.layout
        self.agent = ThinkingSAC(self.perceive.latent_dim, spec.pose_dim, spec.action_dim, self.perceive.n_nodes,
                                 variant, ft.hidden, ft.lr, ft.gamma, ft.tau, ft.buffer_size, ft.think_horizon,
                                 ft.lam, dynamics, seed=seed, device=device, horizon=recipe.sim.horizon,
                                 alpha0=ft.alpha0, target_entropy=ft.target_entropy * spec.action_dim,
                                 pooled=ft.policy_input == "pooled", prior=self.prior,
                                 think_dropout=ft.think_dropout,
                                 goal_dim=goal_dim, goal_extra=goal_extra,
                                 zero_init=ft.residual_init == "zero", prior_weight=ft.prior_weight,
                                 critic_dropout=ft.critic_dropout)
        self.demos = demos  # finetune.demos's demonstrations (demos/record.py read_demos), or None
        self.demo_record = {}  # what seeding with them gave (finetune/demos.py), kept in the checkpoint
        self.relabeller, self.relabel_credit = None, 0.0
        if ft.relabel > 0:
            from softgpt_cli.finetune.relabel import Relabeller
            self.relabeller = Relabeller(self.goal_input, self.perceive.latent_dim, self.agent.goal_dim, recipe.sim,
                                         self.prior)
        self.acting = Acting(ft.round_episodes)
        # the variants that do not think are ~10x cheaper per update: give them more of them
        self.updates_per_interval = ft.updates_per_interval if self.variant.thinking \
            else ft.plain_updates_per_step * ft.update_every
        self.wm_rng = np.random.default_rng(seed + 7919)
        self.graph_episodes: list[dict] = []
        self.rows: list[dict] = []
        self.wall = 0.0
        self.settings = settings_of(task, variant, recipe, seed, self.hashes)

    def seed_with_demos(self) -> None:
        """A new run's start with demonstrations: their rows pinned in the buffer, the actor cloned on
        them, their graphs among the world model's episodes (MoDem's first two phases)."""
        from softgpt_cli.finetune.demos import clone, demo_rows
        ft = self.recipe.finetune
        rows, graphs, gap = demo_rows(self.demos, self, repr(ft.demos))
        for ep in rows:
            for o, a, r, o2, done, link, link2, t in ep:
                self.agent.buffer.add(o, a, r, o2, done, link, link2, step=t)
        self.agent.buffer.pin()
        bc = clone(self.agent, rows, ft.bc_steps, ft.batch_size, np.random.default_rng(self.seed + 104729))
        self.demo_record = {"path": ft.demos, **gap, **bc}
        if self.world_model is not None:
            self.graph_episodes += graphs

    def fit_prior(self, ck: dict | None = None) -> None:
        """A closed-loop prior's action reader (finetune.prior = "actions"): the checkpoint's when resuming,
        else fitted on the training goals' own paths (finetune/action_reader.py)."""
        if not self.prior.closed_loop or self.prior.reader is not None:
            return
        from softgpt_cli.finetune.action_reader import ActionReader, fit_action_reader
        if ck is not None and ck.get("action_reader") is not None:
            self.prior.reader = ActionReader.from_record(ck["action_reader"])
            return
        t0 = time.perf_counter()
        self.prior.reader = fit_action_reader(self.task, self.recipe.sim, list(self.goals.values()), self.scenes,
                                              self.perceive, self.goal_embedding, self.seed,
                                              program=self.goal_input.joined is not None)
        fit = self.prior.reader.fit
        log(f"action reader fitted on {fit['goals']} training goals' paths ({fit['rows']} steps, "
            f"{time.perf_counter() - t0:.0f} s): cross-validated R^2 "
            + ", ".join(f"{k} {v['cv_r2']:.2f}" for k, v in fit["cv"].items()))

    def goal_embedding(self, goal) -> np.ndarray:
        """The goal input of a bank goal (its particles against its own start), encoded once."""
        key = (goal.split, goal.index)
        if key not in self._goal_eps:
            self._goal_eps[key] = self.goal_input(goal.particles, goal.initial_particles)
        return self._goal_eps[key]

    # ------------------------------------------------------------ one round (rl/rounds.py)
    def run_round(self, start: int, stop: int, on_step=None) -> list[dict]:
        """Episodes start..stop-1 of one round: collected with the round's policy, then replayed
        in order with the schedule's updates; returns their log rows."""
        t0 = time.perf_counter()
        self.acting.begin(start, self.agent)
        ft, act_dim = self.recipe.finetune, TOOLS[self.tool].action_dim
        episodes = [RealEpisode(self, i, self.acting.actor_for(episode_seed(self.seed, i), ft.learning_starts, act_dim))
                    for i in range(start, stop)]
        self.scenes.run(episodes, on_step)
        share = (time.perf_counter() - t0) / len(episodes)  # the scenes ran together: an equal share each
        gate, rows = ft.think_gate and self.variant.thinking, []
        for ep in episodes:
            if gate:
                self.agent.H = gated_horizon(self.rows + rows, ft.think_horizon)
            row = self.replay(ep, share)
            rows.append(row | {"think/horizon": self.agent.H} if gate else row)
        return rows

    def replay(self, ep: RealEpisode, collect_time: float) -> dict:
        """Episode ``ep``'s steps into the buffer, each followed by the updates the schedule gives
        that real step; returns its log row."""
        from softgpt_cli.finetune.latent import graph_episode, train_world_model
        ft, agent = self.recipe.finetune, self.agent
        t0, stats = time.perf_counter(), {}
        if agent.buffer.pinned:
            agent.buffer.demo_share = ft.demo_ratio * ft.demo_decay ** ep.index
        for o, a, r, o2, done, link, link2, t in ep.steps:
            agent.buffer.add(o, a, r, o2, done, link, link2, step=t)
            agent.global_step += 1
            step = agent.global_step
            if step >= ft.learning_starts and step % ft.update_every == 0:
                for _ in range(self.updates_per_interval):
                    stats |= agent.update(ft.batch_size)
            if self.world_model is not None and step % ft.softgpt_every == 0 and self.graph_episodes:
                stats |= train_world_model(self.world_model, self.wm_optimizer, self.graph_episodes,
                                           ft.softgpt_updates, ft.softgpt_batch_size, self.wm_rng,
                                           self.recipe.pretrain)
        relabelled = self.relabel(ep)
        graphs = graph_episode(ep.frames, ep.poses, ep.contacts, self.tool) if ep.contacts else None
        wm_row = self.world_model_error(graphs, ep) if graphs is not None else {}
        if self.world_model is not None and graphs is not None:
            self.graph_episodes.append(graphs)
        self.wall += collect_time + time.perf_counter() - t0
        row = {"episode": ep.index, "task": self.task, "variant": self.variant.name, "seed": self.seed,
               "goal": f"{ep.goal.split}/{ep.goal.index}", "return": ep.ret,
               **{m: float(ep.info.get(m, float("nan"))) for m in METRICS},
               "steps": len(ep.contacts), "env_steps": agent.global_step, "imagined_steps": agent.imagined_steps,
               "updates": agent.n_updates, "wall_time": round(self.wall, 3),
               **({"relabelled_rows": relabelled, "relabel_dropped": self.relabeller.dropped}
                  if self.relabeller is not None else {}),
               **({"demo_share": round(agent.buffer.demo_share, 6)} if agent.buffer.pinned else {})}
        return row | wm_row | {k: round(v, 6) for k, v in stats.items() if k != "charts/imagined_steps"}

    def relabel(self, ep: RealEpisode) -> int:
        """Episode ``ep``'s hindsight copies into the buffer (finetune/relabel.py): relabel / (1 - relabel)
        copies per episode, the fraction carried on to the next; returns the rows added."""
        if self.relabeller is None:
            return 0
        from softgpt_cli.finetune.relabel import env_target
        share = self.recipe.finetune.relabel
        self.relabel_credit += share / (1 - share)
        copies = int(self.relabel_credit + 1e-9)
        self.relabel_credit -= copies
        added = 0
        for rows in self.relabeller.rows(ep.steps, ep.particles, env_target(ep.goal.particles, self.recipe.sim),
                                         seeds.child(ep.seed, "relabel"), copies):
            for o, a, r, o2, done, link, link2, t in rows:  # consecutive rows: the copy's own history
                self.agent.buffer.add(o, a, r, o2, done, link, link2, step=t)
                added += 1
        return added

    def world_model_error(self, graphs: dict, ep: RealEpisode) -> dict:
        """The world model's open-loop latent error on this real episode before it trains on it, at 1
        step and at the thinking horizon, with persistence's (sums over its contact steps, so that
        episodes add up): the model the variant thinks with, or the pre-trained one (sac, s). For the
        variants with a reward model, also the imagined against the real returns (latent.return_gap),
        from the same rollouts."""
        from softgpt_cli.finetune.latent import return_gap
        from softgpt_cli.worldmodel.graph import ShiftedDataset
        from softgpt_cli.worldmodel.metrics import OpenLoop, rollout_totals
        model = self.world_model if self.world_model is not None else self.pretrained
        H, gap = self.recipe.finetune.think_horizon, self.agent.reward_model is not None
        data = ShiftedDataset([graphs], model.config.window, self.device)
        rollouts = OpenLoop(model, data, H, keep=gap)
        totals = rollout_totals(model, data, H, rollouts)
        out = return_gap(rollouts, self.agent, [s[2] for s in ep.steps], ep.goal_eps) if gap else {}
        for h, n in totals["counts"].items():
            out[f"wm/{h}step_frames"] = n
            for who in ("model", "persistence"):
                out[f"wm/{h}step_{who}_sum"] = round(totals["sums"].get(f"latent/{h}step_{who}", 0.0), 8)
        return out

    # ------------------------------------------------------------ state
    def checkpoint(self) -> dict:
        import torch
        wm = None
        if self.world_model is not None:
            wm = {"model_config": self.encoder_record["model_config"], "model": self.world_model.state_dict(),
                  "optimizer": self.wm_optimizer.state_dict(), "rng": self.wm_rng.bit_generator.state,
                  "episodes": self.graph_episodes}
        return {"kind": CHECKPOINT_KIND, "format_version": CHECKPOINT_VERSION, "task": self.task,
                "variant": self.variant.name,
                "seed": self.seed, "settings": self.settings, "recipe": self.recipe.to_dict(),
                "episodes_done": len(self.rows), "log_rows": list(self.rows), "log_len": len(self.rows),
                "wall_time": self.wall, "paths": self.paths, "hashes": self.hashes,
                "skeleton": self.skeleton_record, "encoder": self.encoder_record,
                "goal_input": self.goal_input.record(),
                "agent": self.agent.state_dict(), "acting": self.acting.state_dict(), "world_model": wm,
                "relabel_credit": self.relabel_credit,
                "demos": self.demo_record or None,
                "action_reader": self.prior.reader.record() if self.prior.reader is not None else None,
                "torch_version": torch.__version__}

    def restore(self, ck: dict) -> None:
        self.agent.load_state_dict(ck["agent"])
        self.acting.load_state_dict(ck.get("acting"), self.agent)
        self.rows, self.wall = list(ck["log_rows"]), ck["wall_time"]
        self.relabel_credit = float(ck.get("relabel_credit", 0.0))
        self.demo_record = ck.get("demos") or {}
        if self.world_model is not None:
            wm = ck["world_model"]
            self.world_model.load_state_dict(wm["model"])
            self.wm_optimizer.load_state_dict(wm["optimizer"])
            self.wm_rng.bit_generator.state = wm["rng"]
            self.graph_episodes = as_numpy(list(wm["episodes"]))


def finetune(task: str, variant: str | None, model_path, skeleton_path, output, recipe: Recipe, seed: int = 0,
             device: str = "cpu", episodes: int | None = None, overwrite: bool = False, goals=None,
             envs: int = 1) -> Path:
    """Train (or continue) the goal-oriented policy of ``variant`` on ``task``; returns ``output``.

    ``model_path``: the pre-trained SoftGPT (None or "shipped": the one in models/).

    Episodes are (start, goal) pairs of the training goals of ``goals`` (a goal bank file;
    default: the task's file in datasets/goals), which must match ``recipe.sim``. ``envs``
    scenes run each round's episodes in parallel; the result does not depend on it.
    """
    from softgpt_cli.sim.vec import check_envs
    get_task(task)
    variant = variant or recipe.finetune.variant
    get_variant(variant)
    check_envs(envs)
    from softgpt_cli.worldmodel.shipped import world_model_path
    output, model_path = Path(output), world_model_path(model_path)
    n_episodes = recipe.finetune.episodes if episodes is None else episodes
    least = 0 if recipe.finetune.demos else 1  # 0 episodes: the behaviour-cloned policy alone
    if n_episodes < least:
        raise UserError(f"--episodes must be at least {least}, got {n_episodes}"
                        + ("" if least == 0 else " (0 is the behaviour-cloned policy alone, with --demos)"))
    from softgpt_cli.common import torch_threads
    from softgpt_cli.sim.goals import bank_or_default
    goals = bank_or_default(task, goals)
    with torch_threads(recipe.finetune.threads):
        return _finetune(task, variant, model_path, skeleton_path, output, recipe, seed, device, n_episodes,
                         overwrite, goals, envs)


def _finetune(task, variant, model_path, skeleton_path, output, recipe, seed, device, n_episodes, overwrite, goals,
              envs):
    from softgpt_cli.finetune.prior import ActionPrior
    from softgpt_cli.rl.rounds import round_end
    from softgpt_cli.sim.engine import init_taichi
    from softgpt_cli.sim.goals import read_bank
    models = Models(model_path, None if skeleton_path is None else Path(skeleton_path), device, goals)
    demos = None
    if recipe.finetune.demos:
        from softgpt_cli.demos.record import read_demos
        demos = read_demos(Path(recipe.finetune.demos), task, recipe.sim)  # another task's or physics': refused
        models.hashes["demos_sha256"] = fmt.file_sha256(recipe.finetune.demos)
    bank = read_bank(goals, task, recipe.sim)  # a missing or mismatched bank fails before Taichi starts
    prior = ActionPrior(task, recipe.sim, recipe.finetune.residual, recipe.finetune.prior)  # and a long program
    from softgpt_cli.worldmodel.shipped import check_sim
    check_sim(models.ckpt.get("sim"), recipe.sim, model_path)  # all inputs are good: warn of other physics
    # after the model files: a wrong file is refused before Taichi starts
    init_taichi(device, recipe.sim.deterministic, recipe.sim.threads)
    settings = settings_of(task, variant, recipe, seed, models.hashes)
    log_file = log_path_for(output)
    ck = None
    if output.exists() and not overwrite:
        ck = read_checkpoint(output)
        if ck["settings"] != settings:
            diff = "; ".join(fmt.settings_diff(ck["settings"], settings, ck.get("recipe"), recipe.to_dict())[:6])
            raise UserError(f"{str(output)!r} was made with other settings ({diff}); "
                            f"use --overwrite to start it anew, or choose another -o")
        if ck["episodes_done"] >= n_episodes:
            _write_rows(log_file, ck["log_rows"])
            log(f"{output} is already complete ({ck['episodes_done']} of {n_episodes} episodes)")
            return output
    output.parent.mkdir(parents=True, exist_ok=True)
    tuner = Finetuner(task, variant, models, recipe, seed, device, bank, prior, envs, demos)
    with tuner.scenes:
        tuner.fit_prior(ck)
        if ck is not None:
            tuner.restore(ck)
            log(f"resuming {output} after {len(tuner.rows)} episodes")
        elif tuner.demos is not None:
            tuner.seed_with_demos()
            save_checkpoint(output, tuner.checkpoint())  # the cloned policy: what 0 episodes give
        _write_rows(log_file, tuner.rows)  # truncate to the checkpoint's rows (or start empty)
        with Console.progress() as progress:
            bar = progress.add_task(f"finetune {task}/{variant}", total=n_episodes, completed=len(tuner.rows))
            index = len(tuner.rows)
            while index < n_episodes:  # one round at a time; rows and checkpoint at its end only
                Console.progress_note(index, n_episodes, "episodes")
                stop = min(round_end(index, recipe.finetune.round_episodes), n_episodes)
                # step-level progress: a fraction of an episode per real step of any scene
                rows = tuner.run_round(index, stop, lambda ep: progress.advance(bar, 1 / recipe.sim.horizon))
                with Console.keep_together():  # the checkpoint and the count after Ctrl-C agree
                    for row in rows:
                        _append_row(log_file, row)
                        tuner.rows.append(row)
                    save_checkpoint(output, tuner.checkpoint())
                    index = stop
                    Console.progress_note(index, n_episodes, "episodes")
                row = rows[-1]
                progress.update(bar, completed=index, description=f"finetune {task}/{variant} IoU {row['iou']:.3f} "
                                                                  f"return {row['return']:.3f}")
    if not tuner.rows:
        log(f"{task}/{variant}: the behaviour-cloned policy, no real episodes")
        return output
    last = tuner.rows[-1]
    log(f"{task}/{variant}: {len(tuner.rows)} episodes, {last['env_steps']} real steps, "
        f"{last['imagined_steps']} imagined, final IoU {last['iou']:.3f} ({tuner.wall:.1f} s)")
    return output
