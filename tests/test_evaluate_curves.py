"""Learning curves from synthetic logs: the plot, the table, the ratio to SAC."""
import json

import numpy as np
import pytest
from click.testing import CliRunner

from softgpt_cli.cli import cli
from softgpt_cli.evaluate import curves as cv


def write_logs(root, task="rolling", episodes=30, seeds=(0, 1, 2)):
    """full learns twice as fast as sac, s and sr in between."""
    speed = {"sac": 0.05, "s": 0.07, "sr": 0.08, "full": 0.1}
    for v, k in speed.items():
        for s in seeds:
            d = root / "finetune" / task / v / f"seed{s}"
            d.mkdir(parents=True)
            rng = np.random.default_rng(s)
            rows = [{"episode": e, "return": 0.0, "iou": 0.0, "norm_inc_iou":
                     float(np.clip(1 - np.exp(-k * (e + 1)) + 0.01 * rng.standard_normal(), 0, 1)),
                     "sdf_loss": 0.0, "density_loss": 0.0, "env_steps": 8 * (e + 1), "imagined_steps": 0,
                     "wall_time": 1.0 * e} for e in range(episodes)]
            (d / "policy.log.jsonl").write_text("\n".join(json.dumps(r) for r in rows) + "\n")


def test_episodes_to_threshold_and_ratio(tmp_path):
    write_logs(tmp_path)
    curves = cv.collect([tmp_path])
    assert len(curves) == 12
    table = cv.episodes_to_threshold(curves, threshold=0.6, window=1)
    row = table["rolling"]
    # 1 - exp(-k e) >= 0.6  <=>  e >= ln(2.5)/k: about 18.3 for sac and 9.2 for full
    assert 17 <= row["sac"]["episodes"] <= 20 and 8 <= row["full"]["episodes"] <= 11
    assert row["full"]["ratio_to_sac"] == pytest.approx(row["full"]["episodes"] / row["sac"]["episodes"])
    assert row["full"]["ratio_to_sac"] < 0.65 and row["sac"]["ratio_to_sac"] == 1.0
    assert row["full"]["seeds"] == 3


def test_unreached_threshold_is_reported(tmp_path):
    write_logs(tmp_path, episodes=5)
    table = cv.episodes_to_threshold(cv.collect([tmp_path]), threshold=0.99)
    assert table["rolling"]["sac"]["episodes"] is None
    assert "not within 5" in cv.table_markdown(table, 0.99)


def test_compare_cli_writes_plot_and_table(tmp_path):
    write_logs(tmp_path / "run")
    out = tmp_path / "out"
    res = CliRunner().invoke(cli, ["evaluate", "--compare", str(tmp_path / "run"), "-o", str(out),
                                   "--threshold", "0.6"])
    assert res.exit_code == 0, res.output
    png = out / "learning_curves.png"
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"
    assert "SoftGPT-full" in (out / "learning_curves.md").read_text()


def test_compare_without_logs_is_a_clear_error(tmp_path):
    res = CliRunner().invoke(cli, ["evaluate", "--compare", str(tmp_path), "-o", str(tmp_path / "o")])
    assert res.exit_code == 2 and "no finetune learning logs" in res.output


def test_warm_up_episodes_before_the_first_update_do_not_count(tmp_path):
    """Episodes acted before any gradient update (random around the program) can score high by luck;
    a curve starts at the first episode after an update, so they cannot cross the threshold."""
    d = tmp_path / "rolling" / "sac" / "seed0"
    d.mkdir(parents=True)
    rows = [{"episode": e, "task": "rolling", "variant": "sac", "seed": 0, "updates": 0 if e < 2 else 8 * e,
             "norm_inc_iou": 1.0 if e < 3 else 0.1} for e in range(30)]
    (d / "policy.log.jsonl").write_text("\n".join(json.dumps(r) for r in rows) + "\n")
    (curve,) = cv.collect([tmp_path])
    # episode index 2 is the first with updates at its end; index 3 (number 4) the first acted after them
    assert curve.episodes[0] == 4 and curve.values.max() == 0.1
    row = cv.episodes_to_threshold([curve], 0.5)["rolling"]["sac"]
    assert row["episodes"] is None and row["auc"] == pytest.approx(0.1)


