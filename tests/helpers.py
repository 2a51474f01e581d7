"""Small builders shared by the tests: tiny synthetic data files."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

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


def finetune_inputs(d, sets) -> tuple:
    """(softgpt.pt, skel.pt, targets folder) at tiny sizes in folder ``d``, for the recipe ``sets``:
    untrained models (the loop does not care) and a rolling bank of synthetic goals."""
    import torch
    from softgpt_cli import dataformat as fmt
    from softgpt_cli.config import load_recipe
    from softgpt_cli.sim.goals import sim_settings
    from softgpt_cli.sim.shapes import make_shape
    from softgpt_cli.skeleton.config import SkeletonConfig
    from softgpt_cli.skeleton.train import SkeletonTrainer, build_model, checkpoint_dict
    from softgpt_cli.checkpoint import save_checkpoint
    from softgpt_cli.worldmodel.model import SoftGPT, SoftGPTConfig, model_record

    torch.manual_seed(0)
    save_checkpoint(d / "softgpt.pt", {**model_record(SoftGPT(SoftGPTConfig(hidden=16, layers=2, heads=2, window=4))),
                                       "dataset_hashes": []})
    cfg = SkeletonConfig()
    save_checkpoint(d / "skel.pt", checkpoint_dict(SkeletonTrainer(build_model(128, cfg, 0), cfg), 0, {}, []))
    targets = d / "targets"
    recipe = load_recipe(None, sets)
    goals = []
    for i, split in enumerate(("train", "train", "test")):  # synthetic goals: a ball to a flattened block
        start = make_shape("ball", 300, np.random.default_rng(i), True, floor_y=0.03)
        cake = make_shape("cuboid", 300, np.random.default_rng(i), False, floor_y=0.03)
        cake[:, 1] *= 0.5
        goals.append({"split": split, "index": i if split == "train" else 0, "seed": i, "params": {},
                      "initial_particles": start, "initial_pose": [0.5, 0.35, 0.5, 1, 0, 0, 0], "particles": cake})
    settings = {"task": "rolling", "sim": sim_settings("rolling", recipe.sim)}
    fmt.write_bank(targets / "rolling.h5", "rolling", settings, goals, recipe.to_json(), 0, complete=True)
    return d / "softgpt.pt", d / "skel.pt", targets


FINETUNE_TINY = (
        "sim.n_particles=300", "sim.horizon=3", "sim.lqt_points=2", "sim.surface_points=128",
        "finetune.hidden=32", "finetune.batch_size=16", "finetune.learning_starts=3", "finetune.update_every=3",
        "finetune.updates_per_interval=2", "finetune.softgpt_every=3", "finetune.softgpt_updates=2",
        "finetune.think_horizon=2", "finetune.residual=0",  # the default program does not fit 3 steps
        "finetune.goal_input=embedding", "finetune.prior=default")  # synthetic goals have no program to read
"""A finetune recipe of seconds per run (tests/conftest.py's finetune_models are made for it)."""


def read_log(path) -> list[dict]:
    """The rows of a finetune learning log."""
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]


def write_graphs(path, parents, cells, episodes: int = 4, T: int = 8, attrs: dict | None = None):
    """A finished graph file of synthetic episodes (worldmodel/synthetic.py) with ``parents`` recorded,
    as skeletonise writes one (its skeleton model among them); ``attrs`` added at the root."""
    from softgpt_cli.worldmodel.synthetic import episode
    w = fmt.DatasetWriter(path, "graph", "{}", 0, fmt.parent_record(parents), {"synthetic": 1})
    for k, v in (attrs or {}).items():
        w.attrs[k] = v
    for c, (tool, shape) in enumerate(cells):
        for e in range(episodes):
            w.write_episode(tool, shape, episode(tool, shape, T=T, K=30, seed=100 * c + e), {"seed": e})
    w.finalize()
    return path


def run_cli(*args):
    """``softgpt ARGS`` in process (click's runner), exceptions not caught: a bug stays a traceback."""
    from click.testing import CliRunner
    from softgpt_cli.cli import cli
    return CliRunner().invoke(cli, [*map(str, args)], catch_exceptions=False)


def set_options(sets) -> list[str]:
    """``--set K=V`` options for each recipe override in ``sets``."""
    return [a for s in sets for a in ("--set", s)]


def one_error(res, folder: Path, match: str) -> None:
    """A refused command: exit code 2, one line "error: ..." naming ``match``, nothing left in ``folder``."""
    assert res.exit_code == 2, res.output
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and match in lines[0], res.output
    assert not folder.exists() or not list(folder.iterdir())
