"""The maximum-exploration stage: SAC rewarded for deforming the dough, recorded to HDF5.

Each episode's own initial state plays the target (paper section III-B): the
environment (``DoughEnv(target="initial")``) rewards the growth of the shape loss
10 density + 10 SDF against it, minus the change of the tool-dough contact loss;
the explorer adds a pull to the dough of the same size as the shape reward
(``contact_shaping``), starts the tool touching the dough (``start_clearance``) and ends an
episode (terminal for its critic) once the tool has left the dough for ``release_steps`` steps.

Schedule (rl/rounds.py), so that the file does not depend on ``--envs``: a cell's
episodes (attempts, blown-up ones included) run in rounds of ``explore.round_episodes``
consecutive numbers. Every episode of a round acts with the policy as it was when the
previous round started (one round of lag: the previous round's updates run on a thread
while the scenes run this one; ``explore.overlap_updates`` false: the policy after the
previous round's updates, no thread), with its own noise generator seeded from its episode seed,
and takes random actions at step t while (the agent's steps then) + t < ``learning_starts``.
The round's episodes run on B scenes at once (a scene takes the next as its own ends). When
they are in, the contact budget (``--samples``) and the blow-up count are applied in episode
order (a round may record fewer episodes than it ran), and once the round is whole the
learner replays its kept steps in that order: each goes into the replay buffer followed by
``updates_per_step`` updates once the agent has ``learning_starts`` steps.

Resumable: at the end of each round the agent's checkpoint is saved atomically with the
round's recorded episodes and the steps the learner has yet to replay, then the episodes
are written. A kill at any point loses at most the round in progress (rerun, it gives the
same episodes); on resume, checkpointed episodes the file lacks are written first and the
checkpointed steps are replayed, so nothing is lost or duplicated.
"""
from __future__ import annotations

import json
import shutil
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from softgpt_cli import dataformat as fmt
from softgpt_cli import seeds
from softgpt_cli.checkpoint import as_numpy, load_checkpoint, save_checkpoint
from softgpt_cli.common import Console, log, warn
from softgpt_cli.config import Recipe
from softgpt_cli.errors import UserError
from softgpt_cli.sim.vec import Episode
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
    """An explorer episode's seed (softgpt_cli/seeds.py: disjoint from every other stream)."""
    return seeds.seed("explore", seed=seed, shard=shard, cell=cell, episode=episode)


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
    return {"stage": "explore", "seed": seed, "shard": list(shard), "seeds": seeds.VERSION,
            "recipe": Recipe(sim=recipe.sim, explore=ex).section_hash("sim", "explore")}


