#!/usr/bin/env python3
"""Simulator throughput against the naive reference MPM, on the same scene, in the same run.

Scene: PlasticineLab's rolling-pin start, 10k particles uniform in a (0.3, 0.1, 0.3)
box on the floor, 64^3 grid, the rolling pin resting above the dough. The reference
(../shared/bench/mpm_reference.py, or $SOFTGPT_REFERENCE) runs as a subprocess on the
same scene. Both are timed in alternating rounds and each keeps its best round, so a
burst of load from other processes hits both alike.

Also measured: peak memory of this process at that size, and the time from a fresh
Python process to its first environment step once Taichi's offline cache is warm.

    python benchmarks/sim_throughput.py [--particles 10000] [--substeps 400] [--rounds 3]

prints one JSON line with particle_substeps_per_s, reference_particle_substeps_per_s
and ratio (progress goes to stderr).
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

FIRST_STEP = """
import time
t = time.perf_counter()
import numpy as np
from softgpt_cli.sim.config import SimConfig
from softgpt_cli.sim.engine import MPMSimulator, init_taichi
init_taichi("{device}", threads={threads})
sim = MPMSimulator(SimConfig(n_particles={n}, grid=64, dt=1e-4), "rolling-pin")
sim.set_tool_pose(np.array([0.5, 0.25, 0.5, 1.0, 0.0, 0.0, 0.0]))
sim.reset(np.random.default_rng(0).uniform([0.35, 3 / 64, 0.35], [0.65, 3 / 64 + 0.1, 0.65], ({n}, 3)))
sim.step()
sim.particles()
print(time.perf_counter() - t)
"""


def reference_path() -> Path:
    env = os.environ.get("SOFTGPT_REFERENCE")
    path = Path(env) if env else REPO.parent / "shared" / "bench" / "mpm_reference.py"
    if not path.exists():
        sys.exit(f"reference benchmark {path} not found; set SOFTGPT_REFERENCE to mpm_reference.py")
    return path


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def run_reference(args) -> float:
    cmd = [sys.executable, str(reference_path()), "--particles", str(args.particles), "--grid", "64",
           "--substeps", str(args.substeps), "--threads", str(args.threads), "--arch", args.device]
    env = dict(os.environ, ENABLE_TAICHI_HEADER_PRINT="0")
    out = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env).stdout
    return float(json.loads(out.strip().splitlines()[-1])["particle_substeps_per_s"])


def first_step_seconds(args) -> float:
    code = FIRST_STEP.format(device=args.device, threads=args.threads, n=args.particles)
    env = dict(os.environ, ENABLE_TAICHI_HEADER_PRINT="0", PYTHONPATH=str(REPO))
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True, env=env)
    return float(out.stdout.strip().splitlines()[-1])


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--particles", type=int, default=10000)
    ap.add_argument("--substeps", type=int, default=400)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--threads", type=int, default=0, help="0: all cores")
    ap.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    args = ap.parse_args()

    import numpy as np

    from softgpt_cli.sim.config import SimConfig
    from softgpt_cli.sim.engine import MPMSimulator, init_taichi  # before taichi: it quiets the banner

    import taichi as ti

    n = args.particles
    init_taichi(args.device, threads=args.threads)
    t0 = time.perf_counter()
    sim = MPMSimulator(SimConfig(n_particles=n, grid=64, dt=1e-4), "rolling-pin")  # the reference scene
    sim.set_tool_pose(np.array([0.5, 0.25, 0.5, 1.0, 0.0, 0.0, 0.0]))  # resting above the dough
    sim.reset(np.random.default_rng(0).uniform([0.35, 3 / 64, 0.35], [0.65, 3 / 64 + 0.1, 0.65], (n, 3)))
    for _ in range(20):  # compile and warm up, as the reference does
        sim.substep()
    ti.sync()
    log(f"compile + warm-up {time.perf_counter() - t0:.1f} s")

    ours, ref = [], []
    for r in range(args.rounds):
        t = time.perf_counter()
        for _ in range(args.substeps):
            sim.substep()
        ti.sync()
        ours.append(args.substeps * n / (time.perf_counter() - t))
        ref.append(run_reference(args))
        log(f"round {r + 1}: ours {ours[-1]:,.0f}, reference {ref[-1]:,.0f} particle-substeps/s")
    x = sim.particles()
    assert np.isfinite(x).all(), "the benchmark scene blew up"
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux
    e = sim.engine
    state_mb = (e.capacity * (3 + 3 + 4 * 9) + 4 * 64 ** 3) * 4 / 2 ** 20
    first_steps = [first_step_seconds(args) for _ in range(2)]  # the first run may fill the cache
    best, best_ref = max(ours), max(ref)
    print(json.dumps({
        "simulator": "softgpt-mls-mpm",
        "arch": args.device,
        "threads": args.threads or os.cpu_count(),
        "particles": n,
        "grid": 64,
        "substeps": args.substeps,
        "rounds": args.rounds,
        "particle_substeps_per_s": round(best, 1),
        "reference_particle_substeps_per_s": round(best_ref, 1),
        "ratio": round(best / best_ref, 3),
        "ratio_per_round": [round(a / b, 3) for a, b in zip(ours, ref)],
        "peak_rss_mb": round(peak_mb, 1),
        "sim_state_mb": round(state_mb, 1),
        "first_step_s_second_process": round(first_steps[-1], 2),
        "first_step_s_first_process": round(first_steps[0], 2),
    }))


if __name__ == "__main__":
    main()
