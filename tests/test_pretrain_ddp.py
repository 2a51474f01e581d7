"""DistributedDataParallel: two CPU processes under torchrun (gloo) train the same model as one."""
import subprocess
import sys

import torch

from softgpt_cli.config import load_recipe
from softgpt_cli.worldmodel.model import load_softgpt
from softgpt_cli.worldmodel.synthetic import write_graph_file
from softgpt_cli.worldmodel.train import pretrain

MICRO = ["pretrain.model.hidden=16", "pretrain.model.layers=1", "pretrain.model.heads=2", "pretrain.model.window=6",
         "pretrain.batch_size=8", "pretrain.warmup=2", "pretrain.valid_every=5", "pretrain.checkpoint_every=5",
         "pretrain.steps=6", "pretrain.threads=1"]


def test_two_cpu_processes_match_one(tmp_path):
    # episodes at least one window long, so both half-batches average over equal counts
    graphs = write_graph_file(tmp_path / "g.h5", (("rolling-pin", "ball"), ("dual-flats", "two-balls")),
                              episodes=4, T=8, K=8)
    out = tmp_path / "ddp.pt"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           "-m", "softgpt_cli", "pretrain", str(graphs), "-o", str(out), "--quiet",
           *[a for s in MICRO for a in ("--set", s)]]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
    _, ddp = load_softgpt(out)
    assert ddp["world_size"] == 2 and ddp["step"] == 6 and ddp["complete"]
    assert (tmp_path / "ddp.metrics.json").exists()

    pretrain([graphs], tmp_path / "one.pt", load_recipe(None, MICRO), seed=0)
    _, one = load_softgpt(tmp_path / "one.pt")
    for k, v in one["model"].items():  # the same global batches, gradients averaged across ranks
        torch.testing.assert_close(ddp["model"][k], v, atol=1e-4, rtol=1e-4, msg=k)
