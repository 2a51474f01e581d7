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
