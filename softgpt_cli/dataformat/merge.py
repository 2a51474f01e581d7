"""Checking and combining finished files: ``dataset validate`` and ``dataset merge``."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from softgpt_cli.dataformat.reader import Dataset, EpisodeRef
from softgpt_cli.dataformat.schema import (KINDS, SCHEMA, _check_episode, episode_name, file_sha256, parent_record,
                                           provenance)
from softgpt_cli.dataformat.goals import validate_goals
from softgpt_cli.dataformat.writer import _all_keys, _atomic_h5, split_episodes
from softgpt_cli.errors import UserError


def validate(path: str | Path) -> list[str]:
    """Every problem found in the file (empty list: valid). Reads every dataset."""
    problems: list[str] = []
    with Dataset(path) as ds:
        if ds.kind not in KINDS:
            return [f"unknown kind {ds.kind!r}"]
        for key in ("created_utc", "recipe", "seed", "parents", "softgpt_version"):
            if key not in ds.f.attrs:
                problems.append(f"root attribute {key!r} missing")
        if ds.kind == "goals":
            return problems + validate_goals(ds)
        schema = SCHEMA[ds.kind]
        for ga in ds.f:
            for gb in ds.f[ga]:
                for name, g in ds.f[ga][gb].items():
                    key = f"{ga}/{gb}/{name}"
                    if not g.attrs.get("complete", False):
                        problems.append(f"{key}: not complete")
                        continue
                    try:
                        data = ds.read(EpisodeRef(ga, gb, name))
                    except UserError as e:
                        problems.append(str(e))
                        continue
                    for f, (dtype, *_rest) in schema.items():
                        if f in data and data[f].dtype != np.dtype(dtype):
                            problems.append(f"{key}/{f}: dtype {data[f].dtype}, expected {dtype}")
                        if f in data and data[f].dtype.kind == "f" and not np.isfinite(data[f]).all():
                            problems.append(f"{key}/{f}: non-finite values")
                    try:
                        T, _ = _check_episode(ds.kind, data)
                        if T != int(g.attrs.get("length", -1)):
                            problems.append(f"{key}: length attribute {g.attrs.get('length')} != {T}")
                    except ValueError as e:
                        problems.append(f"{key}: {e}")
    return problems



def merge(inputs: list[str | Path], output: str | Path, recipe_json: str | None = None) -> Path:
    """Combine shards of one kind and major version into ``output``, renumbering episodes."""
    kinds, majors, first = set(), set(), None
    for p in inputs:
        with Dataset(p) as ds:
            kinds.add(ds.kind)
            majors.add(ds.version.split(".")[0])
            first = first or ds.attrs
    if len(kinds) > 1:
        raise UserError(f"cannot merge files of different kinds: {', '.join(sorted(kinds))}")
    if len(majors) > 1:
        raise UserError(f"cannot merge files of different format versions: {', '.join(sorted(majors))}.x")
    kind = kinds.pop()
    if kind not in SCHEMA:
        raise UserError(f"{kind} files cannot be merged")
    out_path = Path(output)
    if out_path.resolve() in {Path(p).resolve() for p in inputs}:
        raise UserError("the merge output must not be one of its inputs")
    attrs = provenance(kind, recipe_json or first["recipe"], first["seed"], parent_record(inputs),
                       {"merged": [file_sha256(p) for p in inputs]})
    with _atomic_h5(out_path) as out:
        for k, v in attrs.items():
            out.attrs[k] = v
        counters: dict = {}
        for p in inputs:
            with Dataset(p) as ds:
                for ref in ds.episodes():
                    i = counters.get((ref.tool, ref.shape), 0)
                    counters[(ref.tool, ref.shape)] = i + 1
                    dst = out.require_group(f"{ref.tool}/{ref.shape}")
                    ds.f.copy(ds.f[ref.key], dst, episode_name(i))
                    dst[episode_name(i)].attrs["source"] = f"{p}:{ref.key}"
        out.attrs["split_seed"] = int(first["seed"])
        out.attrs["split_valid"] = json.dumps(split_episodes(_all_keys(out), 0.2, int(first["seed"])))
    return out_path
