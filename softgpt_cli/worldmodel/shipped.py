"""The world model that ships in ``models/``: where it lies, what it was made for, how it is made.

``models/`` holds two pairs of files written by :func:`export` (``softgpt export-model``):
``softgpt.safetensors`` + ``softgpt.json`` (the pre-trained SoftGPT) and ``skeleton.safetensors``
+ ``skeleton.json`` (the Point2Skeleton its graphs came from: skeletons and latents must come from
the same visual model). Weights are safetensors and the rest is JSON, so loading them runs no code;
no optimiser state is shipped. ``softgpt.json`` also records the sim settings of the data (a run
with other physics gets one warning line, :func:`check_sim`), the name and sha256 of its skeleton
model, and the held-out figures that ``models/README.md`` (the card, ``worldmodel/card.py``) shows.

``softgpt finetune`` without ``--model`` and a recipe's ``run.world_model = "shipped"`` use it.
``$SOFTGPT_MODELS`` points elsewhere (a folder with the same files).
"""
from __future__ import annotations

import json
import os
from pathlib import Path

from softgpt_cli.errors import UserError

SHIPPED = "shipped"
"""The name that stands for the shipped model wherever a model path is asked for."""
SOFTGPT_FILE, SKELETON_FILE = "softgpt.safetensors", "skeleton.safetensors"
UNCHECKED = ("preset", "deterministic", "threads", "horizon")
"""Sim fields that do not change what one step does to the dough or what the camera sees
(a label, how the run executes, how many steps an episode has): not compared with the model's."""


def models_dir() -> Path:
    """The folder of the shipped models: ``$SOFTGPT_MODELS``, else ``models/`` beside the package."""
    env = os.environ.get("SOFTGPT_MODELS")
    return Path(env) if env else Path(__file__).resolve().parents[2] / "models"


def shipped_model() -> Path:
    """The shipped SoftGPT's weights file, or one UserError when it is not there."""
    path = models_dir() / SOFTGPT_FILE
    if not path.is_file():
        raise UserError(f"the shipped SoftGPT {str(path)!r} is missing; give a model of your own (softgpt pretrain "
                        f"writes one) or remake it with bash scripts/make-models.sh")
    return path


def world_model_path(value) -> Path:
    """A model path as given (``--model``, ``run.world_model``): None, "" or "shipped" -> the shipped one."""
    if value is None or str(value) in ("", SHIPPED):
        return shipped_model()
    return Path(value)


# ---------------------------------------------------------------- sim settings and lineage
def data_sim(path: Path) -> dict | None:
    """The sim settings an interaction or graph file's clouds were simulated with, or None if unknown:
    a graph file's own ``sim`` attribute (skeletonise copies it), else its interaction file's recipe."""
    from softgpt_cli import dataformat as fmt
    try:
        with fmt.open_dataset(path, ("interaction", "graph")) as ds:
            if "sim" in ds.attrs:
                return json.loads(ds.attrs["sim"])
        for source in fmt.interaction_sources(path):
            with fmt.open_dataset(source, "interaction") as ds:
                return ds.recipe().get("sim")
    except UserError:
        pass
    return None


def graphs_sim(paths) -> dict | None:
    """The one sim setting of several data files, or None when one is unknown or two differ."""
    found = [data_sim(Path(p)) for p in paths]
    if not found or any(f is None for f in found) or any(f != found[0] for f in found[1:]):
        return None
    return found[0]


def sim_differences(model_sim: dict, run_sim: dict) -> list[str]:
    """'key model -> run' for each compared field (a recipe's sim keys less UNCHECKED) that differs."""
    from dataclasses import fields

    from softgpt_cli.sim.config import SimConfig
    keys = {f.name for f in fields(SimConfig) if f.init} - set(UNCHECKED)
    return [f"{k} {model_sim[k]} -> {run_sim[k]}" for k in sorted(keys)
            if k in model_sim and k in run_sim and model_sim[k] != run_sim[k]]


def check_sim(model_sim: dict | None, sim_cfg, model_path) -> bool:
    """Warn in one line when ``sim_cfg`` differs from ``model_sim``, the sim settings a model was
    trained on; returns whether they agree (True too when the model does not record them)."""
    from dataclasses import asdict
    diff = sim_differences(model_sim, asdict(sim_cfg)) if model_sim else []
    if diff:
        from softgpt_cli.console import warn
        warn(f"this run's sim settings differ from those {Path(model_path).name} was trained on "
             f"({'; '.join(diff[:4])}{'; ...' if len(diff) > 4 else ''}): its predictions may not hold")
    return not diff


