"""The maximum-exploration stage: SAC rewarded for deforming the dough, recorded to HDF5.

Each episode's own initial state plays the target (paper section III-B): the
environment (``DoughEnv(target="initial")``) rewards the growth of the shape loss
10 density + 10 SDF against it, minus the change of the tool-dough contact loss;
the explorer adds a pull to the dough of the same size as the shape reward
(``contact_shaping``) and starts the tool touching the dough (``start_clearance``).

Resumable: after each episode the agent's checkpoint (with the finished
episode inside it) is saved atomically, then the episode is written. A kill at
any point loses at most the episode in progress; on resume, a checkpointed
episode the file lacks is written first, so nothing is lost or duplicated.
"""
from __future__ import annotations

import json
import shutil
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from softgpt_cli import dataformat as fmt
from softgpt_cli.checkpoint import as_numpy, load_checkpoint, save_checkpoint
from softgpt_cli.common import Console, log, warn
from softgpt_cli.config import Recipe
from softgpt_cli.errors import UserError
from softgpt_cli.world import TABLE1, TOOLS, cells, check_pair

def features(obs: dict, t: int, horizon: int) -> np.ndarray:
    """What the explorer sees: tool pose, dough centroid/spread/extent, a coarse occupancy, time."""
    pts = obs["points"]
    lo, hi = pts.min(0), pts.max(0)
    hist, _ = np.histogramdd(pts, bins=4, range=[(0, 1)] * 3)
    return np.concatenate([obs["pose"], pts.mean(0), pts.std(0), lo, hi,
                           hist.ravel() / len(pts), [t / horizon]]).astype(np.float32)


def contact_shaping(before: dict, after: dict, weight: float, bonus: float) -> float:
    """The explorer's pull to the dough: weight x (d_before - d_after) + bonus x contact.

    d = sqrt(contact loss) is a distance in dough units, so the pull is potential-based (it
    telescopes over an episode) and of the size of the shape reward, unlike the squared term.
    """
    d = lambda m: float(np.sqrt(max(m["contact_loss"], 0.0)))  # noqa: E731
    return weight * (d(before) - d(after)) + bonus * float(bool(after["contact"]))


def feature_dim(tool: str) -> int:
    return TOOLS[tool].pose_dim + 12 + 64 + 1


def episode_seed(seed: int, shard: int, cell: int, episode: int) -> int:
    """Disjoint per (seed, shard, cell, episode) for shard < 100 and episode < 1e6."""
    return seed * 10**9 + shard * 10**7 + cell * 10**6 + episode


@dataclass(frozen=True)
class Job:
    tool: str
    shape: str
    samples: int
    """Stop at this many contact samples (0: use episodes)."""
    episodes: int


def settings_of(recipe: Recipe, seed: int, shard: tuple[int, int]) -> dict:
    """What must match for a rerun to continue the same output (targets may grow)."""
    ex = replace(recipe.explore, samples=0, episodes=0, scale=1.0)
    return {"stage": "explore", "seed": seed, "shard": list(shard),
            "recipe": Recipe(sim=recipe.sim, explore=ex).section_hash("sim", "explore")}


