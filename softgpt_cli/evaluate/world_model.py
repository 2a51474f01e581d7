"""``softgpt evaluate --world-model``: a SoftGPT model against persistence on every contact step of a file.

The data is a graph file (skeletonise's output) or an interaction file (explore's), which is
first skeletonised in memory with the model's own visual model (the Point2Skeleton its graph
files record, as finetune finds it, or ``--skeleton-model``) by skeletonise's own
``skeletonise_frames``. Every episode is rolled out open loop by pretrain's metrics
(``worldmodel.metrics``): per Table 1 cell (tool/shape) and over the whole file, each contact
step at 1 and 4 steps, in latent and in skeleton space, with pretrain's metric keys.
"""
from __future__ import annotations

import json
from pathlib import Path

from softgpt_cli.errors import UserError

HORIZON = 4
"""Steps of the longer open-loop rollout (pretrain's default ``rollout_horizon``)."""
KEYS = ("frames/1step", "latent/1step_gain", "latent/4step_gain", "skeleton/1step_gain", "skeleton/4step_gain")
"""What is reported per cell and overall (null where there is no contact rollout to measure)."""
OUTPUT = "world_model.json"
"""The file written in the output folder."""
CHUNK = 64
"""Episodes rolled out at once (bounds memory on a large file; the sums are the same)."""


QUARTERS = 4
"""Each cell's episodes, in the order its explorer recorded them, are cut into this many equal runs
(``by_quarter``): how the model does on the data of an explorer that has just begun against one that
has learned (issue #36)."""

SPLITS = ("all", "test")
"""Which episodes of the file: every one, or only the graph file's own seeded test split (_test_split)."""


def _test_split(ds, data_path: Path, ckpt: dict) -> set[str]:
    """The graph file's own seeded test episodes (``dataformat.test_split`` at the model's
    pretrain.test_fraction): the function pretrain holds them out with, so a model pre-trained on the
    file never trained on them, and the same episodes whichever model is measured. (The checkpoint's
    list of held-out keys is not matched: it names files by their base name, and two inputs of one
    name, runs/a/graphs.h5 and runs/b/graphs.h5, would mix their test episodes.)"""
    import json

    from softgpt_cli import dataformat as fmt
    from softgpt_cli.config import recipe_from_dict
    if ds.kind != "graph":
        raise UserError(f"--split test is for a graph file (its seeded test split); {str(data_path)!r} is an "
                        f"{ds.kind} file")
    recipe = ckpt.get("recipe")
    recipe = json.loads(recipe) if isinstance(recipe, str) else recipe or {}
    keep = fmt.test_split(ds, recipe_from_dict(recipe).pretrain.test_fraction)
    if not keep:
        raise UserError(f"{str(data_path)!r} has too few episodes for a test split (two or more are needed)")
    return keep


