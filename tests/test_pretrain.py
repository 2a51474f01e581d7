"""``softgpt pretrain`` end to end at tiny sizes: it learns dynamics, doesn't collapse, resumes exactly."""
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from softgpt_cli import dataformat as fmt
from softgpt_cli.cli import cli
from softgpt_cli.config import load_recipe
from softgpt_cli.worldmodel.model import load_softgpt
from softgpt_cli.worldmodel.synthetic import blob, write_graph_file
from softgpt_cli.common import evenly_spaced
from softgpt_cli.worldmodel.train import load_graph_episodes, pretrain

CELLS = (("rolling-pin", "ball"), ("dual-flats", "two-balls"), ("knife", "cuboid"))
TINY = ["pretrain.model.layers=2", "pretrain.model.heads=2", "pretrain.model.window=8", "pretrain.batch_size=32",
        "pretrain.warmup=20", "pretrain.steps=300", "pretrain.valid_every=100", "pretrain.checkpoint_every=100",
        "pretrain.threads=1"]
MICRO = ["pretrain.model.hidden=16", "pretrain.model.layers=1", "pretrain.model.heads=2", "pretrain.model.window=6",
         "pretrain.batch_size=8", "pretrain.warmup=5", "pretrain.valid_every=10", "pretrain.checkpoint_every=10",
         "pretrain.threads=1"]


def sets(*items):
    return [a for s in items for a in ("--set", s)]


def run(*args):
    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)


@pytest.fixture(scope="module")
def graphs(tmp_path_factory):
    return write_graph_file(tmp_path_factory.mktemp("data") / "graphs.h5", CELLS, episodes=30, T=12, K=12)


@pytest.fixture(scope="module")
def small_graphs(tmp_path_factory):
    return write_graph_file(tmp_path_factory.mktemp("small") / "graphs.h5", CELLS[:2], episodes=4, T=10, K=8)


@pytest.fixture(scope="module")
def trained(graphs):
    out = graphs.parent / "softgpt.pt"
    res = run("pretrain", graphs, "-o", out, *sets(*TINY))
    assert res.exit_code == 0, res.output
    return out, res.output


def test_cli_writes_checkpoint_and_metrics(trained, graphs):
    out, output = trained
    assert "test split rollouts" in output and "persistence" in output
    model, ckpt = load_softgpt(out)
    assert ckpt["complete"] and ckpt["step"] == 300 and ckpt["model_config"]["n_object_nodes"] == 12
    assert {"optimizer", "scheduler", "rng", "run_config", "recipe", "history", "metrics"} <= set(ckpt)
    assert ckpt["dataset_hashes"] == [{"path": str(graphs), "sha256": fmt.file_sha256(graphs)}]
    # keep_best: the checkpoint's weights are the best validation's, and say which
    scores = {h["step"]: h["valid/latent_1step_vs_persistence"] for h in ckpt["history"]}
    assert ckpt["best_step"] == min(scores, key=scores.get) == ckpt["metrics"]["best_step"]
    for k, v in ckpt["best_state"].items():
        assert torch.equal(ckpt["model"][k], v), k
    saved = json.loads(out.with_name("softgpt.metrics.json").read_text())
    assert saved["skeleton/4step_model"] == pytest.approx(ckpt["metrics"]["skeleton/4step_model"])
    again = run("pretrain", graphs, "-o", out, *sets(*TINY))  # finished: nothing to redo
    assert again.exit_code == 0 and "already complete" in again.output


def test_three_disjoint_splits_by_episode(trained, graphs):
    ckpt = load_softgpt(trained[0])[1]
    valid, test = set(ckpt["valid_episodes"]), set(ckpt["test_episodes"])
    assert valid and test and not valid & test
    m = ckpt["metrics"]
    assert m["split"] == "test" and m["split/test_episodes"] == len(test) and m["split/valid_episodes"] == len(valid)
    assert m["split/train_episodes"] + len(valid) + len(test) == 3 * 30  # every episode in exactly one split
    with fmt.open_dataset(graphs, "graph") as ds:
        seed = int(ds.attrs["split_seed"])
        keys = [r.key for r in ds.episodes()]
    assert test == {f"{graphs.name}:{k}" for k in fmt.split_episodes(keys, 0.2, seed)}  # the file's own split


