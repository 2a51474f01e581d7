"""The skeletonise stage: interaction file -> (trained visual model) -> graph file.

Phases, each resumable: train the model (checkpoint per epoch in the writer's
work folder) or load ``--model``; save the trained model beside the output;
write every episode's skeleton graphs (one part file per episode); measure the
skeleton quality on the validation episodes; assemble the graph file.
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from softgpt_cli import dataformat as fmt
from softgpt_cli.common import Console, log, warn
from softgpt_cli.errors import UserError
from softgpt_cli.skeleton.config import SkeletonConfig
from softgpt_cli.skeleton.graph import links
from softgpt_cli.skeleton.losses import quality
from softgpt_cli.skeleton.train import (
    checkpoint_dict, fit, model_from_checkpoint, read_checkpoint, save_checkpoint)

MIN_POINTS = 32
"""Fewest cloud points a model can be trained on (its encoder samples P/4, then P/8)."""
COPIED = ("tool_pose", "action", "reward", "contact")
"""Fields copied unchanged from the interaction episode into the graph episode."""


@dataclass(frozen=True)
class Job:
    """One skeletonise invocation, after option parsing."""
    input: Path
    output: Path
    model: Path | None
    """A trained checkpoint to use; None = train one."""
    save_model: Path
    """Where a trained model is saved."""
    recipe_json: str
    section_hash: str
    cfg: SkeletonConfig
    seed: int
    device: str
    overwrite: bool


def skeletonise_file(data: Path, graphs: Path, recipe, seed: int = 0, device: str = "cpu",
                     model_path: Path | None = None, overwrite: bool = False, quiet: bool = False,
                     save_model: Path | None = None) -> Path:
    """The stage as a function (``softgpt run``, ``softgpt pretrain``): interaction file
    ``data`` -> graph file ``graphs`` (returned), training a model saved at ``save_model``
    (default GRAPHS.skel.pt) unless a trained ``model_path`` is given. Resumes unless
    ``overwrite``. The skeleton quality is the graph file's ``skeleton_quality`` attribute."""
    graphs = Path(graphs)
    job = Job(input=Path(data), output=graphs, model=Path(model_path) if model_path else None,
              save_model=Path(save_model) if save_model else graphs.with_name(graphs.stem + ".skel.pt"),
              recipe_json=recipe.to_json(), section_hash=recipe.section_hash("skeleton"),
              cfg=recipe.skeleton, seed=seed, device=device, overwrite=overwrite)
    was_quiet = Console.quiet
    Console.quiet = quiet or was_quiet
    try:
        run_job(job)
    finally:
        Console.quiet = was_quiet
    return graphs


def run_job(job: Job) -> dict:
    """Do the whole stage; returns the skeleton quality dict."""
    if job.device == "cuda" and not torch.cuda.is_available():
        raise UserError("--device cuda was given but CUDA is not available here; use --device cpu")
    if job.output.resolve() == job.input.resolve():
        raise UserError("the output must not be the input file")
    with fmt.open_dataset(job.input, "interaction") as ds:
        refs = ds.episodes()
        if not refs:
            raise UserError(f"{str(job.input)!r} has no complete episodes to skeletonise")
        train_refs, valid_refs = ds.split()
        input_sha = fmt.file_sha256(job.input)
        settings = {"input_sha256": input_sha, "n_skeleton": job.cfg.n_skeleton}
        if job.model is not None:
            settings["model_sha256"] = fmt.file_sha256(job.model)
        else:
            settings.update(train=job.section_hash, seed=job.seed)
        writer = fmt.DatasetWriter(job.output, "graph", job.recipe_json, job.seed,
                                   fmt.parent_record([job.input]), settings, job.overwrite,
                                   valid_fraction=job.cfg.valid_fraction)
        try:
            model_path = job.model if job.model is not None else _trained_model(
                job, ds, train_refs or refs, input_sha, writer.work_dir)
            model = model_from_checkpoint(read_checkpoint(model_path, job.device), job.device)
            if model.config.n_skeleton != job.cfg.n_skeleton:
                raise UserError(f"{str(model_path)!r} makes {model.config.n_skeleton} skeletal points "
                                f"but the recipe asks for skeleton.n_skeleton={job.cfg.n_skeleton}")
            _check_points(ds, refs, model)
            writer.attrs["parents"] = json.dumps(fmt.parent_record([job.input, model_path]))
            # the physics the clouds came from, for the world model trained on these graphs
            writer.attrs["sim"] = json.dumps(ds.recipe().get("sim"), sort_keys=True)
            _write_graphs(ds, refs, model, writer, job)
            if not valid_refs:
                warn("the input has no validation episodes; skeleton quality is measured on all episodes")
            q = measure_quality(ds, valid_refs or refs, model, job.cfg.batch_frames, job.device)
            q["split"] = "valid" if valid_refs else "all"
            writer.attrs["skeleton_quality"] = json.dumps(q, sort_keys=True)
            writer.finalize()
        finally:
            writer.close()
    return q


