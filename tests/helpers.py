"""Small builders shared by the tests: tiny synthetic data files."""
from __future__ import annotations

import json

import numpy as np
import pytest

from softgpt_cli import dataformat as fmt
from softgpt_cli.world import TOOLS


def interaction_episode(tool: str, T: int = 4, P: int = 64, seed: int = 0, particles: bool = False) -> dict:
    rng = np.random.default_rng(seed)
    t = TOOLS[tool]
    d = {
        "points": rng.random((T + 1, P, 3), dtype=np.float32),
        "tool_pose": rng.random((T + 1, t.pose_dim), dtype=np.float32),
        "action": rng.uniform(-1, 1, (T, t.action_dim)).astype(np.float32),
        "reward": rng.standard_normal(T).astype(np.float32),
        "contact": rng.random(T) < 0.5,
    }
    if particles:
        d["particles"] = rng.random((T + 1, 100, 3), dtype=np.float32)
    return d


def write_interaction(path, cells=(("knife", "ball"),), episodes: int = 2, T: int = 4, seed: int = 0,
                      settings: dict | None = None) -> dict:
    """Write a finished interaction file; returns {(tool, shape, name): data}."""
    w = fmt.DatasetWriter(path, "interaction", json.dumps({"name": "test"}), seed, [],
                          settings or {"test": 1})
    written = {}
    for tool, shape in cells:
        for e in range(episodes):
            data = interaction_episode(tool, T=T, seed=seed * 1000 + e)
            ref = w.write_episode(tool, shape, data, {"seed": e})
            written[(tool, shape, ref.name)] = data
    w.finalize()
    return written


@pytest.fixture
def one_torch_thread():
    """As finetune runs (finetune.torch_threads): small networks, and no oversubscribed cores."""
    import torch
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