def test_evaluated_held_out_episodes_spread_over_the_cells(graphs):
    # the file lists its episodes cell by cell: a cap on the evaluated episodes must not keep one cell
    _, valid, test, info = load_graph_episodes([graphs], 0.15, 0.2, 6)
    with fmt.open_dataset(graphs, "graph") as ds:
        whole = {f"{graphs.name}:{k}" for k in fmt.split_episodes([r.key for r in ds.episodes()], 0.2,
                                                                   int(ds.attrs["split_seed"]))}
    evaluated = info["evaluated_episodes"]["test"]
    assert len(test) == len(evaluated) == 6 and len(valid) == len(info["evaluated_episodes"]["valid"]) == 6
    assert set(evaluated) < whole == set(info["test_episodes"])  # the checkpoint keeps the whole split
    cells = {k.split(":")[1].rsplit("/", 1)[0] for k in evaluated}
    assert cells == {f"{t}/{s}" for t, s in CELLS}, cells
    assert evenly_spaced(10, 4) == [0, 3, 6, 9] and evenly_spaced(3, 5) == [0, 1, 2]


def test_two_episodes_train_without_early_stopping(tmp_path):
    two = write_graph_file(tmp_path / "two.h5", CELLS[:1], episodes=2, T=6, K=8)
    m = pretrain([two], tmp_path / "m.pt", load_recipe(None, [*MICRO, "pretrain.steps=10"]), seed=0)
    assert m["split"] == "test" and m["split/test_episodes"] == 1 and m["split/valid_episodes"] == 0
    assert m["best_step"] == 10 and "valid/latent_1step_vs_persistence" not in m


def test_beats_persistence_on_held_out_dynamics(trained):
    m = load_softgpt(trained[0])[1]["metrics"]
    assert m["frames/1step"] > 20 and m["frames/4step"] > 20
    for space in ("latent", "skeleton"):
        for h in (1, 4):
            assert m[f"{space}/{h}step_model"] < m[f"{space}/{h}step_persistence"], (space, h, m)
    assert m["skeleton/1step_model"] < m["skeleton/1step_persistence_decoded"]


def test_embeddings_of_different_shapes_stay_apart(trained):
    model = load_softgpt(trained[0])[0]
    r = 0.09  # one size and place, so only the shape differs: ball, cuboid, and a cake of equal volume
    shapes = [blob("ball", (r, r, r), (0.5, r, 0.5), 12), blob("cuboid", (r, r, r), (0.5, r, 0.5), 12),
              blob("ball", (1.7 * r, r / 3, 1.7 * r), (0.5, r / 3, 0.5), 12)]
    s, rad, link = (torch.as_tensor(np.stack(x)) for x in zip(*shapes))
    with torch.no_grad():
        eps = model.state_embedding(s, rad, link.long())  # (3, H), each of norm sqrt(H)
        height = np.ptp(model.decode(eps)[0][..., 1].numpy(), axis=1)
    d = torch.cdist(eps, eps)
    assert d[0, 1] > 1.0 and d[0, 2] > 1.0 and d[1, 2] > 1.0, d  # a collapsed encoder gives 0
    assert height[2] < 0.5 * min(height[0], height[1])  # the decoded cake is flat, the others not


def _state(path):
    return load_softgpt(path)[1]


