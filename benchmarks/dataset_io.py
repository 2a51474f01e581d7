#!/usr/bin/env python3
"""Write and read throughput of the dataset format for 1,024-point frames.

    python benchmarks/dataset_io.py [--episodes 20] [--frames 50]

Prints one JSON line. Targets on the 2-core machine: write >= 1,000 frames/s,
read >= 5,000 frames/s, with the default compression (gzip 4 + shuffle + fletcher32).
"""
import argparse
import json
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from softgpt_cli import dataformat as fmt


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--frames", type=int, default=50)
    ap.add_argument("--points", type=int, default=1024)
    a = ap.parse_args()
    rng = np.random.default_rng(0)
    T, P = a.frames, a.points
    # a dough-like cloud: a jittered sphere shell, so compression sees realistic floats
    d = rng.standard_normal((T + 1, P, 3)).astype(np.float32)
    d = 0.5 + 0.1 * d / np.linalg.norm(d, axis=-1, keepdims=True)
    ep = {"points": d.astype(np.float32), "tool_pose": rng.random((T + 1, 7), dtype=np.float32),
          "action": rng.random((T, 3), dtype=np.float32), "reward": rng.random(T, dtype=np.float32),
          "contact": rng.random(T) < 0.5}
    frames = a.episodes * (T + 1)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.h5"
        t0 = time.perf_counter()
        w = fmt.DatasetWriter(path, "interaction", "{}", 0, [], {})
        for _ in range(a.episodes):
            w.write_episode("knife", "ball", ep, {})
        w.finalize()
        t_write = time.perf_counter() - t0
        size = path.stat().st_size
        t0 = time.perf_counter()
        with fmt.open_dataset(path) as ds:
            for ref in ds.episodes():
                ds.read(ref)
        t_read = time.perf_counter() - t0
    raw_mb = frames * P * 3 * 4 / 1e6
    print(json.dumps({
        "benchmark": "dataset_io", "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
        "frames": frames, "points_per_frame": P, "compression": "gzip4+shuffle+fletcher32",
        "write_frames_per_s": round(frames / t_write, 1), "write_mb_per_s": round(raw_mb / t_write, 1),
        "read_frames_per_s": round(frames / t_read, 1), "read_mb_per_s": round(raw_mb / t_read, 1),
        "compression_ratio": round(raw_mb * 1e6 / size, 2),
        "includes": "write = episode parts + atomic finalise; read = every field of every episode",
    }))


if __name__ == "__main__":
    main()
