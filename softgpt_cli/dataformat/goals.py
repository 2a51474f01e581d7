"""Task goal banks (kind ``goals``, format 1.5; ``target`` in 1.1 files): per goal its start, program
parameters, what made it, the actions that made it (1.5) and its final state."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from softgpt_cli.dataformat.reader import Dataset
from softgpt_cli.dataformat.schema import COMPRESSION, provenance
from softgpt_cli.dataformat.writer import _atomic_h5
from softgpt_cli.errors import UserError

GOAL_FIELDS = ("initial_particles", "initial_pose", "particles")


def write_bank(path: str | Path, task: str, settings: dict, goals: list[dict], recipe_json: str, seed: int,
               complete: bool) -> Path:
    """A task's goal bank (a ``goals`` file): one group per goal under train/ or test/; the shape files
    of imported goals (their ``source``) are its parents."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    parents = [{"path": g["source"]["path"], "sha256": g["source"]["sha256"]} for g in goals if g.get("source")]
    with _atomic_h5(path) as f:
        for k, v in provenance("goals", recipe_json, seed, parents, settings).items():
            f.attrs[k] = v
        f.attrs["task"] = task
        f.attrs["complete"] = bool(complete)
        for g in goals:
            grp = f.create_group(f"{g['split']}/goal_{g['index']:06d}")
            grp.attrs["seed"] = int(g["seed"])
            grp.attrs["params"] = json.dumps(g["params"], sort_keys=True)
            grp.attrs["made"] = g.get("made") or ("imported" if g.get("source") else "program")
            if g.get("source"):
                grp.attrs["source"] = json.dumps(g["source"], sort_keys=True)
            for name in GOAL_FIELDS + (("actions",) if g.get("actions") is not None else ()):
                grp.create_dataset(name, data=np.asarray(g[name], np.float32), **COMPRESSION)
    return path


def read_bank_record(path: str | Path) -> dict:
    """{task, settings, complete, goals: [{split, index, seed, params, source, initial_particles, ...}]}."""
    with Dataset(path, "goals") as ds:
        if "mass" in ds.f and "train" not in ds.f:
            raise UserError(f"{str(path)!r} is a single-target file (format {ds.version}) without a goal bank; "
                            f"remake it with softgpt make-goals --task {ds.f.attrs.get('task', 'TASK')}")
        goals = []
        for split in ("train", "test"):
            for name, g in sorted(ds.f[split].items()) if split in ds.f else []:
                try:
                    arrays = {k: g[k][()] for k in GOAL_FIELDS}
                    actions = g["actions"][()] if "actions" in g else None  # 1.5: the actions that made it
                except (OSError, KeyError) as e:
                    raise UserError(f"{str(path)!r}: goal {split}/{name} is corrupt or incomplete ({e})") from None
                source = json.loads(g.attrs["source"]) if "source" in g.attrs else None
                made = str(g.attrs.get("made", "imported" if source else "program"))  # before 1.5: by source
                goals.append({"split": split, "index": int(name.split("_")[1]), "seed": int(g.attrs["seed"]),
                              "params": json.loads(g.attrs["params"]), "source": source, "actions": actions,
                              "made": made, **arrays})
        return {"task": str(ds.f.attrs["task"]), "settings": ds.settings(),
                "complete": bool(ds.f.attrs.get("complete", False)), "goals": goals}


def validate_goals(ds: Dataset) -> list[str]:
    if "train" not in ds.f:
        return ["no train goals (a single-target file of format 1.0? remake it with softgpt make-goals)"]
    problems = []
    names = [f"{sp}/{g}/{k}" for sp in ("train", "test") if sp in ds.f for g in ds.f[sp] for k in GOAL_FIELDS]
    names += [f"{sp}/{g}/actions" for sp in ("train", "test") if sp in ds.f for g in ds.f[sp]
              if "actions" in ds.f[sp][g]]
    for name in names:
        if name not in ds.f:
            problems.append(f"dataset {name!r} missing")
            continue
        try:
            a = ds.f[name][()]
        except OSError as e:
            problems.append(f"dataset {name!r} fails its checksum ({e})")
            continue
        if not np.isfinite(a).all():
            problems.append(f"dataset {name!r} has non-finite values")
    return problems
