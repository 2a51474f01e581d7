"""Wall time of a tiny finetune with --envs 1 and --envs 2, alternating, best of each. One JSON line.

    .venv/bin/python benchmarks/finetune_envs.py [--episodes 4] [--rounds 2] [--variant sac] [--set KEY=VALUE ...]

Both runs use the same seed, so they also check that the logs agree (``same_log``). ``wall_s`` is
the whole ``finetune`` call (worker start and Taichi compile included); ``loop_s`` is the log's
own wall time (collection and replay: what a long run pays per episode). Models are freshly
initialised (benchmarks/finetune_cost.py) and a small rolling goal bank is made first. The load
average is reported before and after: on a shared machine compare the ratio, not the seconds.
"""
from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import torch

from finetune_cost import make_models


def run(B: int, folder: Path, model: Path, skel: Path, recipe, variant: str, episodes: int, k: int) -> dict:
    from softgpt_cli.finetune.run import finetune
    out = folder / f"b{B}_{k}" / "policy.pt"
    t0 = time.perf_counter()
    finetune("rolling", variant, model, skel, out, recipe, 0, "cpu", episodes=episodes, envs=B)
    wall = time.perf_counter() - t0
    rows = [json.loads(line) for line in out.with_name("policy.log.jsonl").read_text().splitlines()]
    return {"wall_s": wall, "loop_s": rows[-1]["wall_time"],
            "log": [{k: v for k, v in r.items() if k != "wall_time"} for r in rows]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=4)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--variant", default="sac")
    ap.add_argument("--set", dest="sets", action="append", default=[])
    a = ap.parse_args()
    from softgpt_cli.common import Console
    from softgpt_cli.config import load_recipe
    from softgpt_cli.sim.banks import make_bank
    from softgpt_cli.sim.config import GoalConfig

    Console.quiet = True
    recipe = load_recipe(None, ["sim.lqt_points=4", *a.sets])
    torch.set_num_threads(max(1, recipe.finetune.threads))
    load_before = os.getloadavg()
    best: dict[int, dict] = {}
    logs: dict[int, list] = {}
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["SOFTGPT_GOALS"] = tmp
        make_bank(Path(tmp) / "rolling.h5", "rolling", replace(recipe, goals=GoalConfig(4, 1)), picture=False,
                  envs=2)
        model, skel = make_models(Path(tmp), recipe)
        for k in range(a.rounds):
            for B in (1, 2) if k % 2 == 0 else (2, 1):
                r = run(B, Path(tmp), model, skel, recipe, a.variant, a.episodes, k)
                logs[B] = r.pop("log")
                if B not in best or r["wall_s"] < best[B]["wall_s"]:
                    best[B] = r
    print(json.dumps({
        "benchmark": "finetune_envs", "variant": a.variant, "episodes": a.episodes,
        "round_episodes": recipe.finetune.round_episodes, "rounds": a.rounds,
        "sizes": {"n_particles": recipe.sim.n_particles, "grid": recipe.sim.grid, "horizon": recipe.sim.horizon,
                  "lqt_points": recipe.sim.lqt_points, "surface_points": recipe.sim.surface_points},
        "envs_1": {k: round(v, 2) for k, v in best[1].items()},
        "envs_2": {k: round(v, 2) for k, v in best[2].items()},
        "speedup_wall": round(best[1]["wall_s"] / best[2]["wall_s"], 2),
        "speedup_loop": round(best[1]["loop_s"] / best[2]["loop_s"], 2),
        "same_log": logs[1] == logs[2],
        "cpus": os.cpu_count(), "load_before": [round(x, 2) for x in load_before],
        "load_after": [round(x, 2) for x in os.getloadavg()],
    }))


if __name__ == "__main__":
    main()
