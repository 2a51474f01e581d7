"""Reading finished SoftGPT files: header checks, episodes, composition."""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

import h5py
import numpy as np

from softgpt_cli import __version__
from softgpt_cli.dataformat.schema import FORMAT_NAME, OLD_KINDS, SUPPORTED_MAJOR
from softgpt_cli.errors import UserError


@dataclass(frozen=True)
class EpisodeRef:
    tool: str
    """Tool (interaction, graph); an evaluation file keeps the task here (see ``task``)."""
    shape: str
    """Shape (interaction, graph); an evaluation file keeps the policy here (see ``policy``)."""
    name: str

    @property
    def key(self) -> str:
        return f"{self.tool}/{self.shape}/{self.name}"

    @property
    def task(self) -> str:
        """The task of an evaluation file's episode."""
        return self.tool

    @property
    def policy(self) -> str:
        """The policy (or reference) of an evaluation file's episode."""
        return self.shape


def _open_h5(path: Path) -> h5py.File:
    if not path.exists():
        raise UserError(f"file {str(path)!r} does not exist")
    if path.is_dir():
        raise UserError(f"{str(path)!r} is a directory, not a SoftGPT file")
    if not h5py.is_hdf5(path):
        raise UserError(f"{str(path)!r} is not an HDF5 file")
    try:
        return h5py.File(path, "r")
    except OSError as e:
        raise UserError(f"{str(path)!r} is truncated or corrupt and cannot be opened ({e})") from None


class Dataset:
    """Read access to a finished SoftGPT file; use as a context manager."""

    def __init__(self, path: str | Path, kind: str | tuple[str, ...] | None = None):
        self.path = Path(path)
        self.f = _open_h5(self.path)
        try:
            self._check_header(kind)
        except BaseException:
            self.f.close()
            raise

    def _check_header(self, kind):
        a = self.f.attrs
        if a.get("format") != FORMAT_NAME:
            raise UserError(f"{str(self.path)!r} is an HDF5 file but not a SoftGPT dataset")
        version = str(a.get("format_version", "0.0.0"))
        major = int(version.split(".")[0])
        if major > SUPPORTED_MAJOR:
            raise UserError(
                f"{str(self.path)!r} uses format version {version}, newer than this softgpt "
                f"{__version__} supports ({SUPPORTED_MAJOR}.x); upgrade softgpt"
            )
        self.version = version
        self.kind = OLD_KINDS.get(str(a.get("kind")), str(a.get("kind")))
        kinds = (kind,) if isinstance(kind, str) else kind
        if kinds and self.kind not in kinds:
            raise UserError(
                f"{str(self.path)!r} is a {self.kind} file; expected {' or '.join(kinds)}"
            )

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self):
        self.f.close()

    @property
    def attrs(self) -> dict:
        out = {}
        for k, v in self.f.attrs.items():
            out[k] = v.item() if isinstance(v, np.generic) else v
        return out

    def recipe(self) -> dict:
        return json.loads(self.f.attrs.get("recipe", "{}"))

    def settings(self) -> dict:
        return json.loads(self.f.attrs.get("settings", "{}"))

    def episodes(self, a: str | None = None, b: str | None = None) -> list[EpisodeRef]:
        """Complete episodes, optionally only those of one tool/shape (task/policy)."""
        out = []
        for ga in sorted(self.f.keys()) if a is None else [a]:
            if ga not in self.f:
                continue
            for gb in sorted(self.f[ga].keys()) if b is None else [b]:
                if gb not in self.f[ga]:
                    continue
                for name, g in sorted(self.f[ga][gb].items()):
                    if g.attrs.get("complete", False):
                        out.append(EpisodeRef(ga, gb, name))
        return out

    def episode_attrs(self, ref: EpisodeRef) -> dict:
        return {k: (v.item() if isinstance(v, np.generic) else v)
                for k, v in self.f[ref.key].attrs.items()}

    def field_shape(self, ref: EpisodeRef, field: str) -> tuple[int, ...]:
        """The array shape of one field of an episode, without reading it."""
        return tuple(self.f[ref.key][field].shape)

    def read(self, ref: EpisodeRef, fields: Iterable[str] | None = None) -> dict[str, np.ndarray]:
        g = self.f[ref.key]
        names = list(fields) if fields is not None else list(g.keys())
        out = {}
        for n in names:
            try:
                out[n] = g[n][()]
            except OSError as e:
                raise UserError(
                    f"{str(self.path)!r}: dataset {ref.key}/{n} fails its checksum or cannot be "
                    f"read ({e}); the file is corrupt"
                ) from None
        return out

    def split(self) -> tuple[list[EpisodeRef], list[EpisodeRef]]:
        """The seeded train/valid split recorded in the file."""
        valid = set(json.loads(self.f.attrs.get("split_valid", "[]")))
        eps = self.episodes()
        return [e for e in eps if e.key not in valid], [e for e in eps if e.key in valid]

    def composition(self) -> dict[tuple[str, str], dict]:
        """Episodes, steps and contact samples per cell, from attributes only."""
        comp: dict = {}
        for ref in self.episodes():
            at = self.f[ref.key].attrs
            c = comp.setdefault((ref.tool, ref.shape), {"episodes": 0, "steps": 0, "contact": 0})
            c["episodes"] += 1
            c["steps"] += int(at.get("length", 0))
            c["contact"] += int(at.get("n_contact", 0))
        return comp


def open_dataset(path, kind=None) -> Dataset:
    return Dataset(path, kind)


def interaction_sources(path: Path) -> list[Path]:
    """The interaction files a data file came from: itself, or (a graph file) those among its
    parents that are still there."""
    with open_dataset(path, ("interaction", "graph")) as ds:
        if ds.kind == "interaction":
            return [Path(path)]
        parents = json.loads(ds.attrs.get("parents", "[]"))
    return [Path(p["path"]) for p in parents if str(p["path"]).endswith(".h5") and Path(p["path"]).is_file()]
