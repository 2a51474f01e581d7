"""The shipped world model: models/ loads without pickle and matches its card, export-model makes
such a folder from a pretrain checkpoint, a run with other physics is warned, and the quick recipe
thinks with the shipped model."""
from __future__ import annotations

import json
import re
import struct
from dataclasses import asdict, replace
from pathlib import Path

import pytest
from click.testing import CliRunner

from softgpt_cli import dataformat as fmt
from softgpt_cli.cli import cli
from softgpt_cli.evaluate.world_model import KEYS
from tests.helpers import write_graphs, write_interaction

ROOT = Path(__file__).resolve().parents[1]
MICRO = ["pretrain.model.hidden=16", "pretrain.model.layers=1", "pretrain.model.heads=2", "pretrain.model.window=6",
         "pretrain.batch_size=8", "pretrain.warmup=5", "pretrain.valid_every=10", "pretrain.checkpoint_every=10",
         "pretrain.threads=1", "pretrain.steps=20"]
CELLS = (("rolling-pin", "ball"), ("knife", "cuboid"))


def run(*args):
    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)


def safetensors_header(path: Path) -> dict:
    """The JSON header of a safetensors file (8-byte little-endian length, then JSON): no pickle opcode."""
    raw = path.read_bytes()
    (n,) = struct.unpack("<Q", raw[:8])
    return json.loads(raw[8:8 + n])


def card_hashes(card: Path) -> dict[str, str]:
    return dict(re.findall(r"\| `([\w.]+)` \|[^|]*\|[^|]*\| `([0-9a-f]{64})` \|", card.read_text()))


# ---------------------------------------------------------------- the files in the repository
def test_shipped_files_load_without_pickle_and_match_the_card():
    from softgpt_cli.checkpoint import read_weights
    from softgpt_cli.worldmodel.model import resolve_skeleton
    from softgpt_cli.skeleton.train import load_skeleton_model
    from softgpt_cli.worldmodel.model import load_softgpt
    from softgpt_cli.worldmodel.shipped import models_dir, shipped_model

    d = models_dir()
    assert d == ROOT / "models" and shipped_model() == d / "softgpt.safetensors"
    hashes = card_hashes(d / "README.md")
    for name in ("softgpt.safetensors", "softgpt.json", "skeleton.safetensors", "skeleton.json"):
        assert hashes[name] == fmt.file_sha256(d / name), name
    for name in ("softgpt.safetensors", "skeleton.safetensors"):
        header = safetensors_header(d / name)
        assert header and all(v["dtype"] == "F32" for k, v in header.items() if k != "__metadata__")
        meta = read_weights(d / name)
        assert not {"optimizer", "scheduler", "rng", "best_state"} & set(meta)
    model, ckpt = load_softgpt(d / "softgpt.safetensors")
    skel = resolve_skeleton(d / "softgpt.safetensors", ckpt, None)
    assert skel == d / "skeleton.safetensors"
    assert load_skeleton_model(skel).config.n_skeleton == model.config.n_object_nodes == 30
    assert ckpt["sim"]["grid"] == 32 and ckpt["sim"]["n_particles"] == 1500
    assert sum(v.numel() * 4 for v in ckpt["model"].values()) < 20e6  # a few MB
    test = ckpt["evaluation"]["test"]
    assert test["split"] == "test" and test["overall"]["latent/1step_gain"] > 0  # it beats persistence
    assert set(test["overall"]) == set(KEYS)
    from softgpt_cli.worldmodel.card import fresh_reports
    fresh = fresh_reports(ckpt["evaluation"])[0]
    counted = [c for c, m in fresh["cells"].items() if m["frames/1step"] >= 200]
    assert len(counted) >= 4, fresh["cells"]


