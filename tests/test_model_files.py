"""Model files are data, not code: a pickle payload is refused unrun, a wrong file at once."""
from __future__ import annotations

import sys
import time

import pytest
from click.testing import CliRunner

from softgpt_cli.cli import cli
from tests.helpers import write_interaction


class _Payload:
    """Unpickling this would create ``marker`` (what an attacker's model file would do)."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


@pytest.fixture
def files(tmp_path):
    import torch
    from softgpt_cli.checkpoint import save_checkpoint
    from softgpt_cli.skeleton.config import SkeletonConfig
    from softgpt_cli.skeleton.train import SkeletonTrainer, build_model, checkpoint_dict
    from softgpt_cli.worldmodel.model import SoftGPT, SoftGPTConfig, model_record

    marker = tmp_path / "payload-ran"
    evil = tmp_path / "evil.pt"
    record = model_record(SoftGPT(SoftGPTConfig(hidden=8, layers=1, heads=1, window=2)))
    torch.save({**record, "extra": _Payload(marker)}, evil)  # a real SoftGPT file plus a payload
    cfg = SkeletonConfig()
    skel = save_checkpoint(tmp_path / "skel.pt", checkpoint_dict(SkeletonTrainer(build_model(64, cfg, 0), cfg),
                                                                 0, {}, []))
    h5 = tmp_path / "data.h5"
    write_interaction(h5)
    return {"evil": evil, "marker": marker, "skel": skel, "h5": h5}


def _one_line_exit_2(res, *words):
    assert res.exit_code == 2, res.output
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:"), res.output
    for w in words:
        assert w in lines[0], lines[0]


@pytest.mark.parametrize("command", [["finetune", "--task", "rolling", "--model"], ["evaluate", "--task", "rolling",
                                                                                   "--policy"]])
def test_pickle_payload_is_refused_and_does_not_run(files, command, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = CliRunner().invoke(cli, [*command, str(files["evil"]), "--quiet"])
    _one_line_exit_2(res, "refused", "could run code")
    assert not files["marker"].exists()


def test_every_loader_refuses_the_payload(files):
    from softgpt_cli.checkpoint import load_checkpoint
    from softgpt_cli.errors import UserError
    from softgpt_cli.finetune.policy import load_policy
    from softgpt_cli.skeleton.train import read_checkpoint as load_skeleton
    from softgpt_cli.worldmodel.model import load_softgpt

    for load in (load_softgpt, load_policy, load_skeleton, lambda p: load_checkpoint(p, "checkpoint")):
        with pytest.raises(UserError, match="refused"):
            load(files["evil"])
    assert not files["marker"].exists()


@pytest.mark.parametrize("command, which, words", [
    (["finetune", "--task", "rolling", "--model"], "h5", ("HDF5",)),
    (["finetune", "--task", "rolling", "--model"], "skel", ("not a SoftGPT checkpoint", "skeleton")),
    (["evaluate", "--task", "rolling", "--policy"], "h5", ("HDF5",)),
    (["evaluate", "--task", "rolling", "--policy"], "skel", ("not a finetune checkpoint", "skeleton")),
])
def test_wrong_kind_is_refused_fast_before_taichi(files, command, which, words, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    started = []
    if "taichi" in sys.modules:  # an earlier test started it: watch for a new start instead
        monkeypatch.setattr(sys.modules["taichi"], "init", lambda *a, **k: started.append(1))
    had_taichi = "taichi" in sys.modules
    t0 = time.perf_counter()
    res = CliRunner().invoke(cli, [*command, str(files[which]), "--quiet"])
    took = time.perf_counter() - t0
    _one_line_exit_2(res, *words)
    assert took < 2.0, took
    assert not started and (had_taichi or "taichi" not in sys.modules)


def test_saved_checkpoints_hold_only_tensors_and_plain_values(tmp_path):
    import numpy as np
    import torch
    from softgpt_cli.checkpoint import as_numpy, rng_state, save_checkpoint, set_rng_state

    gen = np.random.default_rng(5)
    state = rng_state(gen)
    path = save_checkpoint(tmp_path / "c.pt", {"rng": state, "buffer": {"obs": np.arange(6.0).reshape(2, 3)},
                                               "n": np.int64(3), "v": torch.__version__})
    ck = torch.load(path, weights_only=True)
    assert ck["n"] == 3 and isinstance(ck["n"], int) and ck["v"] == str(torch.__version__)
    np.testing.assert_array_equal(as_numpy(ck["buffer"])["obs"], np.arange(6.0).reshape(2, 3))
    expected = (np.random.random(), torch.rand(1).item(), gen.random())
    set_rng_state(ck["rng"], gen)
    assert (np.random.random(), torch.rand(1).item(), gen.random()) == expected  # restored exactly


def test_shipped_weights_load_without_pickle_and_give_the_same_models(tmp_path):
    """write_weights ships a checkpoint as NAME.safetensors + NAME.json (no optimiser, no RNG), and
    every loader takes the pair as it takes the .pt: the same weights, the same outputs."""
    import json

    import torch

    from softgpt_cli.checkpoint import read_weights, save_checkpoint, write_weights
    from softgpt_cli.errors import UserError
    from softgpt_cli.skeleton.config import SkeletonConfig
    from softgpt_cli.skeleton.train import SkeletonTrainer, build_model, checkpoint_dict, load_skeleton_model
    from softgpt_cli.worldmodel.model import SoftGPT, SoftGPTConfig, load_softgpt, model_record

    torch.manual_seed(0)
    model = SoftGPT(SoftGPTConfig(hidden=8, layers=1, heads=1, window=2))
    pt = save_checkpoint(tmp_path / "softgpt.pt", {**model_record(model), "optimizer": {"state": {}},
                                                   "rng": {"torch": torch.get_rng_state()}, "step": 7})
    st, meta = write_weights(torch.load(pt, weights_only=True), tmp_path / "shipped" / "softgpt")
    assert (st.name, meta.name) == ("softgpt.safetensors", "softgpt.json")
    record = json.loads(meta.read_text())
    assert record["step"] == 7 and "optimizer" not in record and "rng" not in record
    a, _ = load_softgpt(pt)
    b, ck = load_softgpt(st)
    assert ck["kind"] == "softgpt-world-model"
    for k, v in a.state_dict().items():
        assert torch.equal(v, b.state_dict()[k]), k
    cfg = SkeletonConfig()
    skel_pt = save_checkpoint(tmp_path / "skel.pt", checkpoint_dict(SkeletonTrainer(build_model(64, cfg, 0), cfg),
                                                                    0, {}, []))
    skel_st, _ = write_weights(torch.load(skel_pt, weights_only=True), tmp_path / "shipped" / "skeleton")
    clouds = torch.rand(2, 64, 3)
    with torch.no_grad():
        sa, sb = load_skeleton_model(skel_pt).skeletonise(clouds), load_skeleton_model(skel_st).skeletonise(clouds)
    for x, y in zip(sa if isinstance(sa, tuple) else (sa,), sb if isinstance(sb, tuple) else (sb,)):
        assert torch.equal(torch.as_tensor(x), torch.as_tensor(y))
    # a pair of the wrong kind, a missing sidecar and a corrupt file are one clear error each
    with pytest.raises(UserError, match="is not a SoftGPT checkpoint"):
        load_softgpt(skel_st)
    (tmp_path / "lone.safetensors").write_bytes(st.read_bytes())
    with pytest.raises(UserError, match="has no readable lone.json beside it"):
        read_weights(tmp_path / "lone.safetensors")
    (tmp_path / "bad.safetensors").write_bytes(b"\x00" * 64)
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(UserError, match="is not a readable safetensors file"):
        read_weights(tmp_path / "bad.safetensors")
