"""The ``softgpt`` command: a click group whose commands are the pipeline's stages.

Only click is imported here; each command imports what it needs when it runs,
so ``softgpt --help`` is instant and a bad option fails before anything compiles.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from softgpt_cli import __version__
from softgpt_cli.console import table_console
from softgpt_cli.errors import UserError


class _Group(click.Group):
    """Turns a UserError anywhere below into one line on stderr and exit code 2, and Ctrl-C
    into one line saying how to resume and exit code 130 (128 + SIGINT, as shells do).

    Whatever error follows a Ctrl-C is the Ctrl-C's doing (an extension module interrupted
    while it loads reports "ImportError: initialization failed", a pipe read halfway a broken
    pipe), so once SIGINT has come, any error ends the command as the interrupt it is."""

    def invoke(self, ctx):
        import signal
        import threading

        interrupted = []

        def on_sigint(signum, frame):
            interrupted.append(signum)
            raise KeyboardInterrupt
        main = threading.current_thread() is threading.main_thread()
        previous = signal.signal(signal.SIGINT, on_sigint) if main else None
        try:
            return super().invoke(ctx)
        except KeyboardInterrupt:
            _interrupted(ctx)
        except Exception as e:
            if interrupted:
                _interrupted(ctx)
            if not isinstance(e, UserError):
                raise
            click.echo(f"error: {e}", err=True)
            ctx.exit(2)
        finally:
            if main:
                signal.signal(signal.SIGINT, previous)

    def list_commands(self, ctx):
        """Stages in pipeline order (click sorts by name), then the helpers."""
        order = {name: i for i, name in enumerate(_ORDER)}
        return sorted(self.commands, key=lambda n: (order.get(n, len(order)), n))


def _interrupted(ctx) -> None:
    """The resume hint (with how far the stage got) and exit 130."""
    from softgpt_cli.common import Console
    note = Console.note
    done = f" ({note[0]} of {note[1]} {note[2]} done)" if note else ""
    click.echo(f"\ninterrupted: rerun the same command to resume{done}", err=True)
    ctx.exit(130)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="softgpt")
@click.option("--verbose", is_flag=True, help="Show the libraries' own messages too (Taichi's banner).")
def cli(verbose):
    """SoftGPT: learn goal-oriented dough manipulation with a pre-trained world model.

    Pipeline: explore -> skeletonise -> pretrain -> finetune -> evaluate
    (or all of them: softgpt run RECIPE).
    """
    if verbose:
        import os
        os.environ["SOFTGPT_VERBOSE"] = "1"


# ---------------------------------------------------------------- dataset
@cli.group()
def dataset():
    """Inspect, check, combine and watch SoftGPT data files."""


def _composition_table(comp: dict, kind: str):
    from rich.table import Table
    from softgpt_cli.world import SHAPES, TABLE1, TOOLS

    table = Table(title="contact samples / paper's count, then (episodes; all steps)")
    table.add_column("shape \\ tool")
    for t in TOOLS:
        table.add_column(t, justify="right")
    for s in SHAPES:
        row = [s]
        for t in TOOLS:
            if (t, s) not in TABLE1:
                row.append("-" if (t, s) not in comp else "?")
                continue
            c = comp.get((t, s))
            row.append(f"0 / {TABLE1[(t, s)]}" if c is None else  # two lines: the table fits 100 columns
                       f"{c['contact']} / {TABLE1[(t, s)]}\n({c['episodes']}; {c['steps']})")
        table.add_row(*row)
    return table


def _sim_sizes(recipe: dict) -> dict:
    """Grid, particles, particles per cell and time step of a recorded recipe ({} if it has none)."""
    from softgpt_cli.config import recipe_from_dict

    if "sim" not in recipe:
        return {}
    try:
        sim = recipe_from_dict({"sim": recipe["sim"]}).sim
    except UserError:
        return {}
    return {k: getattr(sim, k) for k in ("preset", "grid", "n_particles", "particles_per_cell", "substep", "substeps")}


@dataset.command("info")
@click.argument("file", type=click.Path(path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of tables.")
def dataset_info(file, as_json):
    """Kind, version, provenance and composition (Table 1 layout) of FILE; metadata only."""
    from softgpt_cli import dataformat as fmt
    from softgpt_cli.world import TABLE1

    left = fmt.unfinished(file)
    if left is not None and not file.exists():
        _unfinished_info(file, left, as_json)
        return
    with fmt.open_dataset(file) as ds:
        attrs = ds.attrs
        comp = ds.composition() if ds.kind in fmt.SCHEMA else {}
        train, valid = ds.split() if ds.kind in fmt.SCHEMA else ([], [])
    info = {
        "file": str(file), "kind": attrs["kind"], "format_version": attrs["format_version"],
        "softgpt_version": attrs.get("softgpt_version"), "git_commit": attrs.get("git_commit"),
        "created_utc": attrs.get("created_utc"), "seed": attrs.get("seed"),
        "recipe_name": json.loads(attrs.get("recipe", "{}")).get("name"),
        "parents": json.loads(attrs.get("parents", "[]")),
        "episodes": sum(c["episodes"] for c in comp.values()),
        "contact_samples": sum(c["contact"] for c in comp.values()),
        "steps": sum(c["steps"] for c in comp.values()),
        "split": {"train": len(train), "valid": len(valid)},
        "cells": [{"tool": a, "shape": b, **c, "paper": TABLE1.get((a, b))} for (a, b), c in sorted(comp.items())],
    }
    for k in ("skeleton_quality", "metrics"):
        if k in attrs:
            info[k] = json.loads(attrs[k])
    info["sim"] = _sim_sizes(json.loads(attrs.get("recipe", "{}")))
    if as_json:
        click.echo(json.dumps(info))
        return
    con = table_console()
    con.print(f"[bold]{file}[/bold]: {info['kind']} file, format {info['format_version']}, "
              f"softgpt {info['softgpt_version']} ({info['git_commit'][:10] or 'no git'}), "
              f"made {info['created_utc']}, recipe {info['recipe_name']!r}, seed {info['seed']}")
    for p in info["parents"]:
        con.print(f"  parent {p['path']} sha256 {p['sha256'][:16]}")
    if info["sim"]:
        z = info["sim"]
        con.print(f"sim: {z['grid']}^3 grid, {z['n_particles']} particles, {z['particles_per_cell']:.1f} particles "
                  f"per occupied cell (fewest over the start shapes), substep {z['substep']:.3g} s x "
                  f"{z['substeps']} per LQT point")
    if info["kind"] in ("interaction", "graph"):
        con.print(_composition_table(comp, info["kind"]))
    con.print(f"{info['episodes']} episodes, {info['steps']} steps, {info['contact_samples']} with "
              f"contact; split {len(train)} train / {len(valid)} valid episodes")
    for k in ("skeleton_quality", "metrics"):
        if k in info:
            con.print(f"{k}: {info[k]}")
    if left is not None and left["parts"]:
        con.print(f"[yellow]unfinished:[/yellow] a rerun that adds to this file stopped with "
                  f"{left['parts']} more finished episodes in {left['folder']}/; rerun it to finish")


def _unfinished_info(file: Path, left: dict, as_json: bool) -> None:
    """``dataset info`` on an output whose run has not finished: what its parts folder holds."""
    from softgpt_cli.world import TABLE1

    comp = left["composition"]
    info = {"file": str(file), "kind": left["kind"], "unfinished": True, "finished_parts": left["parts"],
            "parts_folder": left["folder"], "episodes": left["parts"],
            "contact_samples": sum(c["contact"] for c in comp.values()),
            "steps": sum(c["steps"] for c in comp.values()),
            "cells": [{"tool": a, "shape": b, **c, "paper": TABLE1.get((a, b))} for (a, b), c in sorted(comp.items())]}
    if as_json:
        click.echo(json.dumps(info))
        return
    con = table_console()
    con.print(f"[bold]{file}[/bold] is unfinished ({left['kind']}): {left['parts']} episode(s) finished so far, "
              f"in {left['folder']}/; rerun the command that makes it to resume and finish it")
    if left["kind"] in ("interaction", "graph") and comp:
        con.print(_composition_table(comp, left["kind"]))
    con.print(f"{info['episodes']} episodes, {info['steps']} steps, {info['contact_samples']} with contact so far")


@dataset.command("validate")
@click.argument("file", type=click.Path(path_type=Path))
def dataset_validate(file):
    """Read every dataset of FILE (checksums) and check schema, shapes, dtypes and values."""
    from softgpt_cli import dataformat as fmt

    problems = fmt.validate(file)
    if problems:
        for p in problems:
            click.echo(f"{file}: {p}", err=True)
        click.echo(f"error: {file} is invalid ({len(problems)} problems)", err=True)
        sys.exit(2)
    click.echo(f"{file}: valid")


@dataset.command("merge")
@click.argument("inputs", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("-o", "--output", required=True, type=click.Path(path_type=Path), help="Merged file.")
def dataset_merge(inputs, output):
    """Combine shards (same kind and major version) into one file, renumbering episodes."""
    from softgpt_cli import dataformat as fmt

    if output.exists():
        raise UserError(f"{str(output)!r} exists; choose another output or remove it first")
    fmt.merge(list(inputs), output)
    click.echo(f"merged {len(inputs)} files into {output}")


@dataset.command("show")
@click.argument("file", type=click.Path(path_type=Path))
@click.option("--episode", default="0", show_default=True, metavar="K|TOOL/SHAPE/episode_NNNNNN",
              help="Which episode: its number in the file, or its key.")
@click.option("-o", "--output", required=True, type=click.Path(path_type=Path), help="The video (.mp4, or .gif).")
def dataset_show(file, episode, output):
    """Render one recorded episode of FILE as a video: an interaction file's clouds and tool, or a
    graph file's skeletal spheres over the clouds of the episode it came from."""
    from softgpt_cli.sim.render import show_episode

    click.echo(f"wrote {show_episode(file, episode, output)}")


