"""Recipes: frozen dataclass configs, overridden by TOML files and ``--set key=value``.

A recipe is one :class:`Recipe` with a section per stage. A TOML file only
overrides fields; an unknown key, a value of the wrong type or one outside the
field's valid range (the section's ``RANGES``, intervals such as ``"(0, 1]"``)
is a :class:`UserError` that names the key. ``softgpt recipe`` lists them all.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import re
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path

from softgpt_cli.errors import UserError
from softgpt_cli.recipe_keys import hashed_section
from softgpt_cli.evaluate.config import EvaluateConfig
from softgpt_cli.explore.config import ExploreConfig
from softgpt_cli.finetune.config import FinetuneConfig
from softgpt_cli.pipeline.config import RunConfig
from softgpt_cli.plan.config import PlanConfig
from softgpt_cli.sim.config import GoalConfig, SimConfig
from softgpt_cli.skeleton.config import SkeletonConfig
from softgpt_cli.solve.config import SolveConfig
from softgpt_cli.worldmodel.config import GoalHeadConfig, PretrainConfig


@dataclass(frozen=True)
class Recipe:
    name: str = "default"
    """A label recorded in every output file."""
    sim: SimConfig = field(default_factory=SimConfig)
    goals: GoalConfig = field(default_factory=GoalConfig)
    explore: ExploreConfig = field(default_factory=ExploreConfig)
    skeleton: SkeletonConfig = field(default_factory=SkeletonConfig)
    pretrain: PretrainConfig = field(default_factory=PretrainConfig)
    finetune: FinetuneConfig = field(default_factory=FinetuneConfig)
    evaluate: EvaluateConfig = field(default_factory=EvaluateConfig)
    run: RunConfig = field(default_factory=RunConfig)
    plan: PlanConfig = field(default_factory=PlanConfig)
    solve: SolveConfig = field(default_factory=SolveConfig)
    head: GoalHeadConfig = field(default_factory=GoalHeadConfig)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    def section_hash(self, *sections: str) -> str:
        """sha256 of the named sections: what a stage's output depends on."""
        d = self.to_dict()
        blob = json.dumps({s: hashed_section(d[s], s) if isinstance(d[s], dict) else d[s] for s in sections},
                          sort_keys=True)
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


_INTERVAL = re.compile(r"^([\[(])\s*([^,]+?)\s*,\s*([^\])]+?)\s*([\])])$")


def in_range(value, spec: str) -> bool:
    """Whether ``value`` lies in the interval ``spec``, e.g. "[1, inf)" or "(0, 0.01]"."""
    m = _INTERVAL.match(spec)
    if m is None:
        raise ValueError(f"bad range spec {spec!r}")
    lo_b, lo, hi, hi_b = m.group(1), float(m.group(2)), float(m.group(3)), m.group(4)
    v = float(value)
    if math.isnan(v):
        return False
    return (v > lo or (lo_b == "[" and v == lo)) and (v < hi or (hi_b == "]" and v == hi))


def _check_range(key: str, value, spec: str | None) -> None:
    for v in value if isinstance(value, tuple) else (value,):
        if spec is not None and isinstance(v, (int, float)) and not isinstance(v, bool) and not in_range(v, spec):
            raise UserError(f"recipe key {key!r} is {v!r}, outside its valid range {spec}")


RENAMED = {"finetune.torch_threads": "finetune.threads"}
"""Recipe keys under their old names (one release), read as the new ones: recorded recipes stay readable."""


def _apply(obj, overrides: dict, prefix: str = ""):
    """Return a copy of dataclass ``obj`` with nested ``overrides`` applied."""
    hints = typing.get_type_hints(type(obj))
    names = {f.name for f in dataclasses.fields(obj) if f.init}
    derived = {f.name for f in dataclasses.fields(obj) if not f.init}
    overrides = getattr(type(obj), "expand", lambda o: o)(overrides)  # e.g. sim.preset -> its sizes
    changes = {}
    for k, v in overrides.items():
        key = f"{prefix}{k}"
        if key in RENAMED:
            key = RENAMED[key]
            k = key.rsplit(".", 1)[-1]
        if k in derived:
            raise UserError(f"recipe key {key!r} is derived from the other settings and cannot be set")
        if k not in names:
            raise UserError(f"unknown recipe key {key!r}; valid keys here: {', '.join(sorted(names))}")
        cur = getattr(obj, k)
        if dataclasses.is_dataclass(cur):
            if not isinstance(v, dict):
                raise UserError(f"recipe key {key!r} is a section; give it a table, not {v!r}")
            changes[k] = _apply(cur, v, key + ".")
        else:
            changes[k] = _coerce(key, v, hints[k])
            _check_range(key, changes[k], getattr(obj, "RANGES", {}).get(k))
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


def _settable(obj, d: dict) -> dict:
    """``d`` without the derived (init=False) fields a recorded recipe carries."""
    out = {}
    for f in dataclasses.fields(obj):
        if f.name in d and f.init:
            v, cur = d[f.name], getattr(obj, f.name)
            out[f.name] = _settable(cur, v) if dataclasses.is_dataclass(cur) and isinstance(v, dict) else v
    return out | {k: v for k, v in d.items() if k not in {f.name for f in dataclasses.fields(obj)}}


def recipe_from_dict(d: dict) -> Recipe:
    """Rebuild a recipe recorded in a file or checkpoint."""
    return _apply(Recipe(), _settable(Recipe(), d))


def field_docs(cls) -> dict[str, str]:
    """The docstring under each field of dataclass ``cls`` and its dataclass bases (read from their source)."""
    import ast
    import inspect
    import textwrap
    out = {}
    for base in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(base):
            continue
        body = ast.parse(textwrap.dedent(inspect.getsource(base))).body[0].body
        out.update(_own_field_docs(body))
    return out


def _own_field_docs(body) -> dict[str, str]:
    import ast
    out = {}
    for node, nxt in zip(body, body[1:]):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and isinstance(nxt, ast.Expr)
                and isinstance(nxt.value, ast.Constant) and isinstance(nxt.value.value, str)):
            out[node.target.id] = " ".join(nxt.value.value.split())
    return out


def describe(recipe: Recipe) -> list[tuple[str, object, str, str]]:
    """(key, value, valid range or "", docstring) for every field of ``recipe``, in order."""
    rows = []
    for sec in dataclasses.fields(recipe):
        obj = getattr(recipe, sec.name)
        if not dataclasses.is_dataclass(obj):
            rows.append((sec.name, obj, "", field_docs(Recipe).get(sec.name, "")))
            continue
        rows += _describe_section(sec.name, obj)
    return rows


def _describe_section(prefix: str, obj) -> list[tuple[str, object, str, str]]:
    docs, ranges, rows = field_docs(type(obj)), getattr(obj, "RANGES", {}), []
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):  # a section inside a section (pretrain.model)
            rows += _describe_section(f"{prefix}.{f.name}", value)
        else:
            rows.append((f"{prefix}.{f.name}", value, ranges.get(f.name, ""), docs.get(f.name, "")))
    return rows