class ExploreEpisode(Episode):
    """One explorer episode as its scene runs it: the frames to record and the transitions to replay."""

    start_reads = ("shape_params",)

    def __init__(self, cell: "CellExplorer", index: int, act, contact_left: int | None):
        ex = cell.recipe.explore
        # the tool starts at the explorer's own clearance from the (settled) dough
        super().__init__(episode_seed(cell.seed, cell.shard[0], cell.cell_index, index),
                         {"clearance": ex.start_clearance})
        self.cell, self.index, self.policy, self.contact_left = cell, index, act, contact_left
        self.reads = ("particles",) if ex.record_particles else ()
        self.steps: list[tuple] = []  # (features, action, reward, next features, done): the replay's rows
        self.infos: list[dict] = []  # each step's info (metrics, contact)

    def start(self, obs, info, extra) -> None:
        self.frames = {"points": [obs["points"]], "tool_pose": [obs["pose"]], "action": [], "reward": [], "contact": []}
        self.particles = [extra["particles"]] if "particles" in extra else None
        self.shape_params = extra["shape_params"]
        self.feat, self.prev, self.n_contact = features(obs, 0, self.cell.recipe.sim.horizon), info, 0
        self.apart = 0  # steps in a row that ended without contact

    def act(self, obs, t: int) -> np.ndarray:
        self.a = self.policy(self.feat, t)
        return self.a

    def record(self, obs, reward, terminated, truncated, info, extra) -> bool:
        ex, t, job = self.cell.recipe.explore, len(self.steps), self.cell.job
        if info.get("blowup", False):
            warn(f"{job.tool}/{job.shape} episode {self.index}: simulator blew up at step {t}; "
                 f"episode ended, the bad frame is not recorded")
            return True
        reward += contact_shaping(self.prev, info, ex.contact_weight, ex.contact_bonus)
        self.apart = 0 if info["contact"] else self.apart + 1
        released = 0 < ex.release_steps <= self.apart
        next_feat = features(obs, t + 1, self.cell.recipe.sim.horizon)
        self.steps.append((self.feat, self.a, reward, next_feat, float(terminated or released)))
        self.infos.append(info)
        for k, v in (("points", obs["points"]), ("tool_pose", obs["pose"]), ("action", self.a), ("reward", reward),
                     ("contact", bool(info["contact"]))):
            self.frames[k].append(v)
        if self.particles is not None:
            self.particles.append(extra["particles"])
        self.n_contact += bool(info["contact"])
        self.feat, self.prev = next_feat, info
        return released or (self.contact_left is not None and self.n_contact >= self.contact_left)

    def result(self, steps: int):
        """(data, attrs) of the episode's first ``steps`` steps, or None when it has none."""
        if steps == 0:
            return None
        data = {k: np.asarray(v[:steps + 1] if k in ("points", "tool_pose") else v[:steps])
                for k, v in self.frames.items()}
        data["action"] = data["action"].astype(np.float32)
        if self.particles is not None:
            data["particles"] = np.asarray(self.particles[:steps + 1], np.float32)
        last = self.infos[steps - 1]  # the metrics of the last kept step
        attrs = {"seed": self.seed, "final_loss": float(last["loss"]),
                 "final_density_loss": float(last["density_loss"]), "final_sdf_loss": float(last["sdf_loss"]),
                 "shape_params": json.dumps(self.shape_params, default=float)}
        return data, attrs


class CellExplorer:
    """Runs one Table 1 cell: scenes + agent + rounds of episodes (rl/rounds.py)."""

    def __init__(self, job: Job, recipe: Recipe, seed: int, shard: tuple[int, int], device: str,
                 ckpt_path: Path, envs: int = 1):
        from softgpt_cli.rl.rounds import Acting
        from softgpt_cli.rl.sac import SAC
        from softgpt_cli.sim.vec import Scenes

        self.job, self.recipe, self.seed, self.shard = job, recipe, seed, shard
        self.cell_index = cells().index((job.tool, job.shape))
        ex = recipe.explore
        self.scenes = Scenes((job.tool, job.shape), min(envs, ex.round_episodes), recipe.sim, device)
        self.agent = SAC(feature_dim(job.tool), TOOLS[job.tool].action_dim, ex.hidden, ex.lr, ex.gamma,
                         ex.tau, ex.buffer_size,
                         seed=seeds.seed("explore-agent", seed=seed, shard=shard[0], cell=self.cell_index))
        self.acting = Acting(ex.round_episodes)
        self.ckpt_path = ckpt_path
        self.episodes_done = 0
        self.next_index = 0
        self.pending: list = []  # the last round's recorded episodes, saved before they are written
        self.unlearned: list = []  # kept steps not yet replayed (a whole round's, or the round's so far)
        if ckpt_path.exists():
            ck = load_checkpoint(ckpt_path, "explore agent checkpoint", keys=("agent", "pending"))
            self.agent.load_state_dict(ck["agent"])
            self.acting.load_state_dict(ck.get("acting"), self.agent)
            self.episodes_done, self.pending = ck["episodes_done"], as_numpy(list(ck["pending"] or []))
            self.unlearned = as_numpy(list(ck.get("unlearned") or []))
            self.next_index = ck["next_index"]

    def save(self, pending: list, unlearned: list) -> None:
        """Checkpoint the agent (the learner idle), the acting copy, the recorded episodes still to
        be written and the steps still to be replayed."""
        save_checkpoint(self.ckpt_path, {"agent": self.agent.state_dict(), "acting": self.acting.state_dict(),
                                         "episodes_done": self.episodes_done, "next_index": self.next_index,
                                         "pending": pending, "unlearned": unlearned})

    def collect(self, start: int, stop: int, contact_left: int | None, on_step=None) -> list[ExploreEpisode]:
        """Episodes start..stop-1 of one round, acting with the round's copy (B scenes at a time)."""
        ex = self.recipe.explore
        episodes = [ExploreEpisode(self, i, self.acting.actor_for(
            episode_seed(self.seed, self.shard[0], self.cell_index, i), ex.learning_starts,
            TOOLS[self.job.tool].action_dim), contact_left) for i in range(start, stop)]
        self.scenes.run(episodes, on_step)
        return episodes

    def kept_steps(self, ep: ExploreEpisode, contact_left: int | None) -> int:
        """How many of ``ep``'s steps fit the contact budget left now (an earlier episode of the
        round may have used it up)."""
        steps = len(ep.steps)
        if contact_left is not None:
            contact = np.cumsum(ep.frames["contact"][:steps])
            steps = min(steps, int(np.searchsorted(contact, contact_left)) + 1)
        return steps

    def learn(self, rows: list, cancelled=None) -> None:
        """Replay transitions (features, action, reward, next features, done) in order: each into
        the buffer, followed by ``updates_per_step`` updates once learning (the learner thread,
        which returns early once ``cancelled`` is set)."""
        ex, agent = self.recipe.explore, self.agent
        for feat, a, r, next_feat, done in rows:
            if cancelled is not None and cancelled.is_set():
                return
            learning = agent.global_step >= ex.learning_starts
            agent.buffer.add(feat, a, r, next_feat, done)
            agent.global_step += 1
            if learning:
                for _ in range(ex.updates_per_step):
                    agent.update(ex.batch_size)