def evaluate_world_model(model_path: Path, data_path: Path, out_dir: Path | None, recipe, seed: int = 0,
                         device: str = "cpu", skeleton_path: Path | None = None, split: str = "all") -> dict:
    """Evaluate the SoftGPT at ``model_path`` on the episodes of ``data_path`` (``split``: all of
    them, or the graph file's own seeded test split, _test_split); write ``out_dir/world_model.json``
    (unless None) and return what it holds. Every input is checked before anything is written."""
    import torch

    from softgpt_cli import __version__
    from softgpt_cli import dataformat as fmt
    from softgpt_cli.checkpoint import atomic_write
    from softgpt_cli.worldmodel.metrics import summarise
    from softgpt_cli.worldmodel.model import load_softgpt

    if split not in SPLITS:
        raise UserError(f"--split {split!r} is not one of {', '.join(SPLITS)}")
    if out_dir is not None and Path(out_dir).exists() and not Path(out_dir).is_dir():
        raise UserError(f"-o {str(out_dir)!r} is a file; the output is a folder (it gets {OUTPUT})")
    if device == "cuda" and not torch.cuda.is_available():
        raise UserError("--device cuda was given but CUDA is not available here; use --device cpu")
    with fmt.open_dataset(data_path, ("graph", "interaction")) as ds:
        if skeleton_path is not None and ds.kind != "interaction":
            raise UserError(f"--skeleton-model is for an interaction file; {str(data_path)!r} is a {ds.kind} "
                            f"file, whose skeletons are already made")
        model, ckpt = load_softgpt(model_path, device)
        torch.manual_seed(seed)
        skeleton = _skeleton_model(model_path, ckpt, skeleton_path, model, device) if ds.kind == "interaction" else None
        keep = None
        if split == "test":
            keep = _test_split(ds, data_path, ckpt)
        cells = _read_cells(ds, model, skeleton, recipe.skeleton.batch_frames, device, keep)
        kind = ds.kind
    quarters = {(cell, q): eps[q * len(eps) // QUARTERS:(q + 1) * len(eps) // QUARTERS]
                for cell, eps in cells.items() for q in range(QUARTERS)}
    totals = {key: _totals(model, eps, device) for key, eps in quarters.items() if eps}
    overall = summarise([t for ts in totals.values() for t in ts])

    def of(pick) -> dict:  # the metrics over the groups ``pick`` takes (none where they hold no episode)
        chosen = [t for key, ts in totals.items() if pick(key) for t in ts]
        return summarise(chosen) if chosen else {"frames/1step": 0}
    report = {
        "model": str(model_path), "model_sha256": fmt.file_sha256(model_path),
        "data": str(data_path), "data_sha256": fmt.file_sha256(data_path), "data_kind": kind,
        "skeleton_model": None if skeleton is None else str(skeleton[0]),
        "skeleton_model_sha256": None if skeleton is None else fmt.file_sha256(skeleton[0]),
        "split": split, "episodes": sum(len(eps) for eps in cells.values()),
        "horizon": overall["horizon"],  # HORIZON, or the model's window if that is shorter
        "overall": _keys(overall),
        "cells": {f"{tool}/{shape}": _keys(of(lambda k, c=(tool, shape): k[0] == c)) for tool, shape in cells},
        "by_quarter": [_quarter(of(lambda k, q=q: k[1] == q),
                                sum(len(eps) for (c, q2), eps in quarters.items() if q2 == q))
                       for q in range(QUARTERS)],
        "softgpt_version": __version__, "git_commit": fmt.git_commit(), "seed": seed, "device": device,
    }
    if out_dir is not None:
        atomic_write(Path(out_dir) / OUTPUT, json.dumps(report, indent=1))
    return report


def _skeleton_model(model_path: Path, ckpt: dict, skeleton_path: Path | None, model, device: str):
    """(path, Point2Skeleton) of the visual model that turns the clouds into the model's graphs."""
    from softgpt_cli.worldmodel.model import resolve_skeleton
    from softgpt_cli.skeleton.train import load_skeleton_model

    path = resolve_skeleton(Path(model_path), ckpt, skeleton_path)
    skel = load_skeleton_model(path, device)
    if skel.config.n_skeleton != model.config.n_object_nodes:
        raise UserError(f"skeleton model {str(path)!r} makes {skel.config.n_skeleton} skeletal points but "
                        f"{str(model_path)!r} reads {model.config.n_object_nodes}; pass the --skeleton-model "
                        f"the SoftGPT was trained with")
    return path, skel


def _read_cells(ds, model, skeleton, batch_frames: int, device: str,
                keep: set | None = None) -> dict[tuple[str, str], list[dict]]:
    """Every episode of ``ds`` (those in ``keep``, if given) in graph.graph_features layout, by
    (tool, shape) cell."""
    from softgpt_cli.common import Console
    from softgpt_cli.world import TOOL_INDEX
    from softgpt_cli.worldmodel.graph import graph_features

    refs = [r for r in ds.episodes() if keep is None or r.key in keep]
    if not refs:
        raise UserError(f"{str(ds.path)!r} has no complete episodes to evaluate on")
    K, n_tools = model.config.n_object_nodes, model.config.n_tools
    for ref in refs:
        if TOOL_INDEX.get(ref.tool, n_tools) >= n_tools:
            raise UserError(f"{str(ds.path)!r} has episodes of the tool {ref.tool!r}, which the SoftGPT "
                            f"model does not know")
    if skeleton is not None:
        need = skeleton[1].config.npoint[0]
        fewest = min(ds.field_shape(r, "points")[1] for r in refs)
        if fewest < need:
            raise UserError(f"{str(ds.path)!r} has clouds of {fewest} points; the skeleton model "
                            f"{str(skeleton[0])!r} needs at least {need}")
    cells: dict[tuple[str, str], list[dict]] = {}
    with Console.progress() as bar:
        task = bar.add_task("skeletonise" if skeleton is not None else "read graphs", total=len(refs))
        for ref in refs:
            if skeleton is None:
                ep = ds.read(ref, ("skeleton", "radius", "link", "tool_pose", "contact"))
            else:
                from softgpt_cli.skeleton.run import skeletonise_frames
                ep = ds.read(ref, ("points", "tool_pose", "contact"))
                ep["skeleton"], ep["radius"], ep["link"] = skeletonise_frames(skeleton[1], ep.pop("points"),
                                                                            batch_frames, device)
            if ep["skeleton"].shape[1] != K:
                raise UserError(f"{str(ds.path)!r} has skeletons of {ep['skeleton'].shape[1]} nodes; the SoftGPT "
                                f"model reads {K}")
            cells.setdefault((ref.tool, ref.shape), []).append(graph_features(ep, ref.tool))
            bar.advance(task)
    return cells


def _totals(model, episodes: list[dict], device: str) -> list[dict]:
    """pretrain's rollout sums over ``episodes``, CHUNK episodes at a time."""
    from softgpt_cli.worldmodel.graph import ShiftedDataset
    from softgpt_cli.worldmodel.metrics import rollout_totals
    return [rollout_totals(model, ShiftedDataset(episodes[i:i + CHUNK], model.config.window, device), HORIZON)
            for i in range(0, len(episodes), CHUNK)]


def _quarter(metrics: dict, episodes: int) -> dict:
    """One quarter's gains, with how much the dough changes per contact step there (persistence's
    1-step latent error: an explorer that has just begun may graze the dough more than it presses)."""
    return {"episodes": episodes, **_keys(metrics), "latent/1step_persistence": metrics.get("latent/1step_persistence")}


def _keys(metrics: dict) -> dict:
    return {k: metrics.get(k) for k in KEYS}


def print_table(report: dict) -> None:
    """The report as a rich table on stdout: one row per cell and one for the whole file."""
    from rich.table import Table

    from softgpt_cli.console import table_console

    table = Table(title=f"{Path(report['model']).name} on {Path(report['data']).name}: gain over persistence "
                        f"(share of its error removed), open loop from every contact step")
    table.add_column("tool/shape", no_wrap=True)
    for k in KEYS:  # latent/1step_gain -> "latent 1-step" on two lines
        space, h = k.split("/")
        table.add_column("contact\nsteps" if space == "frames" else f"{space}\n{h.split('step')[0]}-step",
                         justify="right")
    quarters = [(f"quarter {q + 1} of each cell", m) for q, m in enumerate(report.get("by_quarter", []))]
    rows = [*report["cells"].items(), ("overall", report["overall"]), *quarters]
    for name, m in rows:
        table.add_row(f"[bold]{name}[/bold]" if name == "overall" else name,
                      *[str(m[k]) if k.startswith("frames") else "n/a" if m[k] is None else f"{100 * m[k]:+.1f}%"
                        for k in KEYS], end_section=name == "overall")
    table_console().print(table)
