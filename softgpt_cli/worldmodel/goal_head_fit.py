"""``softgpt goal-head``'s body: simulate each task's states, fit the goal head on them, measure it on the
starts it never saw, and write it beside the model with its card (the head itself: goal_head.py)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from softgpt_cli.worldmodel.goal_head import FORMAT, fit, measure, measure_imagined, save, state_terms


def collect(task: str, recipe, seed: int, perceive, device: str = "cpu", envs: int = 1, progress=None) -> dict:
    """Simulate ``head.episodes`` episodes of ``task`` (several per start: one per ``head.noises``) and
    perceive every frame: {"start", "noise", "eps", "terms", "skeleton", "radius", "link", "pose", "mass"}
    per frame ((E, T+1, ...) arrays), "mass" the metric's grid (for the ranking figure). Blown-up episodes
    are left out."""
    import dataclasses

    from softgpt_cli import seeds, world
    from softgpt_cli.sim.banks import GoalAttempt
    from softgpt_cli.sim.goals import task_sim
    from softgpt_cli.sim.metrics import mass_grid
    from softgpt_cli.sim.vec import Scenes

    cfg = recipe.head
    noises = list(cfg.noises)
    sim = task_sim(task, recipe.sim)
    t = world.get_task(task)

    class Attempt(GoalAttempt):
        """A goal attempt that also keeps what the camera sees at every step."""

        def __init__(self, start: int, k: int):
            sigma = noises[k]
            goals = dataclasses.replace(recipe.goals, source="perturbed" if sigma > 0 else "program",
                                        noise=sigma if sigma > 0 else recipe.goals.noise, noise_share=1.0)
            # split "head": the start's seed is the "goal-head" stream's (sim.goals.goal_seed), shared by its episodes
            rng = seeds.child(seeds.seed("goal-head", seed=seed, index=start), "params", k)
            super().__init__(task, sim, "head", seed, start, rng, goals)
            self.start_index, self.noise = start, sigma

        def start(self, obs, info, extra):
            super().start(obs, info, extra)
            self.clouds = [np.asarray(obs["points"], np.float32)]

        def record(self, obs, reward, terminated, truncated, info, extra):
            stop = super().record(obs, reward, terminated, truncated, info, extra)
            if not self.blown:
                self.clouds.append(np.asarray(obs["points"], np.float32))
            return stop

    starts = -(-cfg.episodes // len(noises))
    todo = [(s, k) for s in range(starts) for k in range(len(noises))][:cfg.episodes]
    rows: dict[str, list] = {k: [] for k in ("start", "noise", "eps", "terms", "skeleton", "radius", "link", "pose",
                                            "mass")}
    B = max(1, min(envs, len(todo)))
    bar = progress.add_task(f"head data {task}", total=len(todo)) if progress is not None else None
    with Scenes((t.tool, t.shape), B, sim, device) as scenes:
        for i in range(0, len(todo), B):
            tries = [Attempt(s, k) for s, k in todo[i:i + B]]
            scenes.run(tries)
            for ep in tries:
                if ep.blown:
                    continue
                frames = [perceive(c) for c in ep.clouds]
                rows["start"].append(ep.start_index), rows["noise"].append(ep.noise)
                rows["eps"].append(np.stack([f["eps"] for f in frames]))
                rows["skeleton"].append(np.stack([f["skeleton"] for f in frames]))
                rows["radius"].append(np.stack([f["radius"] for f in frames]))
                rows["link"].append(np.stack([f["link"] for f in frames]))
                rows["pose"].append(np.stack([np.asarray(q, np.float32) for _, q in ep.frames]))
                rows["terms"].append(np.stack([state_terms(p, sim.grid, cfg.cells) for p, _ in ep.frames]))
                rows["mass"].append(np.stack([mass_grid(p, sim.grid) for p, _ in ep.frames]).astype(np.float16))
            if bar is not None:
                progress.update(bar, advance=len(tries))
    if not rows["eps"]:
        raise RuntimeError(f"every {task} episode of the goal head's data blew the simulation up")
    return {k: np.asarray(v) for k, v in rows.items()}


IMAGINED_FROM = (0, 4)
"""The real steps the head's imagined states are rolled out from (with the real steps before as memory)."""


