"""Schema and provenance: what every SoftGPT file holds (``datasets/FORMAT.md``)."""
from __future__ import annotations

import datetime as _dt
import hashlib
import json
import subprocess
from pathlib import Path
from typing import Iterable

import numpy as np

from softgpt_cli import __version__

FORMAT_NAME = "softgpt-dataset"
FORMAT_VERSION = "1.5.0"
SUPPORTED_MAJOR = 1
COMPRESSION = dict(compression="gzip", compression_opts=4, shuffle=True, fletcher32=True)

# ---------------------------------------------------------------- schema
# Each field: (dtype, per-frame trailing shape spec, length: "T+1" frames or "T" steps,
# required). Trailing shape entries are names fixed per episode (P, D, A, N, K) or ints.
_COMMON = {
    "tool_pose": ("float32", ("D",), "T+1", True),
    "action": ("float32", ("A",), "T", True),
    "reward": ("float32", (), "T", True),
    "contact": ("bool", (), "T", True),
}
SCHEMA: dict[str, dict[str, tuple]] = {
    "interaction": {
        "points": ("float32", ("P", 3), "T+1", True),
        **_COMMON,
        "particles": ("float32", ("N", 3), "T+1", False),
    },
    "graph": {
        "skeleton": ("float32", ("K", 3), "T+1", True),
        "radius": ("float32", ("K",), "T+1", True),
        "link": ("int16", ("K",), "T+1", True),
        **_COMMON,
    },
    "demos": {  # one demonstration: the task's tool driven through its poses (softgpt demos)
        "points": ("float32", ("P", 3), "T+1", True),
        "particles": ("float32", ("N", 3), "T+1", True),  # frame T is the demonstration's goal
        **_COMMON,  # reward: the env's, against the demonstration's own final state
    },
    "evaluation": {
        "iou": ("float32", (), "T+1", True),
        "norm_inc_iou": ("float32", (), "T+1", True),
        "sdf_loss": ("float32", (), "T+1", True),
        "density_loss": ("float32", (), "T+1", True),
        "reward": ("float32", (), "T", True),
    },
}
KINDS = (*SCHEMA, "goals")
OLD_KINDS = {"target": "goals"}
"""Kinds under their names in older files (1.1: a goal bank was a ``target`` file): read as the new name."""
PER_FRAME_CHUNK = {"points", "particles", "skeleton"}
"""Large per-frame arrays get one frame per chunk; small ones are one chunk."""


# ---------------------------------------------------------------- helpers
def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def parent_record(paths: Iterable[str | Path]) -> list[dict]:
    return [{"path": str(p), "sha256": file_sha256(p)} for p in paths]


def git_commit() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=Path(__file__).parent,
            capture_output=True, text=True, timeout=5,
        )
        return out.stdout.strip() if out.returncode == 0 else ""
    except (OSError, subprocess.SubprocessError):
        return ""


def provenance(kind: str, recipe_json: str, seed: int, parents: list[dict], settings: dict) -> dict:
    """Root attributes every SoftGPT file carries."""
    return {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "kind": kind,
        "softgpt_version": __version__,
        "git_commit": git_commit(),
        "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "recipe": recipe_json,
        "seed": int(seed),
        "parents": json.dumps(parents),
        "settings": json.dumps(settings, sort_keys=True),
    }


def episode_name(index: int) -> str:
    return f"episode_{index:06d}"


def _check_episode(kind: str, data: dict) -> tuple[int, dict]:
    """Schema check of one episode's arrays; returns T and the named sizes."""
    schema = SCHEMA[kind]
    unknown = set(data) - set(schema)
    if unknown:
        raise ValueError(f"fields not in the {kind} schema: {sorted(unknown)}")
    T = None
    sizes: dict = {}
    for name, (dtype, trail, length, required) in schema.items():
        if name not in data:
            if required:
                raise ValueError(f"{kind} episode lacks field {name!r}")
            continue
        a = np.asarray(data[name])
        n = a.shape[0] - (1 if length == "T+1" else 0)
        if T is None:
            T = n
        if n != T or a.ndim != 1 + len(trail):
            raise ValueError(f"field {name!r} has shape {a.shape}, inconsistent with T={T}")
        for spec, dim in zip(trail, a.shape[1:]):
            if isinstance(spec, int) and dim != spec or sizes.setdefault(spec, dim) != dim:
                raise ValueError(f"field {name!r} has shape {a.shape}; {spec} mismatch")
    return T, sizes