# ---------------------------------------------------------------- export
def export(model_path: Path, out_dir: Path, recipe, skeleton_path: Path | None = None, fresh=(),
           seed: int = 0, device: str = "cpu") -> dict:
    """Ship a finished pretrain checkpoint: write it and its skeleton model into ``out_dir`` as
    the two pairs, measure the shipped files on the model's own test split and on each ``fresh``
    data file (explored by explorers started anew with other seeds), record those figures in
    softgpt.json and write the card. Returns softgpt.json's content. Every input is checked before
    anything is written."""
    from softgpt_cli import dataformat as fmt
    from softgpt_cli.checkpoint import atomic_write, write_weights
    from softgpt_cli.evaluate.world_model import evaluate_world_model
    from softgpt_cli.skeleton.train import read_checkpoint as read_skeleton_checkpoint
    from softgpt_cli.worldmodel.card import write_card
    from softgpt_cli.worldmodel.model import load_softgpt, resolve_skeleton

    _, ckpt = load_softgpt(model_path)
    if not ckpt.get("complete", True):
        raise UserError(f"{str(model_path)!r} is a pretrain run that has not finished; finish it first "
                        f"(rerun the same softgpt pretrain)")
    graphs = [Path(d["path"] if isinstance(d, dict) else d) for d in ckpt.get("dataset_hashes", [])
              if not (isinstance(d, dict) and d.get("role") == "valid")]  # trained on (not a --valid file)
    missing = [str(g) for g in graphs if not g.is_file()]
    if not graphs or missing:
        raise UserError(f"the graph files {str(model_path)!r} was trained on are needed to measure it on its test "
                        f"split and to count its data; not found: {', '.join(missing) or 'none recorded'}")
    sim = ckpt.get("sim") or graphs_sim(graphs)
    fresh = [Path(f) for f in ([fresh] if isinstance(fresh, (str, Path)) else fresh or ())]
    fresh_seeds: list[list[int]] = []
    trained = explore_seeds(graphs)
    for f in fresh:
        fresh_seeds.append(sorted(explore_seeds([f])))
        if set(fresh_seeds[-1]) & trained:
            raise UserError(f"{str(f)!r} was explored with a seed of the training data ({sorted(trained)}); "
                            f"fresh data must come from another --seed")
        theirs = data_sim(f)
        diff = sim_differences(sim, theirs) if sim and theirs else []
        if diff:
            raise UserError(f"{str(f)!r} was simulated with other sim settings than the training data "
                            f"({'; '.join(diff[:4])}); fresh data must share the model's physics")
    skel_path = resolve_skeleton(Path(model_path), ckpt, skeleton_path)
    skel = read_skeleton_checkpoint(skel_path)
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise UserError(f"-o {str(out_dir)!r} is a file; the output is a folder")
    out_dir.mkdir(parents=True, exist_ok=True)

    skel_out, _ = write_weights({**skel, "source": fmt.parent_record([skel_path])[0]}, out_dir / SKELETON_FILE)
    composition: dict = {}  # summed over the graph files it was trained on
    sources = []
    for g in graphs:
        with fmt.open_dataset(g, "graph") as ds:
            mine, commit = ds.composition(), ds.attrs.get("git_commit")
        for cell, c in mine.items():
            composition[cell] = {k: composition.get(cell, {}).get(k, 0) + v for k, v in c.items()}
        sources.append({"path": str(g), "explore_seeds": sorted(explore_seeds([g])), "git_commit": commit,
                        "contact": sum(c["contact"] for c in mine.values()),
                        "episodes": sum(c["episodes"] for c in mine.values())})
    data = {"graphs": fmt.parent_record(graphs), "git_commit": sources[0]["git_commit"], "sources": sources,
            "composition": {f"{t}/{s}": c for (t, s), c in composition.items()}}
    meta = {**ckpt, "sim": sim, "data": data, "skeleton_model": skel_out.name,
            "skeleton_model_sha256": fmt.file_sha256(skel_out), "source": fmt.parent_record([model_path])[0]}
    model_out, json_out = write_weights(meta, out_dir / SOFTGPT_FILE)

    # measured on the shipped files, as a user loads them; then recorded beside the weights
    tests = [evaluate_world_model(model_out, g, None, recipe, seed, device, split="test") for g in graphs]
    evaluation = {"test": tests[0], **({"tests": tests} if len(tests) > 1 else {})}  # each file's own test split
    if fresh:
        evaluation["fresh"] = [{**evaluate_world_model(model_out, f, None, recipe, seed, device),
                                "data_recipe_seed": seeds} for f, seeds in zip(fresh, fresh_seeds)]
    meta_out = {**json.loads(json_out.read_text()), "evaluation": evaluation}
    atomic_write(json_out, json.dumps(meta_out, indent=1, sort_keys=True) + "\n")
    params = {SOFTGPT_FILE: sum(v.numel() for v in ckpt["model"].values()),
              SKELETON_FILE: sum(v.numel() for v in skel["model"].values())}
    write_card(out_dir, meta_out, composition, params)
    return meta_out


def explore_seeds(paths) -> set:
    """The explore seeds of data files (an interaction file's own, a graph file's sources')."""
    from softgpt_cli import dataformat as fmt
    out = set()
    for p in paths:
        for source in fmt.interaction_sources(Path(p)):
            with fmt.open_dataset(source, "interaction") as ds:
                out.add(int(ds.attrs.get("seed", -1)))
    return out