# ---------------------------------------------------------------- train or reuse
def _trained_model(job: Job, ds, refs, input_sha: str, work_dir: Path) -> Path:
    """Train (resuming from the work folder) unless ``job.save_model`` already holds this run."""
    run_info = {"dataset_sha256": input_sha, "skeleton_hash": job.section_hash}
    points = _load_points(ds, refs, job.seed)
    if points.shape[1] < MIN_POINTS:
        raise UserError(f"the input's clouds have {points.shape[1]} points; the skeleton model "
                        f"needs at least {MIN_POINTS}")
    # What fit() records as the run config; a saved model with another one is not this run's.
    expected = {"skeleton": asdict(job.cfg), "seed": job.seed, "n_frames": len(points), **run_info}
    if job.save_model.exists() and not job.overwrite:
        try:
            ck = read_checkpoint(job.save_model)
        except UserError:
            ck = None
        if ck is None or ck["run_config"] != expected or ck["epoch"] != ck["epochs_total"]:
            raise UserError(f"model file {str(job.save_model)!r} exists and was not made by this run; "
                            f"pass --overwrite to replace it or --save-model to save elsewhere")
        log(f"using the model trained earlier: {job.save_model}")
        return job.save_model
    total = job.cfg.pretrain_epochs + job.cfg.epochs
    log(f"training the skeleton model on {len(points)} frames of {points.shape[1]} points "
        f"({job.cfg.pretrain_epochs} Chamfer pre-training + {job.cfg.epochs} epochs)")
    with Console.progress() as bar:
        task = bar.add_task("train skeleton", total=total)

        def on_epoch(epoch, total, info):
            bar.update(task, completed=epoch)
            Console.progress_note(epoch, total, "training epochs")
            terms = ", ".join(f"{k.split('/')[-1]} {v:.4f}" for k, v in info.items() if "/" in k)
            log(f"epoch {epoch}/{total} ({info['phase']}): {terms}")

        ckpt = work_dir / "skeleton-train.pt"
        if ckpt.exists():
            bar.update(task, completed=read_checkpoint(ckpt)["epoch"])
        trainer, history = fit(points, job.cfg, job.seed, job.device, ckpt, run_info, on_epoch)
    save_checkpoint(job.save_model, checkpoint_dict(trainer, total, expected, history))
    log(f"saved the skeleton model to {job.save_model}")
    return job.save_model


def _check_points(ds, refs, model) -> None:
    need = model.config.npoint[0]
    p = min(ds.field_shape(r, "points")[1] for r in refs)
    if p < need:
        raise UserError(f"the input's clouds have {p} points; the skeleton model needs at least {need}")


def _load_points(ds, refs, seed: int) -> np.ndarray:
    """All frames' clouds (N, P, 3); episodes with more points are subsampled (seeded) to the
    smallest P so they stack."""
    clouds = [ds.read(r, ["points"])["points"] for r in refs]
    p = min(c.shape[1] for c in clouds)
    rng = np.random.default_rng(seed)
    clouds = [c if c.shape[1] == p else c[:, np.sort(rng.choice(c.shape[1], p, replace=False))]
              for c in clouds]
    return np.concatenate(clouds).astype(np.float32)


# ---------------------------------------------------------------- graphs
def skeletonise_frames(model, points: np.ndarray, batch: int, device: str):
    """(T, P, 3) clouds -> skeleton (T, K, 3) f32, radius (T, K) f32, link (T, K) int16."""
    x = torch.from_numpy(np.ascontiguousarray(points, dtype=np.float32)).to(device)
    s, r = model.skeletonise(x, batch)
    s, r = s.cpu().numpy(), r.cpu().numpy()
    return s, r, links(s).astype(np.int16)


def _write_graphs(ds, refs, model, writer, job: Job) -> None:
    """Write every input episode not yet written; per cell, episodes go in input order, so
    the n already written are the cell's first n."""
    cells: dict[tuple[str, str], list] = {}
    for r in refs:
        cells.setdefault((r.tool, r.shape), []).append(r)
    todo = [r for (a, b), rs in cells.items() for r in rs[len(writer.episodes(a, b)):]]
    if not todo:
        log(f"{job.output}: already complete ({len(refs)} of {len(refs)} episodes written)")
    elif len(todo) < len(refs):
        log(f"resuming: {len(refs) - len(todo)} of {len(refs)} episodes already written")
    with Console.progress() as bar:
        task = bar.add_task("write graphs", total=len(todo))
        for i, ref in enumerate(todo):
            ep = ds.read(ref, ["points", *COPIED])
            s, r, link = skeletonise_frames(model, ep["points"], job.cfg.batch_frames, job.device)
            data = {"skeleton": s, "radius": r, "link": link, **{k: ep[k] for k in COPIED}}
            writer.write_episode(ref.tool, ref.shape, data, {"source": ref.key})
            bar.advance(task)
            Console.progress_note(len(refs) - len(todo) + i + 1, len(refs), "episodes")


# ---------------------------------------------------------------- quality
def measure_quality(ds, refs, model, batch: int, device: str) -> dict:
    """Mean point-to-sphere distance and sphere-surface Chamfer distance over all frames of
    ``refs``, in the dough's units (see :func:`softgpt_cli.skeleton.losses.quality`)."""
    p2s, cd, frames = [], [], 0
    for ref in refs:
        pts = torch.from_numpy(ds.read(ref, ["points"])["points"]).to(device)
        for i in range(0, len(pts), batch):
            x = pts[i:i + batch]
            s, r = model.skeletonise(x, batch)
            m = quality(x, s, r)
            p2s.append(m["point_to_sphere"].cpu())
            cd.append(m["chamfer"].cpu())
        frames += len(pts)
    p2s, cd = torch.cat(p2s), torch.cat(cd)
    return {"episodes": len(refs), "frames": frames, "units": "dough (unit cube)",
            "point_to_sphere": round(float(p2s.mean()), 6), "chamfer": round(float(cd.mean()), 6)}
