"""A thinking update against the code before: milliseconds per ``ThinkingSAC.update`` (``full``,
and ``sac`` for scale) of this tree and of another checkout (``--before``, e.g. a git worktree
of the commit before issue #24), measured in alternating rounds in one run, best of each, one
torch thread. Prints one JSON line.

    git worktree add /tmp/before f904c52
    .venv/bin/python benchmarks/thinking_ratio.py --before /tmp/before [--rounds 3] [--updates 20]

Each round is a fresh process per tree (``PYTHONPATH`` set to it), running that tree's own
``benchmarks/finetune_cost.update_ms`` at the default sizes.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]
PROBE = """
import json, sys, tempfile, torch
from pathlib import Path
sys.path.insert(0, "{tree}/benchmarks")
from finetune_cost import make_models, update_ms
from softgpt_cli.config import load_recipe
torch.set_num_threads(1)
recipe = load_recipe(None, [])
with tempfile.TemporaryDirectory() as tmp:
    model, _ = make_models(Path(tmp), recipe)
    print(json.dumps({{v: update_ms(v, model, recipe, {updates}) for v in ("sac", "full")}}))
"""


def measure(tree: Path, updates: int) -> dict:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    out = subprocess.run([sys.executable, "-c", PROBE.format(tree=tree, updates=updates)], env=env,
                         capture_output=True, text=True, cwd=tree, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", type=Path, required=True)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--updates", type=int, default=20)
    a = ap.parse_args()
    best = {"before": {}, "now": {}}
    load = [os.getloadavg()[0]]
    t0 = time.time()
    for _ in range(a.rounds):
        for name, tree in (("before", a.before.resolve()), ("now", HERE)):
            for v, ms in measure(tree, a.updates).items():
                best[name][v] = min(ms, best[name].get(v, float("inf")))
        load.append(os.getloadavg()[0])
    b, n = best["before"], best["now"]
    print(json.dumps({
        "benchmark": "thinking_ratio", "before": str(a.before), "rounds": a.rounds, "updates": a.updates,
        "torch_threads": 1, "update_ms": {k: {v: round(x, 1) for v, x in d.items()} for k, d in best.items()},
        "full_now_over_before": round(n["full"] / b["full"], 3),
        "full_over_sac_now": round(n["full"] / n["sac"], 2), "full_over_sac_before": round(b["full"] / b["sac"], 2),
        "load_1min": [round(x, 2) for x in load], "cpus": os.cpu_count(), "wall_s": round(time.time() - t0, 1),
    }))


if __name__ == "__main__":
    main()
