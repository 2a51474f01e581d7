"""What a user reads: help in pipeline order, defaults in every option's help, hints, table widths."""
import io
import re
from pathlib import Path

import click
import pytest
from click.testing import CliRunner

from softgpt_cli.cli import _composition_table, cli
from softgpt_cli.common import Console, watch_steps
from softgpt_cli.config import load_recipe
from softgpt_cli.world import TABLE1

ROOT = Path(__file__).parent.parent


def _commands(group=cli, path=()):
    for name, cmd in group.commands.items():
        if isinstance(cmd, click.Group):
            yield from _commands(cmd, (*path, name))
        else:
            yield (*path, name), cmd


def test_help_lists_the_stages_in_pipeline_order():
    out = CliRunner().invoke(cli, ["--help"]).output
    listed = [line.split()[0] for line in out.split("Commands:")[1].splitlines() if line.strip()]
    assert listed[:8] == ["explore", "skeletonise", "pretrain", "finetune", "evaluate", "plan", "solve", "run"]


@pytest.mark.parametrize("path, cmd", list(_commands()), ids=lambda x: " ".join(x) if isinstance(x, tuple) else "")
def test_every_option_help_shows_its_default(path, cmd):
    ctx = click.Context(cmd)
    for p in cmd.params:
        if not isinstance(p, click.Option) or (p.is_flag and not p.secondary_opts) or p.name == "help":
            continue  # an on/off flag is off unless given
        text = p.get_help_record(ctx)[1]
        assert "default" in text or "[required]" in text, f"{' '.join(path)} {p.opts[0]}: {text!r}"


def test_evaluate_output_is_a_folder_and_results_are_ignored():
    out = " ".join(CliRunner().invoke(cli, ["evaluate", "--help"]).output.split())
    assert "Output folder" in out and "[default: results]" in out
    assert "/results/" in (ROOT / ".gitignore").read_text().split()  # evaluate's default folder, not docs/results


@pytest.mark.parametrize("task", ["rolling", "cutting"])
def test_missing_policy_hint_names_a_command_that_trains_that_task(tmp_path, task, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = CliRunner().invoke(cli, ["evaluate", "--task", task])
    assert res.exit_code == 2 and res.stderr.count("\n") == 1
    run = re.search(r"`softgpt run (\S+) --set (\S+)`", res.stderr)
    assert run, res.stderr
    assert load_recipe(ROOT / run.group(1), [run.group(2)]).run.tasks == (task,)
    assert f"softgpt finetune --task {task} " in res.stderr


def _width(renderable) -> int:
    buf = io.StringIO()
    from rich.console import Console as RichConsole
    RichConsole(file=buf, width=300).print(renderable)
    return max(len(line) for line in buf.getvalue().splitlines())


def test_tables_fit_100_columns(capsys, monkeypatch):
    comp = {k: {"contact": v, "episodes": 12345, "steps": 1234567} for k, v in TABLE1.items()}
    assert _width(_composition_table(comp, "interaction")) <= 100
    from softgpt_cli.evaluate import run as ev
    res = {"mean": {m: -12.3456 for m in (*ev.METRICS, "return")}, "std": {m: 1.2345 for m in (*ev.METRICS, "return")}}
    monkeypatch.setenv("COLUMNS", "300")
    ev.print_table({"task": "rolling", "episodes": 3, "results": {"policy": res, "scripted": res, "random": res}})
    lines = capsys.readouterr().out.splitlines()
    assert max(len(line) for line in lines) <= 100 and any("-12.346 ± 1.234" in line for line in lines)


def test_progress_shows_eta_and_counts_every_step():
    from rich.progress import TimeRemainingColumn

    assert any(isinstance(c, TimeRemainingColumn) for c in Console.progress().columns)

    class Env:
        def step(self, a):
            return a, 0.0, False, False, {"t": a}

    env, seen = Env(), []
    watch_steps(env, lambda info: seen.append(info["t"]))
    assert [env.step(i)[0] for i in range(3)] == [0, 1, 2] and seen == [0, 1, 2]
