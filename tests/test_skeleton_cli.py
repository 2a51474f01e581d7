"""`softgpt skeletonise` end to end at tiny sizes: output format, model checkpoint API,
resume after kill -9 (training and writing), bad input, and resumable training in-process."""
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from softgpt_cli import dataformat as fmt
from softgpt_cli.cli import cli
from softgpt_cli.skeleton import edges, links, load_skeleton_model
from softgpt_cli.skeleton.config import SkeletonConfig
from softgpt_cli.skeleton.synthetic import write_interaction_file
from softgpt_cli.skeleton.train import fit

TINY = ["--set", "skeleton.epoch_frames=32", "--set", "skeleton.batch_size=16"]
"""Two minibatches per epoch."""
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}


def softgpt(*args, **kw):
    return subprocess.run([sys.executable, "-m", "softgpt_cli", *map(str, args)], env=ENV,
                          capture_output=True, text=True, **kw)


def invoke(*args):
    return CliRunner().invoke(cli, [str(a) for a in args])


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return write_interaction_file(tmp_path_factory.mktemp("in") / "data.h5", n_episodes=4, steps=5,
                                  n_points=128, seed=1)


@pytest.fixture(scope="module")
def finished(data, tmp_path_factory):
    out = tmp_path_factory.mktemp("out") / "graphs.h5"
    r = softgpt("skeletonise", data, "-o", out, "--epochs", 1, "--quiet", *TINY)
    assert r.returncode == 0, r.stderr
    return out, r


def test_end_to_end_output_is_a_valid_graph_file(data, finished):
    out, r = finished
    assert invoke("dataset", "validate", out).exit_code == 0
    quality = json.loads(r.stdout.strip().splitlines()[-1])["skeleton_quality"]
    with fmt.open_dataset(out, "graph") as g, fmt.open_dataset(data, "interaction") as d:
        assert json.loads(g.attrs["skeleton_quality"]) == quality
        assert quality["split"] == "valid" and 0 < quality["point_to_sphere"] < 0.1
        assert 0 < quality["chamfer"] < 0.1
        parents = json.loads(g.attrs["parents"])
        assert [p["path"] for p in parents] == [str(data), str(out.with_name("graphs.skel.pt"))]
        assert parents[1]["sha256"] == fmt.file_sha256(out.with_name("graphs.skel.pt"))
        assert [e.key for e in g.episodes()] == [e.key for e in d.episodes()]
        for ref in d.episodes():
            src, dst = d.read(ref), g.read(ref)
            assert g.episode_attrs(ref)["source"] == ref.key
            assert dst["skeleton"].shape == (6, 30, 3) and dst["radius"].shape == (6, 30)
            assert dst["link"].dtype == np.int16 and (dst["link"] != np.arange(30)).all()
            for k in ("tool_pose", "action", "reward", "contact"):
                assert np.array_equal(src[k], dst[k])
    assert not out.with_name("graphs.h5.parts").exists()


def test_saved_model_reproduces_the_file(data, finished):
    out, _ = finished
    model = load_skeleton_model(out.with_name("graphs.skel.pt"), "cpu")
    ck = torch.load(out.with_name("graphs.skel.pt"), weights_only=True)
    assert {"model_config", "model", "optimizer", "epoch", "rng", "run_config", "dataset_sha256"} <= set(ck)
    assert ck["dataset_sha256"] == fmt.file_sha256(data)
    with fmt.open_dataset(out) as g, fmt.open_dataset(data) as d:
        ref = d.episodes()[0]
        s, r = model.skeletonise(torch.from_numpy(d.read(ref, ["points"])["points"]))
        got = g.read(ref)
    assert np.allclose(s.numpy(), got["skeleton"], atol=1e-5)
    assert np.allclose(r.numpy(), got["radius"], atol=1e-5)
    assert np.array_equal(links(got["skeleton"]), got["link"])
    assert edges(got["link"][0]).shape[0] == 2