def test_resume_equals_uninterrupted(small_graphs, tmp_path):
    recipe = load_recipe(None, [*MICRO, "pretrain.steps=30"])
    pretrain([small_graphs], tmp_path / "a.pt", recipe, seed=3)
    pretrain([small_graphs], tmp_path / "b.pt", recipe, seed=3, stop_after=25)  # "killed" after step 25
    assert _state(tmp_path / "b.pt")["step"] == 20  # the last checkpoint
    pretrain([small_graphs], tmp_path / "b.pt", recipe, seed=3)
    a, b = _state(tmp_path / "a.pt"), _state(tmp_path / "b.pt")
    assert b["step"] == 30 and b["complete"]
    for k in a["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), k
    assert a["optimizer"]["state"][0]["exp_avg"].equal(b["optimizer"]["state"][0]["exp_avg"])
    assert a["metrics"] == b["metrics"]


def test_kill_minus_nine_then_resume(small_graphs, tmp_path):
    steps = 150
    args = [*sets(*MICRO, f"pretrain.steps={steps}"), "--seed", "1", "--quiet"]
    out = tmp_path / "killed.pt"
    proc = subprocess.Popen([sys.executable, "-m", "softgpt_cli", "pretrain", str(small_graphs), "-o", str(out), *args],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.time() + 600  # a loaded machine can take minutes to start
    while not out.exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert out.exists(), proc.stderr.read().decode()
    killed_at = _state(out)["step"]
    if killed_at >= steps:
        pytest.skip("the run finished before it could be killed")
    res = subprocess.run([sys.executable, "-m", "softgpt_cli", "pretrain", str(small_graphs), "-o", str(out), *args],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    pretrain([small_graphs], tmp_path / "ref.pt", load_recipe(None, [*MICRO, f"pretrain.steps={steps}"]), seed=1)
    a, b = _state(tmp_path / "ref.pt"), _state(out)
    assert b["step"] == steps
    for k in a["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), (k, killed_at)


def test_other_settings_refuse_to_resume(small_graphs, tmp_path):
    out = tmp_path / "m.pt"
    assert run("pretrain", small_graphs, "-o", out, "--quiet", *sets(*MICRO, "pretrain.steps=3")).exit_code == 0
    res = run("pretrain", small_graphs, "-o", out, *sets(*MICRO, "pretrain.steps=4"))
    assert res.exit_code == 2 and "other settings" in res.output
    assert "pretrain.steps: 3 in the file, 4 now" in res.output  # names the key with both values
    res = run("pretrain", small_graphs, "-o", out, "--overwrite", "--quiet", *sets(*MICRO, "pretrain.steps=4"))
    assert res.exit_code == 0 and _state(out)["step"] == 4


def test_bad_inputs_exit_2(small_graphs, tmp_path):
    res = run("pretrain", tmp_path / "missing.h5", "-o", tmp_path / "m.pt")
    assert res.exit_code == 2 and "does not exist" in res.output and "Traceback" not in res.output
    target = fmt.write_bank(tmp_path / "target.h5", "rolling", {}, [], "{}", 0, complete=True)
    res = run("pretrain", target, "-o", tmp_path / "m.pt")
    assert res.exit_code == 2 and "expected graph or interaction" in res.output
    (tmp_path / "junk.h5").write_text("junk")
    assert run("pretrain", tmp_path / "junk.h5").exit_code == 2
    res = run("pretrain", small_graphs, "-o", tmp_path / "m.pt", "--set", "pretrain.nonsense=1")
    assert res.exit_code == 2 and "unknown recipe key 'pretrain.nonsense'" in res.output
    res = run("pretrain", small_graphs, "-o", tmp_path / "m.pt", "--set", "pretrain.steps=many")
    assert res.exit_code == 2 and "pretrain.steps" in res.output
    res = run("pretrain", small_graphs, "-o", tmp_path / "m.h5")
    assert res.exit_code == 2 and ".pt" in res.output
    one = write_graph_file(tmp_path / "one.h5", CELLS[:1], episodes=1, T=4, K=8)
    res = run("pretrain", one, "-o", tmp_path / "m.pt")
    assert res.exit_code == 2 and "training and test episodes" in res.output


def test_interaction_input_is_skeletonised_first_and_reused(small_graphs, tmp_path, monkeypatch):
    from tests.helpers import write_interaction
    data = tmp_path / "data.h5"
    write_interaction(data)
    calls = []

    def fake_skeletonise(input_path, output_path, recipe, seed, device, model_path=None, overwrite=False, quiet=False):
        calls.append((Path(input_path), Path(output_path)))
        g = write_graph_file(output_path, CELLS[:2], episodes=4, T=10, K=8)
        with fmt.open_dataset(g) as ds:
            assert ds.kind == "graph"
        import h5py
        with h5py.File(g, "a") as f:  # what skeletonise records: its input among the parents
            f.attrs["parents"] = json.dumps(fmt.parent_record([input_path]))
        return Path(output_path)

    try:
        import softgpt_cli.skeleton.run as skeleton_run
        monkeypatch.setattr(skeleton_run, "skeletonise_file", fake_skeletonise)
    except ModuleNotFoundError:  # the skeletonise stage is not in this checkout yet
        import types
        fake = types.ModuleType("softgpt_cli.skeleton.run")
        fake.skeletonise_file = fake_skeletonise
        monkeypatch.setitem(sys.modules, "softgpt_cli.skeleton.run", fake)
    out = tmp_path / "m.pt"
    res = run("pretrain", data, "-o", out, *sets(*MICRO, "pretrain.steps=3"))
    assert res.exit_code == 0, res.output
    assert "running skeletonise first" in res.output
    assert calls == [(data, tmp_path / "data.graph.h5")]
    res = run("pretrain", data, "-o", out, "--overwrite", *sets(*MICRO, "pretrain.steps=3"))
    assert res.exit_code == 0 and "reusing its graph file" in res.output and len(calls) == 1


def test_interaction_file_through_the_real_skeletonise_stage(tmp_path):
    pytest.importorskip("softgpt_cli.skeleton.run")
    from tests.helpers import write_interaction
    data = tmp_path / "data.h5"
    write_interaction(data, cells=(("knife", "ball"), ("rolling-pin", "ball")), episodes=3, T=4)
    args = ["pretrain", data, "-o", tmp_path / "m.pt", *sets(*MICRO, "pretrain.model.window=4", "pretrain.steps=3",
                                                            "skeleton.epochs=1", "skeleton.pretrain_epochs=1")]
    res = run(*args)
    assert res.exit_code == 0, res.output
    assert "running skeletonise first" in res.output and (tmp_path / "data.graph.h5").exists()
    with fmt.open_dataset(tmp_path / "data.graph.h5", "graph") as ds:
        assert fmt.file_sha256(data) in {p["sha256"] for p in json.loads(ds.attrs["parents"])}
    res = run(*args, "--overwrite")
    assert res.exit_code == 0 and "reusing its graph file" in res.output


def test_validation_on_other_explorers_and_augmentation(small_graphs, tmp_path):
    """--valid: another file's episodes choose the kept step, the training split is unchanged and the
    file is recorded apart from the training data; pretrain.augment moves the training windows (the
    weights differ from unaugmented ones), and bad values of both are one line and exit 2."""
    other = write_graph_file(tmp_path / "other.h5", CELLS[:2], episodes=3, T=10, K=8, seed=7)
    micro = sets(*MICRO, "pretrain.steps=20")
    base, fresh = tmp_path / "base.pt", tmp_path / "fresh.pt"
    assert run("pretrain", small_graphs, "-o", base, "--quiet", *micro).exit_code == 0
    res = run("pretrain", small_graphs, "--valid", other, "-o", fresh, "--quiet", *micro)
    assert res.exit_code == 0, res.output
    a, b = _state(base), _state(fresh)
    assert {k.split(":")[0] for k in b["valid_episodes"]} == {"other.h5"} and len(b["valid_episodes"]) == 6
    assert b["test_episodes"] == a["test_episodes"]
    assert b["metrics"]["split/train_episodes"] == a["metrics"]["split/train_episodes"]
    assert b["dataset_hashes"][-1] == {"path": str(other), "sha256": fmt.file_sha256(other), "role": "valid"}
    turned = tmp_path / "d4.pt"
    assert run("pretrain", small_graphs, "-o", turned, "--quiet", *micro, "--set", "pretrain.augment=d4").exit_code == 0
    assert any(not torch.equal(v, _state(turned)["model"][k]) for k, v in a["model"].items())
    res = run("pretrain", small_graphs, "--valid", small_graphs, "-o", tmp_path / "x.pt", *micro)
    assert res.exit_code == 2 and "also an input" in res.output
    res = run("pretrain", small_graphs, "-o", tmp_path / "x.pt", *micro, "--set", "pretrain.augment=flip")
    assert res.exit_code == 2 and "pretrain.augment must be one of" in res.output
    from tests.helpers import write_graphs
    (tmp_path / "other.skel.pt").write_bytes(b"another skeleton model")
    skeletons = write_graphs(tmp_path / "skel.h5", [tmp_path / "other.skel.pt"], CELLS[:1], episodes=2)
    res = run("pretrain", small_graphs, "--valid", skeletons, "-o", tmp_path / "x.pt", *micro)
    assert res.exit_code == 2 and "another skeleton model" in res.output
    bank = fmt.write_bank(tmp_path / "bank.h5", "rolling", {}, [], "{}", 0, complete=True)
    res = run("pretrain", small_graphs, "--valid", bank, "-o", tmp_path / "x.pt", *micro)
    assert res.exit_code == 2 and "expected graph" in res.output
    assert not (tmp_path / "x.pt").exists()