def imagine(softgpt, tool: str, d: dict) -> dict:
    """SoftGPT's imagined latents of every episode of ``d``, rolled out from each real step of
    IMAGINED_FROM along the episode's real tool poses, as the planner imagines: {"im_eps" (E, M, F),
    "im_frame" (M,) the frame each stands for, "im_from" (M,) the real step it was rolled out from}."""
    import torch

    from softgpt_cli.finetune.latent import SoftGPTDynamics
    dyn = SoftGPTDynamics(softgpt.eval(), tool, None)
    eps, link, pose = (torch.as_tensor(d[k]) for k in ("eps", "link", "pose"))
    link = link.long()
    T = eps.shape[1] - 1
    out, frame, start = [], [], []
    with torch.inference_mode():
        for t0 in (t for t in IMAGINED_FROM if t < T):
            mem = dyn.history(eps[:, :t0], link[:, :t0], pose[:, 1:t0 + 1]) if t0 else None
            e = eps[:, t0]
            for t in range(t0, T):
                e, mem = dyn.imagine(e, link[:, t0], pose[:, t + 1], mem)
                out.append(e.numpy().copy()), frame.append(t + 1), start.append(t0)
    return {"im_eps": np.stack(out, 1), "im_frame": np.array(frame), "im_from": np.array(start)}


