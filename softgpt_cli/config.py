"""Recipes: frozen dataclass configs, overridden by TOML files and ``--set key=value``.

A recipe is one :class:`Recipe` with a section per stage. A TOML file only
overrides fields; an unknown key or a value of the wrong type is a
:class:`UserError` that names the key.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path

from softgpt_cli.errors import UserError
from softgpt_cli.evaluate.config import EvaluateConfig
from softgpt_cli.explore.config import ExploreConfig
from softgpt_cli.finetune.config import FinetuneConfig
from softgpt_cli.pipeline.config import RunConfig
from softgpt_cli.sim.config import SimConfig
from softgpt_cli.skeleton.config import SkeletonConfig
from softgpt_cli.worldmodel.config import PretrainConfig


@dataclass(frozen=True)
class Recipe:
    name: str = "default"
    """A label recorded in every output file."""
    sim: SimConfig = field(default_factory=SimConfig)
    explore: ExploreConfig = field(default_factory=ExploreConfig)
    skeleton: SkeletonConfig = field(default_factory=SkeletonConfig)
    pretrain: PretrainConfig = field(default_factory=PretrainConfig)
    finetune: FinetuneConfig = field(default_factory=FinetuneConfig)
    evaluate: EvaluateConfig = field(default_factory=EvaluateConfig)
    run: RunConfig = field(default_factory=RunConfig)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    def section_hash(self, *sections: str) -> str:
        """sha256 of the named sections: what a stage's output depends on."""
        d = self.to_dict()
        blob = json.dumps({s: d[s] for s in sections}, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _coerce(key: str, value, typ):
    """Check/convert one value against a dataclass field type; name the key on error."""
    origin = typing.get_origin(typ)
    if typ is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "false", "1", "0", "yes", "no"):
            return value.lower() in ("true", "1", "yes")
    elif typ is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if isinstance(value, str):
            try:
                return int(value)
            except ValueError:
                pass
    elif typ is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        if isinstance(value, str):
            try:
                return float(value)
            except ValueError:
                pass
    elif typ is str:
        if isinstance(value, str):
            return value
    elif origin is tuple:
        (item,) = set(a for a in typing.get_args(typ) if a is not Ellipsis)
        if isinstance(value, str):
            value = [v for v in value.split(",") if v.strip()] if value.strip() else []
        if isinstance(value, (list, tuple)):
            return tuple(_coerce(key, v.strip() if isinstance(v, str) else v, item) for v in value)
    else:
        raise TypeError(f"unsupported config field type {typ} for {key}")
    name = getattr(typ, "__name__", str(typ))
    raise UserError(f"recipe key {key!r} expects {name}, got {value!r}")


def _apply(obj, overrides: dict, prefix: str = ""):
    """Return a copy of dataclass ``obj`` with nested ``overrides`` applied."""
    hints = typing.get_type_hints(type(obj))
    names = {f.name for f in dataclasses.fields(obj)}
    changes = {}
    for k, v in overrides.items():
        key = f"{prefix}{k}"
        if k not in names:
            raise UserError(f"unknown recipe key {key!r}; valid keys here: {', '.join(sorted(names))}")
        cur = getattr(obj, k)
        if dataclasses.is_dataclass(cur):
            if not isinstance(v, dict):
                raise UserError(f"recipe key {key!r} is a section; give it a table, not {v!r}")
            changes[k] = _apply(cur, v, key + ".")
        else:
            changes[k] = _coerce(key, v, hints[k])
    return dataclasses.replace(obj, **changes)


def parse_sets(sets: typing.Iterable[str]) -> dict:
    """Turn ``["sim.n_particles=500", ...]`` into a nested dict (values stay strings)."""
    out: dict = {}
    for s in sets:
        if "=" not in s:
            raise UserError(f"--set expects key=value, got {s!r}")
        key, value = s.split("=", 1)
        parts = key.strip().split(".")
        d = out
        for p in parts[:-1]:
            d = d.setdefault(p, {})
        d[parts[-1]] = value.strip()
    return out


def load_recipe(path: str | Path | None = None, sets: typing.Iterable[str] = ()) -> Recipe:
    """Defaults, then the TOML file at ``path``, then the ``--set`` overrides."""
    recipe = Recipe()
    if path is not None:
        p = Path(path)
        if not p.is_file():
            raise UserError(f"recipe file {str(p)!r} does not exist")
        try:
            data = tomllib.loads(p.read_text())
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
            raise UserError(f"recipe file {str(p)!r} is not valid TOML: {e}") from None
        data.setdefault("name", p.stem)
        recipe = _apply(recipe, data)
    return _apply(recipe, parse_sets(sets))


def recipe_from_dict(d: dict) -> Recipe:
    """Rebuild a recipe recorded in a file or checkpoint."""
    return _apply(Recipe(), d)
