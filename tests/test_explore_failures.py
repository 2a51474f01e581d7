"""How explore fails, stops and resumes: blow-ups, Ctrl-C, unfinished outputs, helper folders."""
import json
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from click.testing import CliRunner

from softgpt_cli import dataformat as fmt
from softgpt_cli.cli import cli
from softgpt_cli.config import Recipe, load_recipe
from softgpt_cli.errors import UserError
from tests.helpers import interaction_episode

TINY = ["--set", "sim.n_particles=300", "--set", "sim.horizon=2", "--set", "sim.lqt_points=2",
        "--set", "sim.surface_points=64", "--set", "explore.learning_starts=1", "--set", "explore.batch_size=4",
        "--set", "explore.hidden=32"]


def test_episodes_that_keep_blowing_up_stop_with_exit_2_and_leave_nothing(tmp_path, monkeypatch):
    out = tmp_path / "z.h5"
    args = ["explore", "--tool", "knife", "--shape", "ball", "--episodes", "1", "-o", str(out), *TINY,
            "--set", "sim.lqt_points=1", "--quiet", "--envs", "1"]  # in this process: the patch below reaches it
    # A substep above the CFL limit is refused when the recipe loads, before anything runs.
    res = CliRunner().invoke(cli, [*args, "--set", "sim.dt=1e-2"])
    assert res.exit_code == 2 and "sim.dt=0.01 is out of range" in res.stderr, res.output
    assert not list(tmp_path.iterdir())
    # Legal settings that still blow up (forced here) stop after 3 tries.
    from softgpt_cli.sim.engine import MPMSimulator

    monkeypatch.setattr(MPMSimulator, "velocities", lambda self: np.full((self.n, 3), np.nan, np.float32))
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 2, res.output
    err = [line for line in res.stderr.splitlines() if line.startswith("error: ")]
    assert len(err) == 1 and "blew up at the first step of 3 episodes in a row" in err[0]
    assert "lower sim.cfl_safety (now 0.9" in err[0]
    assert not list(tmp_path.iterdir())  # no manifest, lock or agents folder to block the corrected command


def _writer(path, recipe, **kw):
    return fmt.DatasetWriter(path, "interaction", recipe.to_json(), 0, [],
                             {"stage": "explore", "recipe": recipe.section_hash("sim", "explore")}, **kw)


def test_other_settings_refusal_names_each_key_with_both_values(tmp_path):
    out = tmp_path / "d.h5"
    w = _writer(out, load_recipe(None, ["sim.n_particles=300"]))
    w.write_episode("knife", "ball", interaction_episode("knife", T=2), {"seed": 0})
    w.close()  # killed before finalising: the part stays
    with pytest.raises(UserError) as e:
        _writer(out, load_recipe(None, ["sim.n_particles=301", "sim.horizon=3"]))
    msg = str(e.value)
    assert "sim.n_particles: 300 in the file, 301 now" in msg and "sim.horizon: 8 in the file, 3 now" in msg
    assert "--overwrite" in msg and "\n" not in msg
    w = _writer(out, load_recipe(None, ["sim.n_particles=300"]))  # the same settings resume
    assert len(w.episodes()) == 1 and not w.fresh
    w.finalize()
    with pytest.raises(UserError, match="sim.n_particles: 300 in the file, 301 now"):
        _writer(out, load_recipe(None, ["sim.n_particles=301"]))


def test_a_run_that_writes_nothing_leaves_nothing_that_blocks_the_next(tmp_path):
    out = tmp_path / "d.h5"
    w = _writer(out, Recipe())
    assert w.fresh
    w.close()  # e.g. failed before its first episode
    assert not list(tmp_path.iterdir())
    w = _writer(out, load_recipe(None, ["sim.n_particles=301"]))  # other settings: not refused
    w.close()


def test_ctrl_c_then_info_then_resume_then_already_complete(tmp_path):
    out = tmp_path / "d.h5"
    N = 12  # enough tiny episodes that the run is still going when the signal lands
    args = ["explore", "--tool", "knife", "--shape", "ball", "--episodes", str(N), "-o", str(out), *TINY]
    # Ctrl-C as in a terminal even where the tests run in the background: a job started with & by a
    # non-interactive shell ignores SIGINT, and the child would inherit that and never see the signal
    proc = subprocess.Popen([sys.executable, "-m", "softgpt_cli", *args, "--quiet"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    parts = tmp_path / "d.h5.parts"
    deadline = time.time() + 240
    while time.time() < deadline and not list(parts.glob("*.h5")):
        time.sleep(0.05)
    time.sleep(0.3)  # let the stage count the episode it just wrote
    proc.send_signal(signal.SIGINT)
    err = proc.communicate()[1]
    assert proc.returncode == 130, err
    m = re.search(rf"interrupted: rerun the same command to resume \((\d+) of {N} episodes done\)",
                  err.splitlines()[-1])
    assert m, err
    n = len(list(parts.glob("*.h5")))  # what is on disk is what a resume continues from
    # a part and the count in the message change together (Console.keep_together)
    assert 1 <= n < N and int(m.group(1)) == n and not out.exists()

    info = CliRunner().invoke(cli, ["dataset", "info", str(out), "--json"])
    assert info.exit_code == 0 and json.loads(info.output)["unfinished"] is True
    assert json.loads(info.output)["finished_parts"] == n
    text = CliRunner().invoke(cli, ["dataset", "info", str(out)])
    assert text.exit_code == 0
    assert f"unfinished (interaction): {n} episode(s) finished so far" in " ".join(text.output.split())

    res = subprocess.run([sys.executable, "-m", "softgpt_cli", *args, "--keep-agents"], capture_output=True,
                         text=True)
    assert res.returncode == 0, res.stderr
    assert f"at {n} of {N} episodes" in " ".join(res.stderr.split()) and "resuming" in res.stderr
    assert (tmp_path / "d.h5.agents").is_dir() and not parts.exists()
    res = subprocess.run([sys.executable, "-m", "softgpt_cli", *args], capture_output=True, text=True)
    assert res.returncode == 0 and f"already complete ({N} of {N} episodes)" in " ".join(res.stderr.split())
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.h5"]  # helper folders removed after success


def test_a_failed_device_start_leaves_no_files(tmp_path):
    pytest.importorskip("taichi")
    import shutil
    if shutil.which("nvidia-smi"):
        pytest.skip("this machine may have CUDA")
    res = subprocess.run([sys.executable, "-m", "softgpt_cli", "explore", "--tool", "knife", "--shape", "ball",
                          "--device", "cuda", "-o", str(tmp_path / "c.h5")], capture_output=True, text=True)
    assert res.returncode == 2 and "CUDA is not available" in res.stderr
    assert not list(tmp_path.iterdir())