# ---------------------------------------------------------------- export-model
@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """(softgpt.pt trained 20 steps on a graph file made from an interaction file of seed 0, skel.pt)."""
    from softgpt_cli.checkpoint import save_checkpoint
    from softgpt_cli.config import load_recipe
    from softgpt_cli.skeleton.config import SkeletonConfig
    from softgpt_cli.skeleton.train import SkeletonTrainer, build_model, checkpoint_dict
    from softgpt_cli.worldmodel.train import pretrain

    d = tmp_path_factory.mktemp("shipped")
    cfg = SkeletonConfig()
    skel = save_checkpoint(d / "skel.pt", checkpoint_dict(SkeletonTrainer(build_model(64, cfg, 0), cfg), 0, {}, []))
    sim = {"preset": "cpu", "grid": 32, "n_particles": 1500}
    source = d / "interaction.h5"
    write_interaction(source, seed=0)
    graphs = write_graphs(d / "graphs.h5", [source, skel], CELLS, attrs={"sim": json.dumps(sim)})
    pretrain([graphs], d / "softgpt.pt", load_recipe(None, MICRO), seed=0)
    return d / "softgpt.pt", skel, sim


def test_export_writes_safetensors_pairs_figures_and_a_card(trained, tmp_path):
    from softgpt_cli.worldmodel.model import resolve_skeleton
    from softgpt_cli.worldmodel.model import load_softgpt

    model, skel, sim = trained
    fresh, other = tmp_path / "fresh.h5", tmp_path / "other.h5"
    write_interaction(fresh, cells=CELLS, episodes=2, T=4, seed=1)
    write_interaction(other, cells=CELLS[:1], episodes=2, T=4, seed=2)
    out = tmp_path / "models"
    res = run("export-model", model, "--fresh", fresh, "--fresh", other, "-o", out, "--quiet")
    assert res.exit_code == 0, res.output
    names = sorted(p.name for p in out.iterdir())
    assert names == ["README.md", "skeleton.json", "skeleton.safetensors", "softgpt.json", "softgpt.safetensors"]
    for name in ("softgpt.safetensors", "skeleton.safetensors"):
        assert safetensors_header(out / name)
    assert card_hashes(out / "README.md") == {n: fmt.file_sha256(out / n) for n in names if n != "README.md"}
    shipped, ckpt = load_softgpt(out / "softgpt.safetensors")
    original, _ = load_softgpt(model)
    for k, v in original.state_dict().items():
        assert (shipped.state_dict()[k] == v).all(), k
    assert resolve_skeleton(out / "softgpt.safetensors", ckpt, None) == out / "skeleton.safetensors"
    assert ckpt["sim"] == sim and ckpt["source"]["sha256"] == fmt.file_sha256(model)
    ev = ckpt["evaluation"]
    assert ev["test"]["split"] == "test" and ev["test"]["episodes"] == len(ckpt["test_episodes"])
    assert set(ev["test"]["overall"]) == set(KEYS) and set(ev["test"]["cells"]) <= {f"{t}/{s}" for t, s in CELLS}
    first, second = ev["fresh"]  # one evaluation per --fresh file, in order
    assert first["data_sha256"] == fmt.file_sha256(fresh) and first["data_recipe_seed"] == [1]
    assert set(first["cells"]) == {f"{t}/{s}" for t, s in CELLS} and second["data_recipe_seed"] == [2]
    assert set(second["cells"]) == {"/".join(CELLS[0])}
    card = (out / "README.md").read_text()
    assert "Fresh data it never saw (2 file(s)" in card and "rolling-pin/ball" in card
    assert "scripts/make-models.sh" in card and "File 2:" in card and "other.h5" in card


def test_export_refuses_fresh_data_of_the_training_seed_and_writes_nothing(trained, tmp_path):
    model, _, _ = trained
    same = tmp_path / "same.h5"
    write_interaction(same, seed=0)
    out = tmp_path / "models"
    res = run("export-model", model, "--fresh", same, "-o", out)
    assert res.exit_code == 2 and "another --seed" in res.stderr and res.stderr.count("\n") == 1, res.output
    assert not out.exists()