def explore(output: Path, jobs: list[Job], recipe: Recipe, seed: int, device: str,
            shard: tuple[int, int] = (0, 1), overwrite: bool = False, keep_agents: bool = False,
            envs: int = 1) -> Path:
    """Fill each job's cell of ``output`` (resuming) and finalise the file.

    ``envs`` scenes run each round's episodes in parallel; the file does not depend on it.
    The agents' checkpoints (``OUT.h5.agents/``) are removed after success unless ``keep_agents``
    (keep them to grow the file later with the same learning agents)."""
    from softgpt_cli.common import torch_threads
    from softgpt_cli.sim.vec import check_envs

    check_envs(envs)
    with torch_threads(1 if envs > 1 else 0):  # scene workers take the cores: the learner gets one
        return _explore(output, jobs, recipe, seed, device, shard, overwrite, keep_agents, envs)


def _explore(output, jobs, recipe, seed, device, shard, overwrite, keep_agents, envs) -> Path:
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
                              lambda n, b=before: Console.progress_note(b + n, total, unit), envs)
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


def _explore_cell(writer, job, recipe, seed, device, shard, agents_dir, progress, note=lambda n: None,
                  envs: int = 1) -> None:
    c = writer.count(job.tool, job.shape)
    goal = job.samples or job.episodes
    bar = progress.add_task(f"explore {job.tool}/{job.shape} ({'contact samples' if job.samples else 'episodes'})",
                            total=goal, completed=_progress(c, job))
    if _done(c, job):
        return
    cell = CellExplorer(job, recipe, seed, shard, device, agents_dir / f"{job.tool}__{job.shape}.pt", envs)
    with cell.scenes:
        missing = cell.episodes_done - c["episodes"]
        for result in cell.pending[len(cell.pending) - missing:] if missing > 0 else []:
            writer.write_episode(job.tool, job.shape, *result)  # checkpointed but not yet written
        c = writer.count(job.tool, job.shape)
        _explore_rounds(cell, writer, c, progress, bar, note)


def _explore_rounds(cell, writer, c, progress, bar, note) -> None:
    """Rounds of the cell's episodes until it has what it needs; each round's episodes are
    recorded (checkpoint, then the files) in episode order when the round ends, and a whole
    round's steps are replayed on the learner thread while the scenes run the next round."""
    from softgpt_cli.rl.rounds import Background

    learner = Background()
    try:
        _rounds(cell, writer, c, progress, bar, note, learner)
    except BaseException:
        learner.stop()  # first the learner (Ctrl-C or an error), then the scenes (the caller's with)
        raise