class CellExplorer:
    """Runs one Table 1 cell: env + agent + the episode loop."""

    def __init__(self, job: Job, recipe: Recipe, seed: int, shard: tuple[int, int], device: str,
                 ckpt_path: Path):
        from softgpt_cli.rl.sac import SAC
        from softgpt_cli.sim.env import DoughEnv

        self.job, self.recipe, self.seed, self.shard = job, recipe, seed, shard
        self.cell_index = cells().index((job.tool, job.shape))
        self.env = DoughEnv(job.tool, job.shape, recipe.sim, target="initial", device=device)
        ex = recipe.explore
        self.agent = SAC(feature_dim(job.tool), TOOLS[job.tool].action_dim, ex.hidden, ex.lr, ex.gamma,
                         ex.tau, ex.buffer_size, seed=episode_seed(seed, shard[0], self.cell_index, 999_999))
        self.ckpt_path = ckpt_path
        self.episodes_done = 0
        self.next_index = 0
        self.pending = None
        self.on_step = None  # called as on_step(steps, contact steps) after each step: the progress bar
        if ckpt_path.exists():
            ck = load_checkpoint(ckpt_path, "explore agent checkpoint", keys=("agent", "pending"))
            self.agent.load_state_dict(ck["agent"])
            self.episodes_done, self.pending = ck["episodes_done"], as_numpy(ck["pending"])
            self.next_index = ck["next_index"]

    def save(self, pending) -> None:
        save_checkpoint(self.ckpt_path, {"agent": self.agent.state_dict(), "episodes_done": self.episodes_done,
                                         "next_index": self.next_index, "pending": pending})

    def run_episode(self, index: int, contact_left: int | None):
        """One episode; returns (data, attrs) or None when the simulator blew up at once."""
        ex, horizon = self.recipe.explore, self.recipe.sim.horizon
        ep_seed = episode_seed(self.seed, self.shard[0], self.cell_index, index)
        obs, info = self.env.reset(seed=ep_seed)
        p = self.env.particles()  # the same dough, the tool at the explorer's own clearance
        obs, info = self.env.reset(options={"particles": p, "pose": self.env.tool.initial_pose(p, ex.start_clearance)})
        frames = {"points": [obs["points"]], "tool_pose": [obs["pose"]], "action": [], "reward": [], "contact": []}
        particles = [self.env.particles()] if ex.record_particles else None
        feat = features(obs, 0, horizon)
        prev = info
        n_contact = 0
        for t in range(horizon):
            learning = self.agent.global_step >= ex.learning_starts
            a = self.agent.act(feat) if learning else self.agent.random_action()
            obs, r, terminated, truncated, info = self.env.step(a)
            if info.get("blowup", False):
                warn(f"{self.job.tool}/{self.job.shape} episode {index}: simulator blew up at step {t}; "
                     f"episode ended, the bad frame is not recorded")
                break
            r += contact_shaping(prev, info, ex.contact_weight, ex.contact_bonus)
            next_feat = features(obs, t + 1, horizon)
            self.agent.buffer.add(feat, a, r, next_feat, float(terminated))
            self.agent.global_step += 1
            if learning:
                for _ in range(ex.updates_per_step):
                    self.agent.update(ex.batch_size)
            frames["points"].append(obs["points"])
            frames["tool_pose"].append(obs["pose"])
            frames["action"].append(a)
            frames["reward"].append(r)
            frames["contact"].append(bool(info["contact"]))
            if particles is not None:
                particles.append(self.env.particles())
            n_contact += bool(info["contact"])
            feat, prev = next_feat, info
            if self.on_step is not None:
                self.on_step(t + 1, n_contact)
            if terminated or truncated or (contact_left is not None and n_contact >= contact_left):
                break
        if not frames["action"]:
            return None
        data = {k: np.asarray(v) for k, v in frames.items()}
        data["action"] = data["action"].astype(np.float32)
        if particles is not None:
            data["particles"] = np.asarray(particles, np.float32)
        attrs = {"seed": ep_seed, "final_loss": float(prev["loss"]),
                 "final_density_loss": float(prev["density_loss"]), "final_sdf_loss": float(prev["sdf_loss"]),
                 "shape_params": json.dumps(getattr(self.env, "shape_params", {}), default=float)}
        return data, attrs


def explore(output: Path, jobs: list[Job], recipe: Recipe, seed: int, device: str,
            shard: tuple[int, int] = (0, 1), overwrite: bool = False, keep_agents: bool = False) -> Path:
    """Fill each job's cell of ``output`` (resuming) and finalise the file.

    The agents' checkpoints (``OUT.h5.agents/``) are removed after success unless ``keep_agents``
    (keep them to grow the file later with the same learning agents)."""
    from softgpt_cli.sim.engine import init_taichi

    for j in jobs:
        check_pair(j.tool, j.shape)
    init_taichi(device, recipe.sim.deterministic, recipe.sim.threads)  # a bad device fails before any file
    writer = fmt.DatasetWriter(output, "interaction", recipe.to_json(), seed, [],
                               settings_of(recipe, seed, shard), overwrite=overwrite)
    agents_dir = output.with_name(output.name + ".agents")
    try:
        if writer.fresh:  # agents of a run that never wrote an episode, or of an overwritten one
            shutil.rmtree(agents_dir, ignore_errors=True)
        agents_dir.mkdir(exist_ok=True)
        counts = [writer.count(j.tool, j.shape) for j in jobs]
        done = [_progress(c, j) for c, j in zip(counts, jobs)]
        total = sum(j.samples or j.episodes for j in jobs)
        unit = "contact samples" if all(j.samples for j in jobs) else "episodes"
        if sum(done) >= total:
            log(f"{output} is already complete ({sum(done)} of {total} {unit})")
        elif sum(done):
            log(f"resuming {output} at {sum(done)} of {total} {unit}")
        Console.progress_note(sum(done), total, unit)
        with Console.progress() as progress:
            for i, job in enumerate(jobs):
                before = sum(done[:i])
                _explore_cell(writer, job, recipe, seed, device, shard, agents_dir, progress,
                              lambda n, b=before: Console.progress_note(b + n, total, unit))
        writer.finalize()
    finally:
        writer.close()
        if agents_dir.is_dir() and not any(agents_dir.iterdir()):
            agents_dir.rmdir()  # a run that stopped before its first episode leaves nothing behind
    if not keep_agents:
        shutil.rmtree(agents_dir, ignore_errors=True)
    return output


