"""SoftGPT dataset format v1: the one module that reads and writes every data file.

The contract is specified in ``datasets/FORMAT.md``. In short:

* one HDF5 file per dataset, root attributes for provenance, groups
  ``/{a}/{b}/episode_NNNNNN`` (``a/b`` = tool/shape for interaction and graph
  files, task/policy for evaluation files), per-frame datasets chunked one
  frame per chunk, compressed and fletcher32-checksummed;
* crash safety by construction: while a stage runs, every finished episode is
  its own small HDF5 file in ``OUT.h5.parts/``, written under a temporary name
  and ``os.replace``-d into place, so a kill -9 leaves either a whole episode
  or nothing; the final file is assembled under a temporary name and
  ``os.replace``-d over ``OUT.h5``, so ``OUT.h5`` is never half-written;
* a lock file refuses a second writer on the same output.
"""
from __future__ import annotations

import contextlib
import datetime as _dt
import fcntl
import hashlib
import json
import os
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

import h5py
import numpy as np

from softgpt_cli import __version__
from softgpt_cli.checkpoint import atomic_write, replacing
from softgpt_cli.errors import UserError

FORMAT_NAME = "softgpt-dataset"
FORMAT_VERSION = "1.0.0"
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
    "evaluation": {
        "iou": ("float32", (), "T+1", True),
        "norm_inc_iou": ("float32", (), "T+1", True),
        "sdf_loss": ("float32", (), "T+1", True),
        "density_loss": ("float32", (), "T+1", True),
        "reward": ("float32", (), "T", True),
    },
}
KINDS = (*SCHEMA, "target")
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


@contextlib.contextmanager
def _atomic_h5(path: Path):
    """Context manager: an h5py file written beside ``path`` and replaced into place on success."""
    with replacing(path) as tmp, h5py.File(tmp, "w") as f:
        yield f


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


def _write_episode_group(g: h5py.Group, kind: str, data: dict, attrs: dict) -> None:
    T, _ = _check_episode(kind, data)
    for name, (dtype, trail, length, _) in SCHEMA[kind].items():
        if name not in data:
            continue
        a = np.ascontiguousarray(data[name], dtype=dtype)
        chunks = (1, *a.shape[1:]) if name in PER_FRAME_CHUNK else a.shape
        if a.size == 0:
            g.create_dataset(name, data=a)
        else:
            g.create_dataset(name, data=a, chunks=chunks, **COMPRESSION)
    for k, v in attrs.items():
        g.attrs[k] = v
    g.attrs["length"] = T
    if "contact" in data:
        g.attrs["n_contact"] = int(np.asarray(data["contact"]).sum())
    g.attrs["complete"] = True  # written last: a group without it is ignored


# ---------------------------------------------------------------- reading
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
        self.kind = str(a.get("kind"))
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


def validate(path: str | Path) -> list[str]:
    """Every problem found in the file (empty list: valid). Reads every dataset."""
    problems: list[str] = []
    with Dataset(path) as ds:
        if ds.kind not in KINDS:
            return [f"unknown kind {ds.kind!r}"]
        for key in ("created_utc", "recipe", "seed", "parents", "softgpt_version"):
            if key not in ds.f.attrs:
                problems.append(f"root attribute {key!r} missing")
        if ds.kind == "target":
            return problems + _validate_target(ds)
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