def test_the_paper_table_checks_each_claim_on_the_measured_tasks(tmp_path):
    from softgpt_cli.pipeline.report import paper_against_here

    write_logs(tmp_path, episodes=100)
    curves = cv.collect([tmp_path])
    score = {"sac": 0.4, "s": 0.45, "sr": 0.5, "full": 0.7}
    results = {("rolling", v, s): {"results": {"policy": {"mean": {"norm_inc_iou": score[v] + 0.01 * s}}}}
               for v in score for s in (0, 1, 2)}
    results[("cutting", "sac", 0)] = results[("rolling", "sac", 0)]  # one variant of cutting: not measured yet
    sums = {("rolling", "full"): {"wm/1step_model_sum": 1.0, "wm/1step_persistence_sum": 2.0, "wm/3step_model_sum": 3.0,
                                  "wm/3step_persistence_sum": 2.0, "think/starts": 4, "think/imagined_sum": 8.0,
                                  "think/real_sum": 4.0}}
    text = paper_against_here(curves, results, ("rolling", "cutting"), 0.6, window=1, sums=sums, H=3)
    faster, higher = text.splitlines()[3], text.splitlines()[4]
    # where a thinking claim fails, full's own measurements of its thinking on that task stand beside it
    assert faster.endswith("| rolling +50%/-50%, return 2.00/1.00 |")
    assert higher.endswith("| - |")  # holds on rolling: nothing to explain
    # full's 1 - exp(-0.1 e) reaches 0.6 at episode 10, SAC's (0.05) at 19, s's and sr's at 14 and 12:
    # not twice as fast as any of them, so the claim does not hold on this task
    assert "rolling 19/14/12/10, x1.12" in faster
    assert "| no (0 of 1 tasks) so far (1 of 2 tasks measured) |" in faster
    assert "rolling 0.71 +- 0.01 vs sr 0.51 +- 0.01 (3 seeds)" in higher
    assert "pending (1 of 2 tasks)" in text.splitlines()[-1]


def test_the_run_report_links_the_videos_that_exist(tmp_path):
    from softgpt_cli.pipeline.report import _videos

    (tmp_path / "results").mkdir()
    made = tmp_path / "results" / "episode_000.mp4"
    made.write_bytes(b"\x00")
    results = {("rolling", "full", 0): {"videos": [str(made), str(tmp_path / "gone.mp4")]},
               ("rolling", "sac", 0): {}}
    text = _videos(results, tmp_path)
    assert "[rolling/full/seed0 episode_000](results/episode_000.mp4)" in text and "gone" not in text
    assert _videos({("rolling", "sac", 0): {}}, tmp_path) == ""


def test_stays_above_from_is_after_the_last_dip(tmp_path):
    d = tmp_path / "rolling" / "sac" / "seed0"
    d.mkdir(parents=True)
    values = [0.1] * 5 + [0.9] * 5 + [0.1] * 5 + [0.9] * 10  # above, dips, then above to the end
    rows = [{"episode": e, "task": "rolling", "variant": "sac", "seed": 0, "norm_inc_iou": v}
            for e, v in enumerate(values)]
    (d / "policy.log.jsonl").write_text("\n".join(json.dumps(r) for r in rows) + "\n")
    row = cv.episodes_to_threshold(cv.collect([tmp_path]), 0.5, window=1)["rolling"]["sac"]
    assert row["episodes"] == 6 and row["stays_from"] == 16
    rows[-1]["norm_inc_iou"] = 0.0  # ends below: it never stays above
    (d / "policy.log.jsonl").write_text("\n".join(json.dumps(r) for r in rows) + "\n")
    assert cv.episodes_to_threshold(cv.collect([tmp_path]), 0.5, window=1)["rolling"]["sac"]["stays_from"] is None


def test_the_demos_verdict_says_when_both_start_above_the_threshold(tmp_path):
    """Issue #37's 'fewer real episodes' target: where full + demos and SAC + demos are both above the
    threshold from their curves' first point, the report says the crossing cannot tell them apart and
    gives the curves' means instead of counting a win."""
    import dataclasses
    from pathlib import Path

    from softgpt_cli.config import load_recipe
    from softgpt_cli.pipeline.report import _demos_study

    recipe = load_recipe(Path(__file__).parent.parent / "recipes" / "demos-study.toml")
    recipe = dataclasses.replace(recipe, run=dataclasses.replace(recipe.run, tasks=("rolling",), demos=(5,),
                                                                 beside=""))
    ep = np.arange(3, 51)
    log = "parts/rolling/{}+5demos/seed0/policy.log.jsonl"  # a curve's part is its log's folder
    curves = [cv.Curve("rolling", "x", 0, ep, np.full(len(ep), level), log.format(v))
              for v, level in (("sac", 0.8), ("full", 0.88))]
    results = {("rolling", f"{v}+5demos", 0): {"results": {"policy": {"mean": {"norm_inc_iou": 0.8}}}}
               for v in ("bc", "sac", "full")}
    text = _demos_study(recipe, curves, results, {})
    line = next(x for x in text.splitlines() if "fewer real episodes" in x)
    assert "on 0 tasks" in line and "from their curves' first point on 1" in line and "rolling x1.10" in line
