"""SoftGPT pre-training throughput: graph-steps per second and peak memory, as one JSON line.

A graph-step is one scene graph G(p_{t+1}, s_t) through the encoder, the
transformer, the losses and the backward pass. Paper sizes by default (K=30,
hidden 32, 12 layers, 4 heads), windows of 16, synthetic episodes long enough
that every window is full.

    python benchmarks/pretrain_throughput.py [--batch-size 32] [--steps 30] [--threads 1] [--device cpu]
"""
from __future__ import annotations

import argparse
import json
import platform
import resource
import time

import torch

from softgpt_cli.worldmodel.config import PretrainConfig
from softgpt_cli.worldmodel.graph import ShiftedDataset, feature_stats, graph_features
from softgpt_cli.worldmodel.model import SoftGPT, SoftGPTConfig
from softgpt_cli.worldmodel.synthetic import episode
from softgpt_cli.worldmodel.train import make_optimizer, make_scheduler, train_step


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument("--window", type=int, default=16)
    ap.add_argument("--steps", type=int, default=30, help="timed optimiser steps (after 5 warm-up steps)")
    ap.add_argument("--threads", type=int, default=PretrainConfig().threads,
                    help="torch CPU threads (0: torch's default; default: the recipe's pretrain.threads)")
    ap.add_argument("--device", default="cpu")
    a = ap.parse_args()
    if a.threads:
        torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    cells = (("rolling-pin", "ball"), ("knife", "cuboid"), ("dual-flats", "two-balls"), ("rolling-ball", "ball"))
    eps = [graph_features(episode(t, s, T=2 * a.window, K=30, seed=i), t) for i, (t, s) in enumerate(cells * 8)]
    data = ShiftedDataset(eps, a.window, a.device)
    model = SoftGPT(SoftGPTConfig(window=a.window)).to(a.device)
    model.set_feature_stats(feature_stats(eps))
    opt = make_optimizer(model, 1e-3, 0.01)
    sched = make_scheduler(opt, 5, 5 + a.steps)
    gen = torch.Generator().manual_seed(0)

    def step():
        train_step(model, data.batch(torch.randint(len(data), (a.batch_size,), generator=gen).to(a.device)), opt, sched)

    for _ in range(5):
        step()
    if a.device.startswith("cuda"):
        torch.cuda.synchronize()
        torch.cuda.reset_peak_memory_stats()
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(a.steps):
        step()
    if a.device.startswith("cuda"):
        torch.cuda.synchronize()
    dt, cpu = time.perf_counter() - t0, time.process_time() - c0
    graphs = a.steps * a.batch_size * data.window
    out = {
        "benchmark": "pretrain_throughput", "device": a.device, "threads": torch.get_num_threads(),
        "cpu": platform.processor() or platform.machine(), "batch_size": a.batch_size, "window": data.window,
        "layers": model.config.layers, "hidden": model.config.hidden, "n_object_nodes": model.config.n_object_nodes,
        "parameters": sum(p.numel() for p in model.parameters()),
        "graph_steps_per_s": round(graphs / dt, 1), "step_ms": round(1000 * dt / a.steps, 2),
        "graph_steps_per_cpu_s": round(graphs / cpu, 1),  # what the process's own cores gave, whatever else ran
        "load_avg_1min": round(__import__("os").getloadavg()[0], 2),
        "peak_rss_mib": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "target_graph_steps_per_s": 5000,
    }
    if a.device.startswith("cuda"):
        out["peak_cuda_mib"] = round(torch.cuda.max_memory_allocated() / 2 ** 20, 1)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
