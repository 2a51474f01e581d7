"""Task targets (kind ``target``): the goal's mass grid and particles."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from softgpt_cli.dataformat.reader import Dataset
from softgpt_cli.dataformat.schema import COMPRESSION, provenance
from softgpt_cli.dataformat.writer import _atomic_h5


def write_target(path: str | Path, task: str, mass: np.ndarray, particles: np.ndarray,
                 program: dict, recipe_json: str, seed: int) -> Path:
    """A task target: the 64^3 mass grid and the particles the scripted program produced."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with _atomic_h5(path) as f:
        for k, v in provenance("target", recipe_json, seed, [], {"task": task}).items():
            f.attrs[k] = v
        f.attrs["task"] = task
        f.attrs["program"] = json.dumps(program, sort_keys=True)
        f.create_dataset("mass", data=np.asarray(mass, np.float32), chunks=True, **COMPRESSION)
        f.create_dataset("particles", data=np.asarray(particles, np.float32), chunks=True, **COMPRESSION)
    return path


def read_target(path: str | Path) -> dict:
    with Dataset(path, "target") as ds:
        return {
            "task": str(ds.f.attrs["task"]),
            "program": json.loads(ds.f.attrs["program"]),
            "mass": ds.f["mass"][()],
            "particles": ds.f["particles"][()],
            "attrs": ds.attrs,
        }


def _validate_target(ds: Dataset) -> list[str]:
    problems = []
    for name in ("mass", "particles"):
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
