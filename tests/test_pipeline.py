"""softgpt run: the whole pipeline on a tiny recipe, killed part-way and rerun; evaluate."""
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from softgpt_cli import dataformat as fmt

TINY = Path(__file__).parent / "data" / "tiny.toml"


def softgpt(*args, **kw):
    return subprocess.run([sys.executable, "-m", "softgpt_cli", *args], capture_output=True, text=True, **kw)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A tiny run, killed with SIGKILL once exploration is done, then rerun to the end."""
    d = tmp_path_factory.mktemp("run")
    proc = subprocess.Popen([sys.executable, "-m", "softgpt_cli", "run", str(TINY), "-o", str(d), "--quiet"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    manifest = d / "run.json"
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:
        if manifest.exists() and "explore" in json.loads(manifest.read_text())["stages"]:
            break
        time.sleep(0.2)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    stages = json.loads(manifest.read_text())["stages"]
    assert "explore" in stages and "finetune/rolling/full/seed0" not in stages
    data_hash = fmt.file_sha256(d / "data" / "interaction.h5")
    res = softgpt("run", str(TINY), "-o", str(d))
    assert res.returncode == 0, res.stderr
    return d, stages, data_hash, res.stderr


def test_rerun_skips_finished_stages_and_completes_the_report(run_dir):
    d, before, data_hash, log = run_dir
    assert "explore: already complete" in log
    assert "training the skeleton model" in log and "epoch 1/" in log  # skeletonise is not silent inside run
    after = json.loads((d / "run.json").read_text())["stages"]
    assert after["explore"] == before["explore"]
    assert fmt.file_sha256(d / "data" / "interaction.h5") == data_hash
    for name in ("skeletonise", "pretrain", "goals/rolling/seed0", "finetune/rolling/sac/seed0",
                 "finetune/rolling/full/seed0",
                 "evaluate/rolling/full/seed0"):
        assert name in after
    report = (d / "report.md").read_text()
    for section in ("Exploration dataset", "Skeleton quality", "World model against persistence",
                    "Learning curves", "Final metrics", "Time per stage", "oracle (reference)",
                    "default (reference)"):
        assert section in report
    assert (d / "figures" / "learning_curves.png").stat().st_size > 5000
    assert list((d / "figures").glob("snapshots_rolling_*.png"))
    # a third run redoes nothing
    res = softgpt("run", str(TINY), "-o", str(d))
    assert res.returncode == 0 and res.stderr.count(": already complete") == len(after)


def test_evaluate_a_tiny_policy(run_dir, tmp_path):
    d = run_dir[0]
    policy = d / "finetune" / "rolling" / "sac" / "seed0" / "policy.pt"
    res = softgpt("evaluate", "--task", "rolling", "--policy", str(policy), "--episodes", "2",
                  "-o", str(tmp_path), "--recipe", str(TINY))
    assert res.returncode == 0, res.stderr
    summary = json.loads((tmp_path / "rolling.json").read_text())
    assert set(summary["results"]) == {"policy", "oracle", "default", "random", "ceiling"}
    assert summary["ceiling_residual"] == summary["residual"]  # the ceiling on the policy's own residual
    for res_ in summary["results"].values():
        assert len(res_["per_episode"]["iou"]) == 2
        assert 0 <= res_["mean"]["norm_inc_iou"] <= 1
    assert summary["results"]["oracle"]["mean"]["norm_inc_iou"] >= 0.9  # each goal's own program reaches it
    assert summary["goals"] == ["test/0", "test/0"]  # the run's own bank, test goals only
    assert min(summary["seeds"]) >= 1_000_000  # disjoint from training seeds
    assert summary["parents"][0]["sha256"] == fmt.file_sha256(policy)
    assert fmt.validate(tmp_path / "rolling.h5") == []
    with fmt.open_dataset(tmp_path / "rolling.h5", "evaluation") as ds:
        assert len(ds.episodes("rolling", "policy")) == 2
    assert (tmp_path / "rolling_snapshots.png").read_bytes()[:4] == b"\x89PNG"


def test_evaluate_wrong_task_and_missing_policy(run_dir, tmp_path):
    policy = run_dir[0] / "finetune" / "rolling" / "sac" / "seed0" / "policy.pt"
    res = softgpt("evaluate", "--task", "cutting", "--policy", str(policy), "-o", str(tmp_path))
    assert res.returncode == 2 and "not 'cutting'" in res.stderr
    res = softgpt("evaluate", "--task", "rolling", "--policy", str(tmp_path / "nope.pt"), "-o", str(tmp_path))
    assert res.returncode == 2 and "does not exist" in res.stderr
    res = softgpt("evaluate", "--task", "baking", "-o", str(tmp_path))
    assert res.returncode == 2 and "unknown task 'baking'" in res.stderr
    res = softgpt("finetune", "--task", "rolling", "--model", str(run_dir[0] / "models" / "softgpt.pt"),
                  "--goals", str(run_dir[0] / "goals" / "rolling" / "seed0.h5"), "--recipe", str(TINY),
                  "--set", "sim.n_particles=400", "-o", str(tmp_path / "p.pt"))
    assert res.returncode == 2 and "other sim settings" in res.stderr and res.stderr.count("\n") == 1


@pytest.mark.parametrize("override, message", [
    ("run.cells=knife", "is not 'tool/shape'"),
    ("run.cells=knife/random", "valid shapes for knife"),
    ("run.tasks=baking", "unknown task 'baking'"),
    ("run.variants=sac,fancy", "fancy"),
    ("run.levers=missing.toml", "run.levers: recipe file 'missing.toml' does not exist"),
    ("finetune.goal_input=reader", "at least 10 (goals.train)"),  # tiny.toml has 2 training goals
])
def test_bad_run_settings_fail_before_anything_is_written(tmp_path, override, message):
    out = tmp_path / "run"
    res = softgpt("run", str(TINY), "-o", str(out), "--set", override)
    assert res.returncode == 2 and message in res.stderr and res.stderr.count("\n") == 1
    assert not out.exists()


def test_parts_are_kept_and_a_fresh_run_folder_runs_only_the_missing_ones(run_dir, tmp_path):
    """The study's way (issue #28): --only runs some parts, each finished part's small results land in
    run.parts, and a later run in another folder (a fresh clone) takes them from there."""
    d = run_dir[0]
    parts = tmp_path / "study" / "parts"
    sets = ["--set", f"run.parts={parts}", "--set", "run.data=false",
            "--set", f"run.world_model={d / 'models' / 'softgpt.pt'}"]
    res = softgpt("run", str(TINY), "-o", str(tmp_path / "a"), *sets, "--only", "rolling/sac")
    assert res.returncode == 0, res.stderr
    sac = parts / "rolling" / "sac" / "seed0"
    assert sorted(p.name for p in sac.iterdir()) == ["evaluation.json", "part.json", "policy.log.jsonl",
                                                     "snapshots.jpg"]
    jpeg = (sac / "snapshots.jpg").read_bytes()
    assert jpeg[:2] == b"\xff\xd8" and len(jpeg) < 100_000  # a committed part stays small
    assert (parts / "rolling" / "references" / "seed0" / "evaluation.json").is_file()
    assert not (parts / "rolling" / "full").exists() and not (tmp_path / "study" / "report.md").exists()
    assert "stage explore" not in res.stderr  # run.data = false: no data stages
    part = json.loads((sac / "part.json").read_text())
    assert part["stage_seconds"]["finetune/rolling/sac/seed0"] > 0 and part["git_commit"] is not None
    res = softgpt("run", str(TINY), "-o", str(tmp_path / "a"), *sets, "--check")  # runs nothing
    assert res.returncode == 0 and "stage " not in res.stderr, res.stderr
    assert "rolling/sac/seed0\tcommitted" in res.stdout and "rolling/full/seed0\tmissing" in res.stdout
    res = softgpt("run", str(TINY), "-o", str(tmp_path / "a"), *sets, "--set", "finetune.think_gate=true", "--check")
    assert res.returncode == 0 and "rolling/sac/seed0\tstale" in res.stdout, res.stderr
    res = softgpt("run", str(TINY), "-o", str(tmp_path / "b"), *sets, "--set", "run.planner=true")
    assert res.returncode == 0, res.stderr
    assert "rolling/sac/seed0: committed part" in res.stderr and "stage finetune/rolling/sac" not in res.stderr
    assert "rolling/references/seed0: committed part" in res.stderr
    assert (parts / "rolling" / "full" / "seed0" / "part.json").is_file()
    report = (tmp_path / "study" / "report.md").read_text()
    assert "SoftGPT-full" in report and "SAC" in report and "oracle (reference)" in report
    # run.planner: the zero-shot planner on the same test goals, one part more, a row beside the references
    planned = json.loads((parts / "rolling" / "planner" / "seed0" / "evaluation.json").read_text())
    assert set(planned["results"]) == {"planner"} and planned["goals"] == study_goals(parts)
    assert "| rolling | planner (reference) | 1 |" in report
    assert "rolling/sac/seed0" in report  # its time, as committed
    (tmp_path / "study" / "report.md").unlink()
    res = softgpt("run", str(TINY), "-o", str(tmp_path / "c"), *sets, "--report")  # from the parts alone
    assert res.returncode == 0 and "stage " not in res.stderr, res.stderr
    assert (tmp_path / "study" / "report.md").read_text().count("SoftGPT-full") >= 2
    res = softgpt("run", str(TINY), "-o", str(tmp_path / "d"), "--report")
    assert res.returncode == 2 and "keeps no parts" in res.stderr and res.stderr.count("\n") == 1
    for bad, message in (((), "keeps no parts"), ((*sets, "--report"), "not both")):  # --check: one line, no folder
        res = softgpt("run", str(TINY), "-o", str(tmp_path / "g"), *bad, "--check")
        assert res.returncode == 2 and message in res.stderr and res.stderr.count("\n") == 1, res.stderr
        assert not (tmp_path / "g").exists()
    # a lever (issue #28 item 5): the same study with one finetune setting changed, in its own parts,
    # which the study's report sets beside its own on the same seeds
    lever, lever_parts = tmp_path / "lever.toml", tmp_path / "lever" / "parts"
    lever.write_text(TINY.read_text().replace('name = "tiny"', 'name = "tiny-gate"')
                     .replace("[finetune]\n", "[finetune]\nthink_gate = true\n")
                     .replace("[run]\n", f'[run]\nparts = "{lever_parts}"\ndata = false\n'
                                         f'world_model = "{d / "models" / "softgpt.pt"}"\n'))
    res = softgpt("run", str(lever), "-o", str(tmp_path / "e"), "--only", "rolling/full")
    assert res.returncode == 0, res.stderr
    res = softgpt("run", str(TINY), "-o", str(tmp_path / "f"), *sets, "--set", f"run.levers={lever}", "--report")
    assert res.returncode == 0, res.stderr
    report = (tmp_path / "study" / "report.md").read_text()
    levers = report[report.index("Levers on the thinking"):]
    assert "finetune.think_gate = true" in levers and str(lever_parts) in levers
    row = next(line for line in levers.splitlines() if line.startswith("| rolling | SoftGPT-full | 0 |"))
    study = json.loads((parts / "rolling" / "full" / "seed0" / "evaluation.json").read_text())
    gated = json.loads((lever_parts / "rolling" / "full" / "seed0" / "evaluation.json").read_text())
    score = [x["results"]["policy"]["mean"]["norm_inc_iou"] for x in (study, gated)]
    assert f"{score[0]:.3f}, {score[1]:.3f}" in row
    assert row.rstrip(" |").split("| ")[-1] != "-"  # the gate's horizons, counted over its episodes


def study_goals(parts: Path) -> list:
    return json.loads((parts / "rolling" / "references" / "seed0" / "evaluation.json").read_text())["goals"]


@pytest.mark.parametrize("only, message", [("baking", "not one of this recipe's run.tasks"),
                                           ("rolling/fancy", "not one of this recipe's parts"),
                                           ("rolling/sac/7", "seed 7 is not one of run.seeds"),
                                           ("rolling//0", "is not TASK[/VARIANT[/SEED]]")])
def test_bad_only_is_one_line(tmp_path, only, message):
    out = tmp_path / "run"
    res = softgpt("run", str(TINY), "-o", str(out), "--only", only)
    assert res.returncode == 2 and message in res.stderr and res.stderr.count("\n") == 1, res.stderr
    assert not out.exists()


def test_the_references_stage_is_made_again_on_another_prior():
    """The references' ceiling and "prior" rows are on the recipe's prior (issue #35), so the stage's key
    changes with the finetune settings that make it, and not with the others (more episodes)."""
    import dataclasses

    from softgpt_cli.config import load_recipe
    from softgpt_cli.pipeline.run import references_settings
    r = load_recipe(TINY)

    def key(**ft):
        return references_settings(dataclasses.replace(r, finetune=dataclasses.replace(r.finetune, **ft)))
    assert key() == key(episodes=r.finetune.episodes + 5)
    assert key() != key(residual=r.finetune.residual / 2) and key() != key(prior="reader", goal_input="reader")
