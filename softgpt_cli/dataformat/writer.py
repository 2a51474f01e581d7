"""Writing: episodes as crash-safe parts in ``OUT.h5.parts/``, assembled atomically into ``OUT.h5``.

While a stage runs, every finished episode is its own small HDF5 file in
``OUT.h5.parts/``, written under a temporary name and ``os.replace``-d into
place, so a kill -9 leaves either a whole episode or nothing; the final file is
assembled under a temporary name and ``os.replace``-d over ``OUT.h5``, so
``OUT.h5`` is never half-written. A lock file refuses a second writer.
"""
from __future__ import annotations

import contextlib
import fcntl
import json
import os
import shutil
from pathlib import Path

import h5py
import numpy as np

from softgpt_cli.checkpoint import atomic_write, replacing
from softgpt_cli.dataformat.reader import Dataset, EpisodeRef
from softgpt_cli.dataformat.schema import COMPRESSION, PER_FRAME_CHUNK, SCHEMA, _check_episode, episode_name, provenance
from softgpt_cli.errors import UserError


@contextlib.contextmanager
def _atomic_h5(path: Path):
    """Context manager: an h5py file written beside ``path`` and replaced into place on success."""
    with replacing(path) as tmp, h5py.File(tmp, "w") as f:
        yield f


def _write_episode_group(g: h5py.Group, kind: str, data: dict, attrs: dict) -> dict:
    """Write one episode into ``g``; returns what it adds to its cell's count."""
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
    n_contact = 0
    if "contact" in data:
        n_contact = g.attrs["n_contact"] = int(np.asarray(data["contact"]).sum())
    g.attrs["complete"] = True  # written last: a group without it is ignored
    return {"episodes": 1, "steps": int(T), "contact": n_contact}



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
        self.recipe_json = recipe_json
        self._lock_fd = self._lock()
        self._settings = self.attrs["settings"]
        self._changed = False
        self._keep_final = False
        # per cell: episodes, steps and contact samples, read from the files once and then kept up
        # to date as episodes are written (the lock makes this the only writer); reading them
        # again after every episode opened every part file, a cost that grew with the cell
        self._counts: dict[tuple[str, str], dict] = {}
        # fresh: nothing of an earlier run was found (no final file, no parts), so stage state kept
        # beside the output (such as explore's agents) is stale and must not be resumed
        self.fresh = True
        try:
            self._open_existing(overwrite)
        except BaseException:
            self.close()
            raise

    @property
    def _manifest(self) -> Path:
        return self.parts / "manifest.json"

    def _open_existing(self, overwrite: bool) -> None:
        kind = self.kind
        if overwrite:
            shutil.rmtree(self.parts, ignore_errors=True)
        elif self.path.exists():
            with Dataset(self.path) as ds:
                if ds.kind != kind or json.dumps(ds.settings(), sort_keys=True) != self._settings:
                    raise UserError(self._mismatch(ds.kind, ds.settings(), ds.attrs.get("recipe")))
            self._keep_final, self.fresh = True, False
        if self._manifest.exists():
            m = json.loads(self._manifest.read_text())
            if m["kind"] != kind or m["settings"] != self._settings:
                raise UserError(self._mismatch(m["kind"], json.loads(m["settings"]), m.get("recipe")))
            self.fresh = False
        for stale in self.parts.glob("*.h5.tmp"):  # a partial episode from a killed run
            stale.unlink()

    def _claim_parts(self) -> None:
        """Create the parts folder and its manifest, on the first thing a run puts there, so a run
        that fails before that leaves nothing that blocks the next one."""
        if self._manifest.exists():
            return
        self.parts.mkdir(parents=True, exist_ok=True)
        atomic_write(self._manifest, json.dumps({"kind": self.kind, "settings": self._settings,
                                                  "recipe": self.recipe_json}))

    def _mismatch(self, kind, settings: dict, recipe_json: str | None) -> str:
        if kind != self.kind:
            return (f"{str(self.path)!r} is a {kind} file, not {self.kind}; choose another output "
                    f"or pass --overwrite")
        diffs = settings_diff(settings, json.loads(self._settings), recipe_json, self.recipe_json)
        shown = "; ".join(diffs[:6]) + (f"; and {len(diffs) - 6} more" if len(diffs) > 6 else "")
        return (f"{str(self.path)!r} was made with other settings ({shown}); "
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
        self._claim_parts()
        return self.parts

    def _part_files(self) -> list[Path]:
        return part_files(self.parts)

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

    def episode_attrs(self, ref: EpisodeRef) -> dict:
        """The attributes of one complete episode, from its part or from the final file."""
        for f in (self.parts / f"{ref.tool}__{ref.shape}__{ref.name}.h5", self.path):
            if f.is_file():
                with h5py.File(f, "r") as h:
                    if ref.key in h:
                        return dict(h[ref.key].attrs)
        raise KeyError(f"{self.path}: no episode {ref.key}")

    def count(self, a: str, b: str) -> dict:
        """Episodes, steps and contact samples written for one cell."""
        if (a, b) not in self._counts:
            self._counts[(a, b)] = self._read_count(a, b)
        return dict(self._counts[(a, b)])

    def _read_count(self, a: str, b: str) -> dict:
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
        count = self.count(a, b)
        name = episode_name(count["episodes"])
        self._claim_parts()
        part = self.parts / f"{a}__{b}__{name}.h5"
        with _atomic_h5(part) as f:
            added = _write_episode_group(f.create_group(f"{a}/{b}/{name}"), self.kind, data, attrs)
        self._counts[(a, b)] = {k: count[k] + added[k] for k in count}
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
        """Release the lock; a parts folder holding nothing of this run is removed."""
        if self.parts.is_dir() and {p.name for p in self.parts.iterdir()} <= {"manifest.json"}:
            shutil.rmtree(self.parts, ignore_errors=True)
        if self._lock_fd is not None:
            self.path.with_name(self.path.name + ".lock").unlink(missing_ok=True)
            os.close(self._lock_fd)
            self._lock_fd = None


def part_files(parts: Path) -> list[Path]:
    """The finished episodes in a parts folder, one file each (``tool__shape__episode_N.h5``)."""
    return sorted(parts.glob("*.h5"))


def _flat(d, prefix: str = "") -> dict:
    if not isinstance(d, dict):
        return {prefix[:-1]: d}
    out = {}
    for k, v in d.items():
        out.update(_flat(v, f"{prefix}{k}."))
    return out


def _short(v) -> str:
    s = str(v)
    return s if len(s) <= 40 else s[:37] + "..."


def settings_diff(old: dict, new: dict, old_recipe: str | dict | None = None,
                  new_recipe: str | dict | None = None) -> list[str]:
    """'key: OLD in the file, NEW now' for each setting that differs. A hashed setting (such as
    a recipe section's sha256) is explained by the recipe keys that differ, when both recipes
    (JSON or dicts) are known (the recipe's name is a label, never a setting)."""
    from softgpt_cli.recipe_keys import ADDED_FIELDS  # where a file lacks a field added later: its added value
    fo, fn = _flat(old), _flat(new)
    out: list[str] = []
    for k in sorted(set(fo) | set(fn)):
        if fo.get(k) == fn.get(k):
            continue
        hashed = isinstance(fn.get(k), str) and len(fn[k]) >= 16 and all(c in "0123456789abcdef" for c in fn[k])
        if hashed and old_recipe and new_recipe:
            ro, rn = (_flat(json.loads(r) if isinstance(r, str) else r) for r in (old_recipe, new_recipe))
            keys = [r for r in sorted(set(ro) | set(rn)) if r != "name"
                    and ro.get(r, ADDED_FIELDS.get(r, "-")) != rn.get(r, ADDED_FIELDS.get(r, "-"))]
            if keys:
                lines = [f"{r}: {_short(ro.get(r, '-'))} in the file, {_short(rn.get(r, '-'))} now" for r in keys]
                out += [line for line in lines if line not in out]  # several hashes share recipe keys
                continue
        out.append(f"{k}: {_short(fo.get(k, '-'))} in the file, {_short(fn.get(k, '-'))} now")
    return out


def unfinished(path: str | Path) -> dict | None:
    """What an unfinished run left beside ``path`` (None when nothing): kind, finished parts
    and their composition per cell, from the parts folder alone."""
    parts = Path(path).with_name(Path(path).name + ".parts")
    manifest = parts / "manifest.json"
    if not manifest.exists():
        return None
    m = json.loads(manifest.read_text())
    comp: dict = {}
    for p in part_files(parts):
        a, b, name = p.stem.split("__")
        c = comp.setdefault((a, b), {"episodes": 0, "steps": 0, "contact": 0})
        with h5py.File(p, "r") as f:
            at = f[f"{a}/{b}/{name}"].attrs
            c["episodes"] += 1
            c["steps"] += int(at.get("length", 0))
            c["contact"] += int(at.get("n_contact", 0))
    return {"kind": m["kind"], "parts": sum(c["episodes"] for c in comp.values()), "composition": comp,
            "folder": str(parts)}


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


def split_seed(ds) -> int:
    """The seed of an open file's own splits: ``split_seed`` (the first source's seed in a merged
    file), else its ``seed``."""
    return int(ds.attrs.get("split_seed", ds.attrs.get("seed", 0)))


def test_split(ds, test_fraction: float) -> set[str]:
    """The keys of an open graph file's own seeded test episodes: what every pretrain on the file
    holds out, whatever else it is given, and what ``evaluate --world-model --split test`` measures on
    (empty with fewer than two episodes)."""
    return set(split_episodes([r.key for r in ds.episodes()], test_fraction, split_seed(ds)))