def test_rerun_reuses_model_and_output_and_model_option(data, finished, tmp_path):
    out, first = finished
    before = fmt.file_sha256(out.with_name("graphs.skel.pt"))
    r = softgpt("skeletonise", data, "-o", out, "--epochs", 1, "--quiet", *TINY)
    assert r.returncode == 0, r.stderr
    assert fmt.file_sha256(out.with_name("graphs.skel.pt")) == before  # not retrained
    other = tmp_path / "again.h5"
    r = softgpt("skeletonise", data, "-o", other, "--model", out.with_name("graphs.skel.pt"), "--quiet")
    assert r.returncode == 0, r.stderr
    assert r.stdout.splitlines()[-1] == first.stdout.splitlines()[-1]  # same model, same quality
    with fmt.open_dataset(out) as a, fmt.open_dataset(other) as b:
        ref = a.episodes()[-1]
        assert np.array_equal(a.read(ref)["skeleton"], b.read(ref)["skeleton"])
        assert json.loads(b.attrs["parents"])[1]["sha256"] == before


def _wait_for(proc, condition, timeout=120.0):
    t = time.monotonic()
    while not condition():
        assert proc.poll() is None, "the run finished before it could be killed"
        assert time.monotonic() - t < timeout
        time.sleep(0.01)


def test_killed_runs_resume_without_lost_or_duplicated_episodes(tmp_path):
    data = write_interaction_file(tmp_path / "data.h5", n_episodes=30, steps=3, n_points=128, seed=2)
    out = tmp_path / "graphs.h5"
    parts = tmp_path / "graphs.h5.parts"
    cmd = [sys.executable, "-m", "softgpt_cli", "skeletonise", str(data), "-o", str(out),
           "--epochs", "3", "--quiet", *TINY]
    # 1. Kill -9 during training, once the first epoch's checkpoint is on disk.
    proc = subprocess.Popen(cmd, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _wait_for(proc, lambda: (parts / "skeleton-train.pt").exists())
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not out.exists() and not out.with_name("graphs.skel.pt").exists()
    # 2. Rerun; kill -9 while it writes episodes.
    proc = subprocess.Popen(cmd, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _wait_for(proc, lambda: len(list(parts.glob("*.h5"))) >= 2)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    n_parts = len(list(parts.glob("*.h5")))
    assert 2 <= n_parts < 30 and not out.exists()
    # 3. Rerun to the end.
    r = subprocess.run(cmd, env=ENV, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert invoke("dataset", "validate", out).exit_code == 0
    model = load_skeleton_model(out.with_name("graphs.skel.pt"))
    with fmt.open_dataset(out, "graph") as g, fmt.open_dataset(data) as d:
        refs = d.episodes()
        assert [e.key for e in g.episodes()] == [e.key for e in refs]
        assert [g.episode_attrs(e)["source"] for e in g.episodes()] == [e.key for e in refs]
        for ref in refs:
            s, _ = model.skeletonise(torch.from_numpy(d.read(ref, ["points"])["points"]))
            assert np.allclose(s.numpy(), g.read(ref, ["skeleton"])["skeleton"], atol=1e-5)


def test_interrupted_training_resumes_to_the_same_model(tmp_path):
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    x = (0.5 + 0.1 * rng.normal(size=(8, 128, 3))).astype(np.float32)
    cfg = SkeletonConfig(batch_size=4, epoch_frames=8, pretrain_epochs=1, epochs=2)
    whole, _ = fit(x, cfg, seed=3)

    def crash(epoch, total, info):
        if epoch == 2:
            raise KeyboardInterrupt

    ckpt = tmp_path / "ck.pt"
    with pytest.raises(KeyboardInterrupt):
        fit(x, cfg, seed=3, checkpoint=ckpt, on_epoch=crash)
    resumed, history = fit(x, cfg, seed=3, checkpoint=ckpt)
    assert [h["epoch"] for h in history] == [1, 2, 3]
    for a, b in zip(whole.model.state_dict().values(), resumed.model.state_dict().values()):
        assert torch.equal(a, b)


def test_bad_inputs_are_one_line_and_exit_2(finished, tmp_path):
    out, _ = finished
    for args, message in [
        ((tmp_path / "missing.h5",), "does not exist"),
        ((out,), "is a graph file; expected interaction"),
        ((out, "--model", tmp_path / "none.pt"), "does not exist"),
        ((out.with_name("graphs.skel.pt"),), "not an HDF5 file"),
    ]:
        r = invoke("skeletonise", *args, "-o", tmp_path / "x.h5")
        assert r.exit_code == 2, r.output
        assert r.stderr.count("\n") == 1 and message in r.stderr, r.stderr
        assert r.stderr.startswith("error: ")