# ---------------------------------------------------------------- writing
class DatasetWriter:
    """Append finished episodes to ``path``, crash-safely; resume where a run stopped.

    ``settings`` is what must match for a rerun to continue this output: a
    different value is a :class:`UserError` unless ``overwrite``.
    """

    def __init__(self, path: str | Path, kind: str, recipe_json: str, seed: int,
                 parents: list[dict], settings: dict, overwrite: bool = False,
                 valid_fraction: float = 0.2):
        assert kind in SCHEMA, kind
        self.path = Path(path)
        self.kind = kind
        self.valid_fraction = valid_fraction
        self.parts = self.path.with_name(self.path.name + ".parts")
        self.attrs = provenance(kind, recipe_json, seed, parents, settings)
        self._lock_fd = self._lock()
        self._settings = self.attrs["settings"]
        self._changed = False
        self._keep_final = False
        try:
            self._open_existing(overwrite)
        except BaseException:
            self.close()
            raise

    def _open_existing(self, overwrite: bool) -> None:
        kind = self.kind
        if overwrite:
            shutil.rmtree(self.parts, ignore_errors=True)
        elif self.path.exists():
            with Dataset(self.path) as ds:
                if ds.kind != kind or json.dumps(ds.settings(), sort_keys=True) != self._settings:
                    raise UserError(self._mismatch(ds.kind, ds.settings()))
            self._keep_final = True
        self.parts.mkdir(parents=True, exist_ok=True)
        manifest = self.parts / "manifest.json"
        if manifest.exists():
            m = json.loads(manifest.read_text())
            if m["kind"] != kind or m["settings"] != self._settings:
                raise UserError(self._mismatch(m["kind"], json.loads(m["settings"])))
        else:
            atomic_write(manifest, json.dumps({"kind": kind, "settings": self._settings}))
        for stale in self.parts.glob("*.h5.tmp"):  # a partial episode from a killed run
            stale.unlink()

    def _mismatch(self, kind, settings) -> str:
        return (f"{str(self.path)!r} was made with other settings ({kind}, {settings}); "
                f"rerun with the same settings to resume, or pass --overwrite")

    def _lock(self):
        lock = self.path.with_name(self.path.name + ".lock")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise UserError(f"another softgpt process is writing {str(self.path)!r}") from None
        return fd

    @property
    def work_dir(self) -> Path:
        """A folder for the stage's own resumable state (checkpoints); removed on finalise."""
        return self.parts

    def _part_files(self) -> list[Path]:
        return sorted(self.parts.glob("*.h5"))

    def episodes(self, a: str | None = None, b: str | None = None) -> list[EpisodeRef]:
        """Complete episodes so far: those in the final file and in the parts folder."""
        refs = []
        if self._keep_final:
            with Dataset(self.path) as ds:
                refs += ds.episodes(a, b)
        for p in self._part_files():
            pa, pb, name = p.stem.split("__")
            if (a is None or pa == a) and (b is None or pb == b):
                refs.append(EpisodeRef(pa, pb, name))
        return refs

    def count(self, a: str, b: str) -> dict:
        """Episodes, steps and contact samples written for one cell."""
        c = {"episodes": 0, "steps": 0, "contact": 0}
        if self._keep_final:
            with Dataset(self.path) as ds:
                c.update(ds.composition().get((a, b), c))
        for p in self._part_files():
            if p.stem.startswith(f"{a}__{b}__"):
                with h5py.File(p, "r") as f:
                    at = f[f"{a}/{b}"][p.stem.split("__")[2]].attrs
                    c["episodes"] += 1
                    c["steps"] += int(at["length"])
                    c["contact"] += int(at.get("n_contact", 0))
        return c

    def write_episode(self, a: str, b: str, data: dict, attrs: dict) -> EpisodeRef:
        """Write one finished episode; after this returns it survives any crash."""
        name = episode_name(len(self.episodes(a, b)))
        part = self.parts / f"{a}__{b}__{name}.h5"
        with _atomic_h5(part) as f:
            _write_episode_group(f.create_group(f"{a}/{b}/{name}"), self.kind, data, attrs)
        self._changed = True
        return EpisodeRef(a, b, name)

    def finalize(self) -> Path:
        """Assemble the final file atomically (temp + os.replace) and remove the parts."""
        if self._changed or not self._keep_final or self._part_files():
            with _atomic_h5(self.path) as out:
                for k, v in self.attrs.items():
                    out.attrs[k] = v
                if self._keep_final:
                    with h5py.File(self.path, "r") as old:
                        for ga in old:
                            for gb in old[ga]:
                                for name in old[ga][gb]:
                                    if old[ga][gb][name].attrs.get("complete", False):
                                        old.copy(old[ga][gb][name], out.require_group(f"{ga}/{gb}"), name)
                for p in self._part_files():
                    pa, pb, name = p.stem.split("__")
                    with h5py.File(p, "r") as src:
                        src.copy(src[f"{pa}/{pb}/{name}"], out.require_group(f"{pa}/{pb}"), name)
                out.attrs["split_seed"] = int(self.attrs["seed"])
                out.attrs["split_valid"] = json.dumps(
                    split_episodes(_all_keys(out), self.valid_fraction, int(self.attrs["seed"])))
        shutil.rmtree(self.parts, ignore_errors=True)
        self.close()
        return self.path

    def close(self):
        if self._lock_fd is not None:
            self.path.with_name(self.path.name + ".lock").unlink(missing_ok=True)
            os.close(self._lock_fd)
            self._lock_fd = None


def _all_keys(f: h5py.File) -> list[str]:
    return [f"{a}/{b}/{n}" for a in f for b in f[a] for n in f[a][b]]


def split_episodes(keys: list[str], valid_fraction: float, seed: int) -> list[str]:
    """Seeded choice of validation episodes (at least one when there are two or more)."""
    keys = sorted(keys)
    if len(keys) < 2 or valid_fraction <= 0:
        return []
    n_valid = max(1, int(round(valid_fraction * len(keys))))
    rng = np.random.default_rng(seed)
    return sorted(keys[i] for i in rng.choice(len(keys), n_valid, replace=False))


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


# ---------------------------------------------------------------- targets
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