def _progress(c: dict, job: Job) -> int:
    goal = job.samples or job.episodes
    return min(goal, c["contact"] if job.samples else c["episodes"])


def _done(c: dict, job: Job) -> bool:
    return c["contact"] >= job.samples if job.samples else c["episodes"] >= job.episodes


def _explore_cell(writer, job, recipe, seed, device, shard, agents_dir, progress, note=lambda n: None) -> None:
    c = writer.count(job.tool, job.shape)
    goal = job.samples or job.episodes
    bar = progress.add_task(f"explore {job.tool}/{job.shape} ({'contact samples' if job.samples else 'episodes'})",
                            total=goal, completed=_progress(c, job))
    if _done(c, job):
        return
    cell = CellExplorer(job, recipe, seed, shard, device, agents_dir / f"{job.tool}__{job.shape}.pt")
    if cell.pending is not None and c["episodes"] < cell.episodes_done:
        writer.write_episode(job.tool, job.shape, *cell.pending)  # checkpointed but not yet written
        c = writer.count(job.tool, job.shape)
    horizon = recipe.sim.horizon
    # step-level progress: a fraction of an episode per step, or the contact samples so far
    cell.on_step = lambda t, n: progress.update(bar, completed=min(goal, (
        c["contact"] + n if job.samples else c["episodes"] + t / horizon)))
    t0 = time.perf_counter()
    index = max(c["episodes"], cell.next_index)  # attempts, blown-up ones included
    blowups = 0
    while not _done(c, job):
        left = job.samples - c["contact"] if job.samples else None
        result = cell.run_episode(index, left)
        index += 1
        if result is None:
            blowups += 1
            if blowups >= MAX_BLOWUPS:
                raise UserError(_blowup_message(job, recipe, blowups))
            continue
        blowups = 0
        if not recipe.explore.keep_noncontact:
            result = (_only_contact(result[0]), result[1])
            if result[0] is None:
                continue
        cell.episodes_done, cell.next_index = c["episodes"] + 1, index
        cell.save(pending=result)
        writer.write_episode(job.tool, job.shape, *result)
        c = writer.count(job.tool, job.shape)
        progress.update(bar, completed=_progress(c, job))
        note(_progress(c, job))
    log(f"{job.tool}/{job.shape}: {c['episodes']} episodes, {c['contact']} contact samples "
        f"({time.perf_counter() - t0:.1f} s)")


MAX_BLOWUPS = 3
"""Episodes in a row that blow up at their first step before explore gives up: the settings
make the simulation unstable, and retrying with new seeds would never end."""


def _blowup_message(job: Job, recipe: Recipe, n: int) -> str:
    sim = recipe.sim
    # The substep is derived from the CFL limit (sim/config.py): its safety factor is the knob.
    fix = f"lower sim.cfl_safety (now {sim.cfl_safety:g}, substep {sim.substep:.3g} s)"
    return (f"the simulator blew up at the first step of {n} episodes in a row ({job.tool}/{job.shape}): "
            f"the substep is too long for this grid and material (CFL limit); {fix}, or lower "
            f"sim.move_scale (now {sim.move_scale:g}) if the tool moves too fast")


def _only_contact(data: dict):
    """Keep the frames around contact steps only (the option keep_noncontact=false).

    An episode is a sequence, so steps are kept as runs: the episode is cut to
    the longest contiguous run of contact steps.
    """
    contact = data["contact"]
    best, start = (0, 0), None
    for t, c in enumerate(contact):
        if c:
            start = t if start is None else start
            if t - start + 1 > best[1] - best[0]:
                best = (start, t + 1)
        else:
            start = None
    s, e = best
    if e == s:
        return None
    out = {k: v[s:e] if k in ("action", "reward", "contact") else v[s:e + 1] for k, v in data.items()}
    return out


def jobs_for(tool: str | None, shape: str | None, all_cells: bool, samples: int, episodes: int,
             scale: float) -> list[Job]:
    if all_cells:
        return [Job(t, s, max(1, int(round(TABLE1[(t, s)] * scale))), 0) for t, s in cells()]
    check_pair(tool, shape)
    return [Job(tool, shape, samples, episodes)]