@cli.command("recipe")
@click.argument("recipe_path", metavar="[RECIPE]", required=False, type=click.Path(dir_okay=False))
@click.option("--set", "sets", multiple=True, metavar="KEY=VALUE",
              help="Override one recipe key (repeatable) [default: none].")
def recipe_cmd(recipe_path, sets):
    """Every recipe key with its value (defaults, then RECIPE, then --set), valid range and meaning."""
    import textwrap
    from softgpt_cli.config import describe, load_recipe

    section = None
    for key, value, valid, doc in describe(load_recipe(recipe_path, sets)):
        sec, _, name = key.rpartition(".")
        if sec != section and sec:
            click.echo(f"[{sec}]")
            section = sec
        shown = json.dumps(list(value) if isinstance(value, tuple) else value)
        click.echo(f"  {name or key} = {shown}" + (f"    valid {valid}" if valid else ""))
        for line in textwrap.wrap(doc, 94):
            click.echo(f"      {line}")


def _register():
    """Add each built stage command (modules import only click at top level)."""
    import importlib
    for module, name in _COMMANDS:
        try:
            cmd = getattr(importlib.import_module(module), name)
        except ModuleNotFoundError as e:
            if e.name == module:
                continue  # stage not built in this checkout
            raise
        cli.add_command(cmd)


