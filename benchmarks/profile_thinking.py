"""Where a thinking update spends its time: wall time per part of ``ThinkingSAC.update`` for the
``full`` variant at the default sizes (SoftGPT 12 layers x hidden 32, think_horizon 3, batch 64),
one torch thread, on a full random buffer (finetune_cost.update_ms's). Prints one JSON line.

    .venv/bin/python benchmarks/profile_thinking.py [--updates 30] [--set KEY=VALUE ...]

Parts (each timed by wrapping the agent's method, so nested parts are inside their callers):
history (real_history: the world-model memory of the real steps, twice per update),
think (the H-step rollouts: world-model and policy calls), q_target (the critics' target,
with its thinking), actor_objective (the actor's, with its thinking), critic_step and
actor_step (their backward passes and optimiser steps; actor_step's includes the backward
through the rollouts), and inside those the world model's encode_scene (scene graph layer),
transformer (GPT-2 over the graph tokens) and step (the head), and the actor's sample. The
rest of update is sampling, soft updates and Python.
"""
from __future__ import annotations

import argparse
import collections
import json
import os
import tempfile
import time
from pathlib import Path

import torch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--updates", type=int, default=30)
    ap.add_argument("--variant", default="full")
    ap.add_argument("--set", dest="sets", action="append", default=[])
    a = ap.parse_args()
    import sys
    sys.path.insert(0, str(Path(__file__).parent))
    from finetune_cost import make_models

    from softgpt_cli.config import load_recipe
    from softgpt_cli.finetune import agent as agent_mod

    torch.set_num_threads(1)
    recipe = load_recipe(None, a.sets)
    spent = collections.defaultdict(float)
    calls = collections.Counter()

    def timed(cls, name):
        fn = getattr(cls, name)

        def wrapper(self, *args, **kw):
            t0 = time.perf_counter()
            try:
                return fn(self, *args, **kw)
            finally:
                spent[name] += time.perf_counter() - t0
                calls[name] += 1
        setattr(cls, name, wrapper)

    for name in ("update", "real_history", "think", "q_target", "actor_objective", "critic_step", "actor_step",
                 "reward_step"):
        owner = agent_mod.ThinkingSAC if name in vars(agent_mod.ThinkingSAC) else agent_mod.SAC
        timed(owner, name)
    from softgpt_cli.rl.sac import Actor
    from softgpt_cli.worldmodel.model import SoftGPT
    for name in ("encode_scene", "transformer", "transformer_cached", "step"):  # inside think and real_history
        timed(SoftGPT, name)
    timed(Actor, "sample")
    with tempfile.TemporaryDirectory() as tmp:
        model, _ = make_models(Path(tmp), recipe)
        import finetune_cost
        finetune_cost.update_ms(a.variant, model, recipe, 2)  # warm-up (and the same buffer as finetune_cost)
        spent.clear(), calls.clear()
        t0 = time.perf_counter()
        ms = finetune_cost.update_ms(a.variant, model, recipe, a.updates)
        wall = time.perf_counter() - t0
    n = calls["update"]
    print(json.dumps({
        "benchmark": "profile_thinking", "variant": a.variant, "torch_threads": 1,
        "load_1min": round(os.getloadavg()[0], 2), "updates": n, "update_ms": round(ms, 1),
        "ms_per_update": {k: round(1000 * v / n, 1) for k, v in sorted(spent.items(), key=lambda kv: -kv[1])},
        "calls_per_update": {k: round(c / n, 2) for k, c in calls.items()},
        "wall_s": round(wall, 1),
    }))


if __name__ == "__main__":
    main()
