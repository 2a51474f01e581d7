"""Every numeric recipe key has a documented valid range, checked when the recipe loads."""
import dataclasses
import typing
from pathlib import Path

import pytest
from click.testing import CliRunner

from softgpt_cli.cli import cli
from softgpt_cli.config import Recipe, describe, in_range, load_recipe

RECIPES = sorted((Path(__file__).parent.parent / "recipes").glob("*.toml"))


def _sections(obj=None, prefix=""):
    """Every section and section inside a section (pretrain.model) of the default recipe."""
    obj = Recipe() if obj is None else obj
    out = []
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            out += [(prefix + f.name, value), *_sections(value, prefix + f.name + ".")]
    return out


def _numeric(typ) -> bool:
    if typing.get_origin(typ) is tuple:
        return any(_numeric(a) for a in typing.get_args(typ))
    return typ in (int, float)


@pytest.mark.parametrize("name, section", _sections())
def test_every_numeric_field_has_a_range_that_holds_its_default(name, section):
    hints = typing.get_type_hints(type(section))
    fields = {f.name for f in dataclasses.fields(section) if f.init}  # derived (init=False) ones are not set
    ranges = getattr(section, "RANGES", {})
    assert set(ranges) <= fields, f"[{name}] RANGES names no field: {set(ranges) - fields}"
    missing = [f for f in fields if _numeric(hints[f]) and f not in ranges]
    assert not missing, f"[{name}] numeric fields without a valid range: {missing}"
    for f, spec in ranges.items():
        value = getattr(section, f)
        for v in value if isinstance(value, tuple) else (value,):
            assert in_range(v, spec), f"default {name}.{f} = {v} outside {spec}"


@pytest.mark.parametrize("recipe", RECIPES, ids=lambda p: p.stem)
def test_shipped_recipes_are_in_range(recipe):
    load_recipe(recipe)


def test_interval_edges():
    assert in_range(1, "[1, inf)") and not in_range(0, "[1, inf)")
    assert not in_range(0, "(0, 1]") and in_range(1, "(0, 1]") and not in_range(1, "[0, 1)")
    assert not in_range(float("nan"), "[0, inf)")


@pytest.mark.parametrize("setting, shown", [
    ("sim.n_particles=0", "'sim.n_particles' is 0, outside its valid range [100, 2000000]"),
    ("sim.n_particles=-5", "'sim.n_particles' is -5, outside its valid range [100, 2000000]"),
    ("sim.horizon=0", "'sim.horizon' is 0, outside its valid range [1, 100000]"),
    ("sim.surface_points=0", "'sim.surface_points' is 0, outside its valid range [32, 65536]"),
    ("sim.dt=-1e-4", "'sim.dt' is -0.0001, outside its valid range [0, 0.01]"),
    ("pretrain.model.dropout=1", "'pretrain.model.dropout' is 1.0"),
    ("run.seeds=0,-1", "'run.seeds' is -1"),
    ("finetune.residual=-0.1", "'finetune.residual' is -0.1, outside its valid range [0, 2]"),
    ("explore.release_steps=-1", "'explore.release_steps' is -1, outside its valid range [0, 100000]"),
    ("explore.overlap_updates=maybe", "'explore.overlap_updates' expects bool, got 'maybe'"),
])
def test_out_of_range_is_one_line_exit_2_before_anything_is_written(tmp_path, setting, shown):
    out = tmp_path / "x.h5"
    res = CliRunner().invoke(cli, ["explore", "--tool", "knife", "--shape", "ball", "-o", str(out),
                                   "--set", setting])
    assert res.exit_code == 2
    assert res.stderr.count("\n") == 1 and shown in res.stderr, res.stderr
    assert not list(tmp_path.iterdir())


def test_recipe_command_lists_every_key_with_range_and_meaning():
    res = CliRunner().invoke(cli, ["recipe", "--set", "sim.n_particles=500"])
    assert res.exit_code == 0
    lines = res.output.splitlines()
    assert "  n_particles = 500    valid [100, 2000000]" in lines
    assert all(len(line) <= 100 for line in lines)
    assert sum(1 for _ in describe(Recipe())) == sum(1 for line in lines
                                                     if " = " in line and not line.startswith("      "))
    bad = CliRunner().invoke(cli, ["recipe", "--set", "sim.horizon=0"])
    assert bad.exit_code == 2 and "valid range [1, 100000]" in bad.stderr


def test_every_recipe_field_is_in_the_hashed_set_or_registered_as_added():
    """A new recipe field must not silently change every settings hash (and so invalidate every committed
    study part): it goes into recipe_keys.ADDED_FIELDS with the value it was added at."""
    import json
    from pathlib import Path

    from softgpt_cli.config import Recipe
    from softgpt_cli.recipe_keys import ADDED_FIELDS, field_names
    fixed = set(json.loads((Path(__file__).parent / "data" / "recipe_fields.json").read_text()))
    new = {n for n in field_names(Recipe().to_dict()) if "." in n} - fixed
    assert new <= set(ADDED_FIELDS), f"register these in recipe_keys.ADDED_FIELDS: {sorted(new - set(ADDED_FIELDS))}"


def test_an_added_field_at_its_added_value_leaves_the_hash_as_it_was(monkeypatch):
    import hashlib
    import json

    from softgpt_cli import recipe_keys
    from softgpt_cli.config import Recipe, load_recipe
    recipe = Recipe()
    d = recipe.to_dict()["finetune"]
    # what the code before the field hashed (the fields added since at their added values left out too)
    without = {k: v for k, v in d.items() if k != "lam" and recipe_keys.ADDED_FIELDS.get(f"finetune.{k}", d) != v}
    before = hashlib.sha256(json.dumps({"finetune": without}, sort_keys=True).encode()).hexdigest()[:16]
    monkeypatch.setitem(recipe_keys.ADDED_FIELDS, "finetune.lam", d["lam"])
    assert recipe.section_hash("finetune") == before
    assert load_recipe(None, ["finetune.lam=0.25"]).section_hash("finetune") != before  # set otherwise: hashed
