"""explore --ray: the shards of --shard I/N as tasks on a local Ray instance with two workers."""
import subprocess
import sys

import numpy as np
import pytest

from softgpt_cli import dataformat as fmt

pytest.importorskip("ray")

TINY = ["--set", "sim.n_particles=300", "--set", "sim.horizon=2", "--set", "sim.lqt_points=2",
        "--set", "sim.surface_points=64", "--set", "sim.deterministic=true", "--set", "explore.learning_starts=1",
        "--set", "explore.batch_size=4", "--set", "explore.hidden=32", "--quiet"]
CELL = ["--tool", "knife", "--shape", "ball", "--episodes", "2"]


def softgpt(*args):
    return subprocess.run([sys.executable, "-m", "softgpt_cli", *args], capture_output=True, text=True)


def episodes(path):
    with fmt.open_dataset(path, "interaction") as ds:
        return [(ds.episode_attrs(r)["seed"], ds.read(r)) for r in ds.episodes("knife", "ball")]


def test_ray_shards_equal_plain_shards_merged_and_resume(tmp_path):
    out = tmp_path / "ray.h5"
    proc = softgpt("explore", *CELL, "--ray", "local", "--shards", "2", "-o", str(out), *TINY)
    assert proc.returncode == 0, proc.stderr
    assert fmt.validate(out) == []
    # the same seeds as two plain processes with --shard 0/2 and 1/2, merged
    plain = []
    for i in range(2):
        plain.append(tmp_path / f"plain{i}.h5")
        assert softgpt("explore", *CELL, "--shard", f"{i}/2", "-o", str(plain[-1]), *TINY).returncode == 0
    assert softgpt("dataset", "merge", *map(str, plain), "-o", str(tmp_path / "plain.h5")).returncode == 0
    got, want = episodes(out), episodes(tmp_path / "plain.h5")
    assert [s for s, _ in got] == [s for s, _ in want] and len(got) == 4
    for (_, a), (_, b) in zip(got, want):
        for k in ("points", "tool_pose", "action"):
            np.testing.assert_array_equal(a[k], b[k])
    # a rerun finds both shards complete and rebuilds the same episodes: nothing duplicated
    shard0 = out.with_name("ray.h5.shards") / "shard0-of-2.h5"
    before = fmt.file_sha256(shard0)
    assert softgpt("explore", *CELL, "--ray", "local", "--shards", "2", "-o", str(out), *TINY).returncode == 0
    assert fmt.file_sha256(shard0) == before and len(episodes(out)) == 4


@pytest.mark.parametrize("args, message", [
    (["--shards", "2"], "--shards goes with --ray"),
    (["--ray", "local", "--shard", "1/2"], "not --shard"),
    (["--ray", "local", "--shards", "0"], "--shards must be between 1 and 100"),
])
def test_ray_option_errors(tmp_path, args, message):
    proc = softgpt("explore", *CELL, *args, "-o", str(tmp_path / "x.h5"), *TINY)
    assert proc.returncode == 2 and message in proc.stderr, proc.stderr
    assert not (tmp_path / "x.h5").exists()
