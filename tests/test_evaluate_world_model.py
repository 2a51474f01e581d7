"""``softgpt evaluate --world-model MODEL DATA``: every contact step, per cell and overall, or one clear error."""
import json

import pytest
from click.testing import CliRunner

from softgpt_cli import dataformat as fmt
from softgpt_cli.cli import cli
from softgpt_cli.evaluate.world_model import KEYS
from tests.helpers import write_graphs, write_interaction

CELLS = (("rolling-pin", "ball"), ("knife", "cuboid"))
MICRO = ["pretrain.model.hidden=16", "pretrain.model.layers=1", "pretrain.model.heads=2", "pretrain.model.window=6",
         "pretrain.batch_size=8", "pretrain.warmup=5", "pretrain.valid_every=10", "pretrain.checkpoint_every=10",
         "pretrain.threads=1", "pretrain.steps=20"]


def run(*args):
    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """(softgpt.pt trained 20 steps, its graph file, the untrained skeleton model the graph file records)."""
    from softgpt_cli.checkpoint import save_checkpoint
    from softgpt_cli.config import load_recipe
    from softgpt_cli.skeleton.config import SkeletonConfig
    from softgpt_cli.skeleton.train import SkeletonTrainer, build_model, checkpoint_dict
    from softgpt_cli.worldmodel.train import pretrain

    d = tmp_path_factory.mktemp("world_model")
    cfg = SkeletonConfig()  # 30 skeletal points, as the graphs below
    skel = save_checkpoint(d / "skel.pt", checkpoint_dict(SkeletonTrainer(build_model(64, cfg, 0), cfg), 0, {}, []))
    graphs = write_graphs(d / "graphs.h5", [skel], CELLS)  # what skeletonise writes: its skeleton model a parent
    pretrain([graphs], d / "softgpt.pt", load_recipe(None, MICRO), seed=0)
    return d / "softgpt.pt", graphs, skel


def contact_steps(path) -> dict[str, int]:
    with fmt.open_dataset(path) as ds:
        out: dict[str, int] = {}
        for ref in ds.episodes():
            cell = f"{ref.tool}/{ref.shape}"
            out[cell] = out.get(cell, 0) + int(ds.read(ref, ["contact"])["contact"].sum())
    return out


def check_report(out, model, data, contacts, skeleton=None) -> dict:
    report = json.loads((out / "world_model.json").read_text())
    assert report["model"] == str(model) and report["model_sha256"] == fmt.file_sha256(model)
    assert report["data"] == str(data) and report["data_sha256"] == fmt.file_sha256(data)
    assert report["skeleton_model"] == (None if skeleton is None else str(skeleton))
    assert {"softgpt_version", "seed"} <= set(report) and report["horizon"] == 4
    assert set(report["cells"]) == set(contacts)
    for cell, m in [*report["cells"].items(), ("overall", report["overall"])]:
        assert tuple(m) == KEYS, cell
        assert m["frames/1step"] == (sum(contacts.values()) if cell == "overall" else contacts[cell])
    quarters = report["by_quarter"]  # each cell's episodes in recorded order, in four runs that add up
    assert len(quarters) == 4 and all(tuple(q)[1:-1] == KEYS and "latent/1step_persistence" in q for q in quarters)
    assert sum(q["episodes"] for q in quarters) == report["episodes"]
    assert sum(q["frames/1step"] for q in quarters) == report["overall"]["frames/1step"]
    return report


def test_graph_file(files, tmp_path):
    model, graphs, _ = files
    res = run("evaluate", "--world-model", model, graphs, "-o", tmp_path / "out")
    assert res.exit_code == 0, res.output
    contacts = contact_steps(graphs)
    assert all(n > 0 for n in contacts.values())
    report = check_report(tmp_path / "out", model, graphs, contacts)
    assert all(isinstance(report["overall"][k], float) for k in KEYS[1:])
    assert "skeleton" in res.stdout and "1-step" in res.stdout and "overall" in res.stdout  # the table


def test_interaction_file_is_skeletonised_with_the_models_own_skeleton_model(files, tmp_path):
    model, _, skel = files
    data = tmp_path / "data.h5"
    write_interaction(data, cells=(("knife", "ball"), ("rolling-pin", "cylinder")), episodes=2, T=4)
    res = run("evaluate", "--world-model", model, data, "-o", tmp_path / "out", "--quiet")
    assert res.exit_code == 0, res.output
    check_report(tmp_path / "out", model, data, contact_steps(data), skeleton=skel)  # found via the graph file
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["world_model.json"]  # nothing temporary left
    other = tmp_path / "other.pt"
    other.write_bytes(skel.read_bytes())
    res = run("evaluate", "--world-model", model, data, "-o", tmp_path / "out2", "--skeleton-model", other, "--quiet")
    assert res.exit_code == 0, res.output
    check_report(tmp_path / "out2", model, data, contact_steps(data), skeleton=other)


