"""The CLI frame: errors as one line + exit 2, recipes, dataset commands."""
import json
import subprocess
import sys

import pytest
from click.testing import CliRunner

from softgpt_cli.cli import cli
from softgpt_cli.config import load_recipe
from softgpt_cli.errors import UserError
from softgpt_cli.world import TABLE1, check_pair, valid_shapes
from tests.helpers import write_interaction


def run(*args):
    return CliRunner().invoke(cli, list(args), catch_exceptions=False)


def test_help_is_fast_and_imports_nothing_heavy():
    code = ("import sys, time; t=time.perf_counter(); from softgpt_cli.cli import cli; "
            "print(time.perf_counter()-t); "
            "print(sorted(m for m in ('torch','taichi','open3d','h5py') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split("\n")
    assert float(out[0]) < 1.0
    assert out[1] == "[]"


def test_invalid_pair_lists_valid_shapes():
    with pytest.raises(UserError, match="valid shapes for knife: ball, cuboid"):
        check_pair("knife", "random")
    with pytest.raises(UserError, match="unknown tool 'spoon'"):
        check_pair("spoon", "ball")
    assert sum(TABLE1.values()) == 57366
    assert valid_shapes("dual-flats") == ["two-balls", "random"]


def test_recipe_overrides_and_errors(tmp_path):
    r = load_recipe(None, ["sim.n_particles=500", "run.tasks=rolling,cutting", "sim.deterministic=true"])
    assert r.sim.n_particles == 500 and r.run.tasks == ("rolling", "cutting") and r.sim.deterministic
    with pytest.raises(UserError, match="unknown recipe key 'sim.n_particle'"):
        load_recipe(None, ["sim.n_particle=5"])
    with pytest.raises(UserError, match="'sim.n_particles' expects int"):
        load_recipe(None, ["sim.n_particles=lots"])
    toml = tmp_path / "r.toml"
    toml.write_text('[sim]\nn_particles = "many"\n')
    with pytest.raises(UserError, match="'sim.n_particles' expects int"):
        load_recipe(toml)
    toml.write_text('[sim]\nn_particles = 123\n[bogus]\nx = 1\n')
    with pytest.raises(UserError, match="unknown recipe key 'bogus'"):
        load_recipe(toml)
    toml.write_text('[sim]\nn_particles = 123\n')
    assert load_recipe(toml).sim.n_particles == 123 and load_recipe(toml).name == "r"


@pytest.mark.parametrize("recipe", ["quick", "data", "cpu-study", "paper"])
def test_shipped_recipes_load(recipe):
    from pathlib import Path
    r = load_recipe(Path(__file__).parent.parent / "recipes" / f"{recipe}.toml")
    assert r.name == recipe
    sizes = (r.sim.grid, r.sim.n_particles)
    assert sizes == ((64, 10000) if recipe == "paper" else (32, 1500))  # the paper's sizes, else the cpu preset


def test_dataset_info_json_and_table(tmp_path):
    path = tmp_path / "d.h5"
    written = write_interaction(path, cells=(("knife", "ball"), ("rolling-pin", "cuboid")), episodes=2, T=3)
    res = run("dataset", "info", str(path), "--json")
    assert res.exit_code == 0
    info = json.loads(res.output)
    assert info["kind"] == "interaction" and info["episodes"] == 4 and info["steps"] == 12
    assert info["contact_samples"] == sum(int(d["contact"].sum()) for d in written.values())
    cell = {(c["tool"], c["shape"]): c for c in info["cells"]}[("knife", "ball")]
    assert cell["paper"] == 8973 and cell["episodes"] == 2
    res = run("dataset", "info", str(path))
    assert res.exit_code == 0 and "8973" in res.output


def test_dataset_validate_and_merge_cli(tmp_path):
    write_interaction(tmp_path / "a.h5")
    write_interaction(tmp_path / "b.h5", seed=3)
    assert run("dataset", "validate", str(tmp_path / "a.h5")).exit_code == 0
    res = run("dataset", "merge", str(tmp_path / "a.h5"), str(tmp_path / "b.h5"), "-o", str(tmp_path / "m.h5"))
    assert res.exit_code == 0
    info = json.loads(run("dataset", "info", str(tmp_path / "m.h5"), "--json").output)
    assert info["episodes"] == 4 and len(info["parents"]) == 2


@pytest.mark.parametrize("make", ["missing", "text", "truncated"])
def test_bad_files_give_one_line_and_exit_2(tmp_path, make):
    path = tmp_path / "d.h5"
    if make == "text":
        path.write_text("not hdf5")
    elif make == "truncated":
        write_interaction(path)
        path.write_bytes(path.read_bytes()[:1000])
    proc = subprocess.run([sys.executable, "-m", "softgpt_cli", "dataset", "info", str(path)],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and proc.stderr.startswith("error: ")
    assert "Traceback" not in proc.stderr
