"""Skeleton model throughput on the CPU: inference frames/s and training seconds per epoch.

Prints one JSON line. Inference: batched clouds of ``--points`` points through
``model.skeletonise``. Training: Adam steps (forward, the Point2Skeleton loss,
backward) timed over a fraction of an epoch and extrapolated to ``--epoch-frames``
frames (the JSON says so); also at the quick recipe's P=512.

    python benchmarks/skeletonise_throughput.py [--threads 2] [--points 1024]
"""
from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np
import torch

from softgpt_cli.skeleton.config import SkeletonConfig
from softgpt_cli.skeleton.synthetic import rolling_episode
from softgpt_cli.skeleton.train import SkeletonTrainer, build_model


def clouds(n: int, p: int) -> torch.Tensor:
    """(n, p, 3) dough-like clouds: squashed balls and boxes."""
    rng = np.random.default_rng(0)
    eps = [rolling_episode(p, 9, rng, ("ball", "box")[i % 2]) for i in range(-(-n // 10))]
    return torch.from_numpy(np.concatenate(eps)[:n])


def timed(fn) -> tuple[float, float]:
    """(wall seconds, this process's CPU seconds) of ``fn()``."""
    t, c = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - t, time.process_time() - c


def inference_fps(p: int, frames: int, batch: int) -> tuple[float, float]:
    """Frames per wall second and per CPU second of ``model.skeletonise``."""
    model = build_model(p, SkeletonConfig(), seed=0)
    x = clouds(frames, p)
    model.skeletonise(x[:batch], batch)  # warm-up
    wall, cpu = timed(lambda: model.skeletonise(x, batch))
    return frames / wall, frames / cpu


def train_fps(p: int, steps: int, cfg: SkeletonConfig) -> tuple[float, float]:
    """Training frames per wall second and per CPU second (Point2Skeleton-phase steps)."""
    trainer = SkeletonTrainer(build_model(p, cfg, seed=0), cfg)
    b = cfg.batch_size
    x = clouds(b * (steps + 1), p)
    trainer.update(x[:b], pretrain=False)  # warm-up

    def run():
        for i in range(1, steps + 1):
            trainer.update(x[i * b:(i + 1) * b], pretrain=False)

    wall, cpu = timed(run)
    return steps * b / wall, steps * b / cpu


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=torch.get_num_threads())
    ap.add_argument("--points", type=int, default=1024)
    ap.add_argument("--frames", type=int, default=512, help="inference frames timed")
    ap.add_argument("--batch", type=int, default=SkeletonConfig().batch_frames, help="inference batch")
    ap.add_argument("--steps", type=int, default=10, help="training steps timed")
    ap.add_argument("--epoch-frames", type=int, default=10_000)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    cfg = SkeletonConfig()
    load = os.getloadavg()[0]
    fps, fps_cpu = inference_fps(a.points, a.frames, a.batch)
    train = {p: train_fps(p, a.steps, cfg) for p in sorted({a.points, 512})}
    print(json.dumps({
        "benchmark": "skeletonise_throughput",
        "torch": torch.__version__, "threads": a.threads, "cpu_count": os.cpu_count(),
        "load_average_1min_at_start": round(load, 2),
        "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY", "(default)"),
        "note": "per_cpu_s figures divide by this process's CPU time: with --threads 1 they are "
                "what one uncontended core gives, whatever else the machine runs",
        "inference": {"points": a.points, "batch": a.batch, "frames": a.frames,
                      "frames_per_s": round(fps, 1), "frames_per_cpu_s": round(fps_cpu, 1),
                      "target_frames_per_s": 100},
        "training": {
            "batch_size": cfg.batch_size, "epoch_frames": a.epoch_frames,
            "timed": f"{a.steps} steps of {cfg.batch_size} frames, extrapolated to an epoch",
            **{f"p{p}_frames_per_s": round(v[0], 1) for p, v in train.items()},
            **{f"p{p}_s_per_epoch": round(a.epoch_frames / v[0], 1) for p, v in train.items()},
            **{f"p{p}_cpu_s_per_epoch": round(a.epoch_frames / v[1], 1) for p, v in train.items()},
            "default_epoch_s_p512": round(cfg.epoch_frames / train[512][0], 1),
            "default_epoch_frames": cfg.epoch_frames,
        },
    }))


if __name__ == "__main__":
    main()