def _rounds(cell, writer, c, progress, bar, note, learner) -> None:
    from softgpt_cli.rl.rounds import round_end

    t0 = time.perf_counter()
    job, recipe, horizon = cell.job, cell.recipe, cell.recipe.sim.horizon
    R, lag, goal = recipe.explore.round_episodes, recipe.explore.overlap_updates, job.samples or job.episodes
    index = max(c["episodes"], cell.next_index)  # attempts, blown-up ones included
    blowups = 0
    cell.acting.begin(index, cell.agent)  # a resumed round keeps its checkpointed copy
    carry = cell.unlearned  # steps not yet replayed: a whole round's, or those of the round so far
    if index % R == 0 and carry:
        learner.start(cell.learn, carry, learner.cancelled)
        carry = []
    while not _done(c, job):
        left = job.samples - c["contact"] if job.samples else None
        stop = round_end(index, R)
        if not job.samples:  # no more episodes than the cell still needs (blow-ups take another round)
            stop = min(stop, index + job.episodes - c["episodes"])
        steps, contact = [0], [0]  # step-level progress: a fraction of an episode per step, or contact samples

        def on_step(ep):
            steps[0] += 1
            contact[0] += bool(ep.frames["contact"][-1]) if ep.frames["contact"] else 0
            progress.update(bar, completed=min(goal, c["contact"] + contact[0] if job.samples
                                               else c["episodes"] + steps[0] / horizon))
        episodes = cell.collect(index, stop, left, on_step)
        have, recorded, rows, failed = dict(c), [], list(carry), None
        for ep in episodes:  # in episode order, as one scene would have run them
            index = ep.index + 1
            kept = cell.kept_steps(ep, job.samples - have["contact"] if job.samples else None)
            rows += ep.steps[:kept]
            result = ep.result(kept)
            if result is None:
                blowups += 1
                if blowups >= MAX_BLOWUPS:
                    failed = _blowup_message(job, recipe, blowups)
                    break
                continue
            blowups = 0
            if not recipe.explore.keep_noncontact:
                result = (_only_contact(result[0]), result[1])
                if result[0] is None:
                    continue
            recorded.append(result)
            have["episodes"] += 1
            have["contact"] += int(np.sum(result[0]["contact"]))
            if _done(have, job):
                break
        learner.join()  # the agent has replayed every whole round before this one
        whole = index % R == 0  # else the cell stopped inside the round (or retries a blow-up in it)
        carry = [] if whole else rows
        if whole and not lag:
            cell.learn(rows)  # the freshest policy for the next round
            rows = []
        if whole:
            cell.acting.begin(index, cell.agent)  # the next round acts with it (one round of lag: not this one's)
        if recorded:
            cell.episodes_done, cell.next_index = have["episodes"], index
            cell.save(pending=recorded, unlearned=rows)
        if whole and rows and not failed and not _done(have, job):  # (a finished cell's are in the checkpoint)
            learner.start(cell.learn, rows, learner.cancelled)
        for result in recorded:
            with Console.keep_together():  # the episode on disk and the count after Ctrl-C agree
                writer.write_episode(job.tool, job.shape, *result)
                c = writer.count(job.tool, job.shape)
                note(_progress(c, job))
            progress.update(bar, completed=_progress(c, job))
        if failed:
            raise UserError(failed)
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


def table1_jobs(scale: float, chosen=None) -> list[Job]:
    """One job per Table 1 cell (``chosen`` ones only, if given): its contact samples x ``scale``."""
    return [Job(t, s, max(1, int(round(TABLE1[(t, s)] * scale))), 0) for t, s in (chosen or cells())]


def jobs_for(tool: str | None, shape: str | None, all_cells: bool, samples: int, episodes: int,
             scale: float) -> list[Job]:
    if all_cells:
        return table1_jobs(scale)
    check_pair(tool, shape)
    return [Job(tool, shape, samples, episodes)]
