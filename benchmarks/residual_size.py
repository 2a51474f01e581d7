"""How far a residual policy has left its prior: its mean action on the real states it trained on.

A policy on a prior (finetune.residual > 0) acts clip(prior + s a); its actor starts at a = 0 (the prior
itself, finetune.residual_init = "zero"), and finetune.prior_weight pulls it back there. This reads the
deterministic action tanh(mean) of a finished policy on every observation in its own replay buffer (the
real steps of its training episodes) and prints one JSON line per policy: the mean |a| over states and
action dimensions, and the share of them beyond 0.5 (half the residual's reach).

    .venv/bin/python benchmarks/residual_size.py runs/lc/rolling/seed0/policy.pt [...] [--out FILE.jsonl]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from jsonl import emit, stamp  # noqa: E402


def residual_size(path: Path) -> dict:
    import numpy as np
    import torch

    from softgpt_cli.finetune.policy import Policy, read_checkpoint
    ck = read_checkpoint(path)  # read once: the policy and its buffer
    buf = ck["agent"]["buffer"]
    obs = torch.as_tensor(np.asarray(buf["obs"])[: int(buf["size"])], dtype=torch.float32)
    policy = Policy(ck)
    with torch.no_grad():
        mean = policy.actor.sample(obs)[2].abs()
    ft = ck["recipe"]["finetune"]
    return {"benchmark": "residual_size", "policy": str(path), "task": ck["task"], "variant": ck["variant"],
            "seed": ck["seed"], "episodes": ck["episodes_done"], "residual": ft.get("residual"),
            "prior": ft.get("prior"), "prior_weight": ft.get("prior_weight"), "states": int(len(obs)),
            "mean_abs_action": round(float(mean.mean()), 4),
            "share_over_half": round(float((mean > 0.5).float().mean()), 4)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("policies", nargs="+", type=Path)
    ap.add_argument("--out", type=Path)
    a = ap.parse_args()
    for p in a.policies:
        emit(residual_size(p) | stamp(), a.out)


if __name__ == "__main__":
    main()