_ORDER = ["explore", "skeletonise", "pretrain", "finetune", "evaluate", "plan", "solve", "run", "dataset", "recipe",
          "make-goals", "demos", "export-model", "goal-head"]
_COMMANDS = [
    ("softgpt_cli.explore.command", "explore"),
    ("softgpt_cli.skeleton.command", "skeletonise"),
    ("softgpt_cli.worldmodel.command", "pretrain"),
    ("softgpt_cli.worldmodel.command", "export_model"),
    ("softgpt_cli.worldmodel.command", "goal_head"),
    ("softgpt_cli.finetune.command", "finetune"),
    ("softgpt_cli.evaluate.command", "evaluate"),
    ("softgpt_cli.plan.command", "plan"),
    ("softgpt_cli.solve.command", "solve"),
    ("softgpt_cli.pipeline.command", "run"),
    ("softgpt_cli.sim.command", "make_goals"),
    ("softgpt_cli.demos.command", "demos"),
    ("softgpt_cli.sim.command", "make_targets"),  # the old name, hidden
]
_register()


def main():
    import os
    import signal
    try:
        cli(prog_name="softgpt")
    except SystemExit as e:
        # The command is over: its files are written, its error or its resume hint shown. A Ctrl-C
        # from here on could only kill the interpreter's exit halfway (Python restores the default
        # SIGINT action while it finalises), so it is ignored.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        if e.code == 130:
            # After Ctrl-C, leave at once with 130: an interrupt that landed inside a library's
            # embedded Python call (pybind11 runs those with PyRun_*) makes CPython end a run that
            # handled it by killing itself with SIGINT (exit -2 instead of 130), and the runtimes'
            # exit handlers have nothing left to do (the stage closed its files and workers).
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(130)
        raise