# ---------------------------------------------------------------- sim settings
def test_a_run_with_other_physics_gets_one_warning_line(trained, capsys):
    from softgpt_cli.finetune.run import Models
    from softgpt_cli.sim.config import SimConfig
    from softgpt_cli.worldmodel.shipped import check_sim

    model, skel, _ = trained
    sim = SimConfig()
    trained_on = asdict(sim)
    assert check_sim(trained_on, replace(sim, threads=1, horizon=20), model)  # how it runs, not what it computes
    assert capsys.readouterr().err == ""
    assert not check_sim(trained_on, replace(sim, E=1e4, tool_friction=0.5), model)
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("warning:") and "E 5000.0 -> 10000.0" in err, err
    check_sim(Models(model, skel, "cpu").ckpt["sim"], replace(sim, grid=48), model)  # pretrain recorded it
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "grid 32 -> 48" in err, err


# ---------------------------------------------------------------- the quick recipe
def test_the_quick_recipe_thinks_with_the_shipped_model(tmp_path):
    from softgpt_cli.config import load_recipe
    from softgpt_cli.pipeline.run import Pipeline
    from softgpt_cli.worldmodel.model import load_softgpt
    from softgpt_cli.worldmodel.shipped import sim_differences

    recipe = load_recipe(ROOT / "recipes" / "quick.toml", [])
    assert recipe.run.world_model == "shipped"
    pipe = Pipeline(recipe, tmp_path / "run", 0, "cpu")
    think, skel = pipe.world_model(tmp_path / "own.pt", tmp_path / "own.skel.pt")
    assert think == ROOT / "models" / "softgpt.safetensors" and skel == ROOT / "models" / "skeleton.safetensors"
    assert sim_differences(load_softgpt(think)[1]["sim"], asdict(recipe.sim)) == []  # no warning in the main job
    own = load_recipe(ROOT / "recipes" / "quick.toml", ["run.world_model="])
    assert Pipeline(own, tmp_path / "run2", 0, "cpu").world_model(tmp_path / "a.pt", tmp_path / "b") == \
        (tmp_path / "a.pt", tmp_path / "b")


def test_the_report_shows_both_models_held_out_figures(tmp_path):
    from softgpt_cli.pipeline.report import _world_model

    own = {"split": "test", "split/test_episodes": 7, "frames/1step": 40, "latent/1step_gain": 0.01,
           "latent/4step_gain": -0.05, "skeleton/1step_gain": -0.08, "skeleton/4step_gain": -0.1}
    (tmp_path / "softgpt.metrics.json").write_text(json.dumps(own))
    figures = {"frames/1step": 900, "latent/1step_gain": 0.3, "latent/4step_gain": 0.55,
               "skeleton/1step_gain": 0.24, "skeleton/4step_gain": 0.3}
    (tmp_path / "shipped.json").write_text(json.dumps({"evaluation": {
        "test": {"episodes": 700, "overall": figures},
        "fresh": [{"episodes": 200, "overall": figures, "data": "runs/fresh/s2_250.h5", "data_recipe_seed": [2]},
                  {"episodes": 60, "overall": figures, "data": "runs/fresh/s3_60.h5", "data_recipe_seed": [3]}]}}))
    text = _world_model(tmp_path / "softgpt.pt", tmp_path / "shipped.safetensors")
    assert text.splitlines()[0].startswith("shipped.safetensors is the model finetune thinks with")
    head = next(line for line in text.splitlines() if line.startswith("| gain over persistence"))
    assert "this run's model (its test split, 7 episodes)" in head
    assert "shipped.safetensors: its test split, 700 episodes" in head
    cols = head.split(" | ")
    assert len(cols) == len(set(cols))  # each fresh set named by its seed and file: no two headers alike
    assert "fresh, explore seed 2 (s2_250.h5), 200 episodes" in head and "explore seed 3 (s3_60.h5)" in head
    assert "| latent/1step_gain | +1.0% | +30.0% | +30.0% | +30.0% |" in text
    assert _world_model(tmp_path / "softgpt.pt").startswith("| metric | value |")  # thinking with its own
