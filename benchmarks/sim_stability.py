#!/usr/bin/env python3
"""No blow-up at full speed: random full-speed actions for every tool at a preset.

For each tool (on its task's start shape) the tool is driven by random actions with
every component at +-1 (its top speed), through the environment's own LQT plans, for
``--steps`` environment steps (LQT points), starting a new settled episode every
``sim.horizon`` actions. After every environment step the dough must be finite and
no particle faster than one cell per substep (what the environment calls a blow-up).
The cpu preset runs in the test suite (tests/test_sim_settled.py); the paper preset
is too slow for CI and runs here:

    python benchmarks/sim_stability.py --preset paper [--steps 1000]

prints one JSON line: per tool, steps run, blow-ups, the fastest particle in cells per substep.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from softgpt_cli.sim.stability import full_speed_run  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--preset", default="cpu")
    ap.add_argument("--steps", type=int, default=1000, help="environment steps per tool")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                    help="sim overrides, e.g. --set cfl_safety=0.9")
    a = ap.parse_args()
    from softgpt_cli import world
    from softgpt_cli.config import load_recipe

    recipe = load_recipe(None, [f"sim.preset={a.preset}"] + [f"sim.{s}" for s in a.sets])
    cfg = recipe.sim
    out = {"preset": a.preset, "grid": cfg.grid, "particles": cfg.n_particles, "substep": cfg.substep,
           "substeps": cfg.substeps, "cfl_safety": cfg.cfl_safety, "steps_per_tool": a.steps, "tools": {}}
    t0 = time.perf_counter()
    for task in world.TASKS.values():
        out["tools"][task.tool] = full_speed_run(task.tool, task.shape, cfg, a.steps)
        print(task.tool, out["tools"][task.tool], file=sys.stderr, flush=True)
    out["seconds"] = round(time.perf_counter() - t0, 1)
    out["load"] = os.getloadavg()
    print(json.dumps(out))


if __name__ == "__main__":
    main()