def one_error(res, out, text):
    assert res.exit_code == 2, res.output
    assert res.stderr.count("\n") == 1 and res.stderr.startswith("error: ") and text in res.stderr, res.stderr
    assert "Traceback" not in res.output and not out.exists()


def test_bad_inputs_are_one_line_and_exit_2(files, tmp_path):
    model, graphs, skel = files
    out = tmp_path / "out"
    bank = fmt.write_bank(tmp_path / "target.h5", "rolling", {}, [], "{}", 0, complete=True)
    one_error(run("evaluate", "--world-model", model, bank, "-o", out), out, "expected graph or interaction")
    one_error(run("evaluate", "--world-model", model, tmp_path / "missing.h5", "-o", out), out, "does not exist")
    (tmp_path / "junk.h5").write_text("junk")
    one_error(run("evaluate", "--world-model", model, tmp_path / "junk.h5", "-o", out), out, "not an HDF5 file")
    one_error(run("evaluate", "--world-model", skel, graphs, "-o", out), out, "not a SoftGPT checkpoint")
    one_error(run("evaluate", "--world-model", graphs, graphs, "-o", out), out, "HDF5 data file")
    (tmp_path / "junk.pt").write_bytes(b"\x00" * 64)
    one_error(run("evaluate", "--world-model", tmp_path / "junk.pt", graphs, "-o", out), out, "not a readable")
    one_error(run("evaluate", "--world-model", model, "-o", out), out, "needs the data file")
    one_error(run("evaluate", graphs, "-o", out), out, "--world-model")
    one_error(run("evaluate", "--world-model", model, graphs, "--task", "rolling", "-o", out), out, "--task")
    one_error(run("evaluate", "--world-model", model, graphs, "--skeleton-model", skel, "-o", out), out,
              "is a graph file")
    write_interaction(tmp_path / "data.h5")
    one_error(run("evaluate", "--world-model", model, tmp_path / "data.h5", "--split", "test", "-o", out), out,
              "--split test is for a graph file")
    single = write_graphs(tmp_path / "one.h5", [skel], CELLS[:1], episodes=1)
    one_error(run("evaluate", "--world-model", model, single, "--split", "test", "-o", out), out,
              "too few episodes for a test split")


def test_interaction_file_without_a_skeleton_model_to_find(tmp_path):
    import torch
    from softgpt_cli.checkpoint import save_checkpoint
    from softgpt_cli.worldmodel.model import SoftGPT, SoftGPTConfig, model_record

    torch.manual_seed(0)  # an untrained model whose graph files are gone
    model = save_checkpoint(tmp_path / "softgpt.pt", {**model_record(SoftGPT(SoftGPTConfig(hidden=8, layers=1, heads=2,
                                                                                           window=4))),
                                                      "dataset_hashes": []})
    data = tmp_path / "data.h5"
    write_interaction(data)
    out = tmp_path / "out"
    one_error(run("evaluate", "--world-model", model, data, "-o", out), out, "--skeleton-model")


def test_test_split_is_the_files_own_held_out_episodes_whatever_else_the_model_saw(files, tmp_path):
    """--split test measures on the graph file's own seeded test split: the same episodes for every
    model, and never an episode the model trained on, even when it was pre-trained on a second file
    of the same name (whose test episodes' keys are the same strings)."""
    from softgpt_cli.config import load_recipe
    from softgpt_cli.evaluate.world_model import evaluate_world_model
    from softgpt_cli.worldmodel.train import pretrain

    model, graphs, skel = files
    other = write_graphs(tmp_path / "b" / "graphs.h5", [skel], CELLS, episodes=8, attrs={"split_seed": 7})
    with fmt.open_dataset(graphs) as a, fmt.open_dataset(other) as b:
        held, held_other = fmt.test_split(a, 0.2), fmt.test_split(b, 0.2)
        assert held_other - held and held_other - held <= {r.key for r in a.episodes()}  # keys that collide
    both = tmp_path / "both.pt"
    pretrain([graphs, other], both, load_recipe(None, MICRO), seed=0)
    recipe = load_recipe(None, [])
    for m in (model, both):  # trained on the file alone, and on it beside the other
        assert evaluate_world_model(m, graphs, None, recipe, split="test")["episodes"] == len(held)
    untrained = tmp_path / "elsewhere.pt"  # a model pre-trained on the other file only: the same episodes
    pretrain([other], untrained, load_recipe(None, MICRO), seed=0)
    assert evaluate_world_model(untrained, graphs, None, recipe, split="test")["episodes"] == len(held)
