"""Ctrl-C at random moments: every stage with scenes exits 130 with its hint, never aborts, and the
resumed output is the uninterrupted one.

Long (minutes per stage), so it is marked ``stress`` and left out of the default suite; run it
before landing a change to the shutdown code (rl/rounds.py Background, sim/vec.py Scenes,
cli.py)::

    .venv/bin/python -m pytest -m stress tests/test_interrupts.py     # STRESS_N=20 interrupts per stage

Each stage runs once uninterrupted (the reference), then again into a fresh output that is
interrupted at STRESS_N random moments (SIGINT to the process group, as a terminal's Ctrl-C is)
and resumed after each, until it completes; the outputs must then equal the reference's.
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests.helpers import finetune_inputs

pytestmark = pytest.mark.stress

N = int(os.environ.get("STRESS_N", "20"))
TINY = Path(__file__).parent / "data" / "tiny.toml"
SIM = ["sim.n_particles=300", "sim.horizon=4", "sim.lqt_points=2", "sim.surface_points=128"]
FT = [*SIM, "sim.horizon=8", "finetune.hidden=32", "finetune.batch_size=8", "finetune.learning_starts=3",
      "finetune.update_every=2",
      "finetune.updates_per_interval=2", "finetune.softgpt_every=2", "finetune.softgpt_updates=2",
      "finetune.think_horizon=2", "finetune.residual=0"]
VOLATILE = {"created_utc", "wall_time", "seconds", "git_commit"}
"""Attributes and log keys that record when or how fast, not what."""
HINT = re.compile(r"interrupted: rerun the same command to resume")


def _sets(sets):
    return [a for s in sets for a in ("--set", s)]


def h5_digest(path: Path) -> str:
    """sha256 over every dataset and attribute of an HDF5 file, VOLATILE attributes left out."""
    import h5py

    h = hashlib.sha256()

    def attrs(obj):
        for k in sorted(obj.attrs):
            if k not in VOLATILE:
                h.update(f"{obj.name}@{k}={obj.attrs[k]!r}".encode())

    with h5py.File(path, "r") as f:
        attrs(f)

        def visit(name, obj):
            attrs(obj)
            if isinstance(obj, h5py.Dataset):
                h.update(name.encode() + np.ascontiguousarray(obj[()]).tobytes())
        f.visititems(visit)
    return h.hexdigest()


def json_digest(value) -> str:
    def clean(v):
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items() if k not in VOLATILE}
        return [clean(x) for x in v] if isinstance(v, list) else v
    return json.dumps(clean(value), sort_keys=True)


def log_digest(path: Path) -> str:
    return json_digest([json.loads(line) for line in path.read_text().splitlines() if line.strip()])


def policy_digest(path: Path) -> str:
    import torch

    ck = torch.load(path, weights_only=True)
    h = hashlib.sha256()
    for k in sorted(ck["agent"]["actor"]):
        h.update(k.encode() + ck["agent"]["actor"][k].numpy().tobytes())
    return h.hexdigest()


def stress(cmd: list[str], out: Path, digest, env=None, tmp: Path | None = None) -> list[float]:
    """Run ``cmd`` once into ``out`` (the reference), then anew interrupted N times; assert exit
    130 and the hint each time, and the same ``digest(out)`` at the end. Returns the moments."""
    env = {**os.environ, **(env or {})}
    t0 = time.time()
    ref = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
    assert ref.returncode == 0, ref.stderr[-3000:]
    span = time.time() - t0
    want = digest(out)
    rng = np.random.default_rng(int.from_bytes(os.urandom(4), "little"))
    moments, interrupted = [], 0

    def fresh():
        for p in out.parent.iterdir():
            shutil.rmtree(p) if p.is_dir() else p.unlink()
    fresh()
    while interrupted < N:
        moment = float(rng.uniform(0.5, max(1.0, span)))
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                                preexec_fn=lambda: (os.setpgrp(), signal.signal(signal.SIGINT, signal.SIG_DFL)))
        try:
            proc.wait(moment)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGINT)
            err = proc.communicate(timeout=120)[1]
            if proc.returncode == 0:  # the signal came as the finished stage was exiting: it is ignored
                assert digest(out) == want, f"after interrupts at {moments}"
                fresh()
                continue
            assert proc.returncode == 130, f"at {moment:.2f} s: exit {proc.returncode}\n{err[-3000:]}"
            assert HINT.search(err.strip().splitlines()[-1]), err[-3000:]
            assert "terminate called" not in err and "Traceback" not in err, err[-3000:]
            interrupted += 1
            moments.append(round(moment, 2))
            continue
        err = proc.stderr.read()
        assert proc.returncode == 0, err[-3000:]  # it finished before the signal: a whole chain
        assert digest(out) == want, f"after interrupts at {moments}"
        fresh()
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stderr[-3000:]
    assert digest(out) == want, f"after interrupts at {moments}"
    return moments


def test_explore(tmp_path):
    out = tmp_path / "o" / "d.h5"
    out.parent.mkdir()
    cmd = [sys.executable, "-m", "softgpt_cli", "explore", "--tool", "knife", "--shape", "ball", "--episodes", "24",
           "--envs", "2", "-o", str(out), "--quiet", *_sets([*SIM, "explore.learning_starts=4",
                                                               "explore.batch_size=8", "explore.hidden=32"])]
    stress(cmd, out, h5_digest)


def test_make_goals(tmp_path):
    d = tmp_path / "o"
    d.mkdir()
    cmd = [sys.executable, "-m", "softgpt_cli", "make-goals", "--task", "rolling", "--envs", "2", "-o", str(d),
           "--quiet", *_sets([*SIM, "sim.horizon=8", "goals.train=10", "goals.test=4"])]
    stress(cmd, d / "rolling.h5", h5_digest)


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    return finetune_inputs(tmp_path_factory.mktemp("inputs"), FT)


def test_finetune(tmp_path, inputs):
    model, skel, targets = inputs
    out = tmp_path / "o" / "policy.pt"
    out.parent.mkdir()
    cmd = [sys.executable, "-m", "softgpt_cli", "finetune", "--task", "rolling", "--variant", "full", "--model",
           str(model), "--skeleton-model", str(skel), "--episodes", "6", "--envs", "2", "-o", str(out), "--quiet",
           *_sets(FT)]
    stress(cmd, out, lambda p: (log_digest(p.with_name("policy.log.jsonl")), policy_digest(p)),
           env={"SOFTGPT_GOALS": str(targets)})


def test_evaluate(tmp_path, inputs):
    model, skel, targets = inputs
    policy = tmp_path / "policy.pt"
    res = subprocess.run([sys.executable, "-m", "softgpt_cli", "finetune", "--task", "rolling", "--variant", "sac",
                          "--model", str(model), "--skeleton-model", str(skel), "--episodes", "2", "-o", str(policy),
                          "--quiet", *_sets(FT)], env={**os.environ, "SOFTGPT_GOALS": str(targets)},
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-2000:]
    out = tmp_path / "o"
    out.mkdir()
    cmd = [sys.executable, "-m", "softgpt_cli", "evaluate", "--task", "rolling", "--policy", str(policy), "--episodes",
           "6", "--envs", "2", "-o", str(out), "--quiet", *_sets(FT)]
    stress(cmd, out / "rolling.json", lambda p: json_digest(json.loads(p.read_text())["results"]),
           env={"SOFTGPT_GOALS": str(targets)})


def test_run(tmp_path):
    d = tmp_path / "o"
    d.mkdir()
    cmd = [sys.executable, "-m", "softgpt_cli", "run", str(TINY), "-o", str(d), "--quiet", "--set", "run.envs=2",
           "--set", "run.variants=full"]

    def digest(_):
        ev = json.loads(next((d / "results").rglob("*.json")).read_text()) if (d / "results").exists() else {}
        return (h5_digest(d / "data" / "interaction.h5"),
                log_digest(next((d / "finetune").rglob("policy.log.jsonl"))), json_digest(ev.get("results")))
    stress(cmd, d / "report.md", digest)