def _cache_key(task: str, recipe, seed: int, model_sha: str) -> str:
    import hashlib
    blob = json.dumps({"task": task, "sim": recipe.section_hash("sim", "head"), "seed": seed, "model": model_sha,
                       "format": FORMAT}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def fit_goal_head(model_path: Path, work: Path, recipe, tasks, seed: int = 0, device: str = "cpu",
                  overwrite: bool = False, envs: int = 1, skeleton: Path | None = None) -> dict:
    """Simulate each task's data (kept in ``work``/TASK.npz: a rerun reuses what is there), fit the head on
    every task's training starts, measure it on the test starts and write it beside ``model_path``.
    Returns the head's JSON."""
    import time

    from softgpt_cli import __version__, dataformat as fmt
    from softgpt_cli.checkpoint import atomic_write
    from softgpt_cli.common import log
    from softgpt_cli.console import Console
    from softgpt_cli.finetune.latent import Perception

    model_path, work = Path(model_path), Path(work)
    perceive, softgpt, _ = Perception.of_model(model_path, device, skeleton)
    sha = fmt.file_sha256(model_path)
    work.mkdir(parents=True, exist_ok=True)
    data, seconds = {}, {}
    with Console.progress() as progress:
        for task in tasks:
            path, key = work / f"{task}.npz", _cache_key(task, recipe, seed, sha)
            if path.is_file() and not overwrite:
                with np.load(path, allow_pickle=False) as z:
                    if str(z["key"]) == key:
                        data[task] = {k: z[k] for k in z.files if k != "key"}
                        log(f"goal head data of {task}: reusing {path}")
                        continue
            t0 = time.perf_counter()
            d = collect(task, recipe, seed, perceive, device, envs, progress)
            seconds[task] = round(time.perf_counter() - t0, 1)
            atomic_write(path, lambda tmp, d=d: _save_npz(tmp, key, d))
            data[task] = d
    from softgpt_cli.world import get_task
    for task, d in data.items():  # the model's own imagination of each episode: what the planner scores
        d.update(imagine(softgpt, get_task(task).tool, d))
    t0 = time.perf_counter()
    head, fitted = fit(data, recipe.head, seed)
    fit_s = round(time.perf_counter() - t0, 1)
    figures = {task: {**measure(head, d), "imagined": measure_imagined(head, softgpt, d)} for task, d in data.items()}
    meta = {"format": FORMAT, "softgpt_version": __version__, "model": model_path.name, "model_sha256": sha,
            "latent_dim": int(head.x_mean.numel()), "n_terms": int(head.y_mean.numel()), "grid": recipe.sim.grid,
            "config": {k: getattr(recipe.head, k) for k in ("cells", "hidden", "moments_weight", "episodes",
                                                             "noises", "steps", "lr", "batch_size")},
            "seed": seed, "tasks": list(tasks), "sim": recipe.section_hash("sim"),
            "states": {t: int(d["eps"].shape[0] * d["eps"].shape[1]) for t, d in data.items()},
            "imagined_from": list(IMAGINED_FROM), "fit": fitted, "figures": figures,
            "seconds": {"data": seconds, "fit": fit_s},
            "date": time.strftime("%Y-%m-%d")}
    save(head, model_path.parent, meta)
    write_card(model_path.parent, meta)
    return meta


def _save_npz(path: Path, key: str, d: dict) -> None:
    with open(path, "wb") as f:
        np.savez(f, key=np.array(key), **d)


def card_text(meta: dict) -> str:
    """The goal head's card (goal_head.md): how it was made and its held-out figures."""
    c = meta["config"]
    rows = "\n".join(
        f"| {t} | {f['test_starts']} | {f['test_states']} | {f['r2_views']:.3f} | {f['r2_moments']:.3f} | "
        f"{f['ranking']['head']:.3f} | {f['ranking']['skeleton']:.3f} | {f['ranking']['both']:.3f} | "
        f"{f['ranking']['terms']:.3f} |"
        for t, f in meta["figures"].items())
    imagined = "\n".join(
        f"| {t} | {i['r2_views']:.3f} | {i['r2_moments']:.3f} | {i['ranking']['head']:.3f} | "
        f"{i['ranking']['skeleton']:.3f} | {i['ranking']['both']:.3f} |"
        for t, f in meta["figures"].items() if (i := f.get("imagined")))
    return f"""# The goal head (model card)

`goal_head.safetensors` + `goal_head.json`, beside `{meta['model']}` (sha256 `{meta['model_sha256'][:12]}`): an MLP
from SoftGPT's state latent (the encoder's node latents, flat, {meta['latent_dim']} numbers) to the metric's own
terms of the state: its three mass views pooled to {c['cells']} x {c['cells']} and its centroid and covariance
({meta['n_terms']} numbers; worldmodel/goal_head.py). `softgpt plan` scores imagined latents with it
(`plan.distance = "terms"`). Made by `softgpt goal-head` (seed {meta['seed']}, softgpt {meta['softgpt_version']},
{meta['date']}).

## Data

{c['episodes']} simulated episodes per task, {len(c['noises'])} per start (the task's program with Gaussian noise
of sd {', '.join(str(n) for n in c['noises'])} on every step), every frame perceived as the camera sees it:
{sum(meta['states'].values()):,} states. Split by start: 70% training, 15% validation (kept step
{meta['fit']['best_step']} of {c['steps']}, validation error {meta['fit']['valid_error']} in the terms' own
units), 15% test, never trained on nor used to choose. The head learns from both kinds of latent of each
state: the one perceived from its surface, and the ones SoftGPT imagines for it when rolled out from real
steps {', '.join(str(t) for t in meta.get('imagined_from', []))} along the episode's real actions (what the
planner scores).

## Held-out figures (test starts)

R^2: the share of the terms' variance the head explains. Ranking: among the states reached from one start
(every frame of its {len(c['noises'])} episodes), the Spearman correlation of minus each goal distance with the
score's soft IoU to the goal (each test episode's final state, its own frame left out), mean over goals.
"head": the head's terms of the state against the goal's true terms (what the planner computes);
"skeleton": the 30-point skeleton Chamfer distance (the planner's other distance); "both": their sum as
`plan.distance = "both"` weighs them (each relative to the start's, half and half); "true terms": the
state's own terms, the best the head could do.

| task | test starts | states | R^2 views | R^2 moments | ranking: head | skeleton | both | true terms |
|---|---|---|---|---|---|---|---|---|
{rows}

On the model's imagination (what the planner scores): the test episodes' latents imagined from their start
along their own actions. R^2 against the real states' terms; ranking: the imagined states of one start's
episodes by each distance (the skeleton decoded from the imagined latent, as the planner decodes it)
against the soft IoU of the real states they stand for with each goal.

| task | R^2 views | R^2 moments | ranking: head | skeleton | both |
|---|---|---|---|---|---|
{imagined}
"""


def write_card(folder: Path, meta: dict) -> Path:
    """goal_head.md, and the head's note in the model's own card (README.md) where there is one."""
    from softgpt_cli.checkpoint import atomic_write
    from softgpt_cli.worldmodel.card import update_goal_head_section
    out = atomic_write(Path(folder) / "goal_head.md", card_text(meta))
    update_goal_head_section(folder)
    return out
