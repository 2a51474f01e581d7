"""What thinking costs: milliseconds per agent update for ``sac`` and ``full``, and real
env steps per second while finetuning, at the default sizes. Prints one JSON line.

    .venv/bin/python benchmarks/finetune_cost.py [--updates 20] [--episodes 4] [--set KEY=VALUE ...]

Models are freshly initialised at their default sizes (SoftGPT hidden 32, 12 layers,
4 heads; Point2Skeleton for sim.surface_points points): cost does not depend on
the weights. A small rolling goal bank is made in a temporary folder. The env-rate runs use
``finetune.run.finetune`` itself (sac and full);
its first episode includes Taichi's kernel compilation, so the rate is given with
and without it.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch


def make_models(folder: Path, recipe) -> tuple[Path, Path]:
    """Default-size SoftGPT and skeleton checkpoints, saved by their own modules."""
    from softgpt_cli.skeleton.train import SkeletonTrainer, build_model, checkpoint_dict
    from softgpt_cli.checkpoint import save_checkpoint
    from softgpt_cli.worldmodel.model import SoftGPT, SoftGPTConfig, model_record

    torch.manual_seed(0)
    model = SoftGPT(dataclasses.replace(recipe.pretrain.model, n_object_nodes=recipe.skeleton.n_skeleton))
    save_checkpoint(folder / "softgpt.pt", {**model_record(model), "dataset_hashes": []})
    trainer = SkeletonTrainer(build_model(recipe.sim.surface_points, recipe.skeleton, 0), recipe.skeleton)
    save_checkpoint(folder / "skel.pt", checkpoint_dict(trainer, 0, {}, []))
    return folder / "softgpt.pt", folder / "skel.pt"


def update_ms(variant: str, model_path: Path, recipe, n: int) -> float:
    """Mean wall time of one ThinkingSAC.update on a full random buffer."""
    from softgpt_cli.finetune.agent import ThinkingSAC, obs_dim_of
    from softgpt_cli.finetune.latent import SoftGPTDynamics, world_model_for
    from softgpt_cli.finetune.variants import VARIANTS
    from softgpt_cli.world import make_tool
    from softgpt_cli.worldmodel.model import load_softgpt

    ft = recipe.finetune
    encoder, _ = load_softgpt(model_path)
    tm = make_tool("rolling-pin", 0.0)
    dyn = SoftGPTDynamics(world_model_for(VARIANTS[variant], encoder, 0), "rolling-pin",
                          tm.pose_fn(tm.action_scale(recipe.sim.move_scale, recipe.sim.rotate_scale,
                                                     recipe.sim.gap_scale)))
    F, K = encoder.latent_dim, encoder.config.n_object_nodes
    from softgpt_cli.finetune.prior import ActionPrior
    # as finetune builds it: the recipe's policy input (pooled by default) and the residual prior
    agent = ThinkingSAC(F, 7, 3, K, variant, ft.hidden, ft.lr, ft.gamma, ft.tau, 4096, ft.think_horizon, ft.lam,
                        dyn if VARIANTS[variant].thinking else None, horizon=recipe.sim.horizon,
                        pooled=ft.policy_input == "pooled", prior=ActionPrior("rolling", recipe.sim, ft.residual))
    rng = np.random.default_rng(0)
    O = obs_dim_of(F, 7)
    for i in range(1024):
        agent.buffer.add(rng.normal(size=O), rng.uniform(-1, 1, 3), rng.normal(), rng.normal(size=O),
                         0.0, rng.integers(0, K, K), rng.integers(0, K, K), step=i % recipe.sim.horizon)
    agent.update(ft.batch_size)  # warm-up
    t0 = time.perf_counter()
    for _ in range(n):
        agent.update(ft.batch_size)
    return 1000 * (time.perf_counter() - t0) / n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--updates", type=int, default=20)
    ap.add_argument("--episodes", type=int, default=4)
    ap.add_argument("--set", dest="sets", action="append", default=[])
    a = ap.parse_args()
    from dataclasses import replace
    from softgpt_cli.common import Console
    from softgpt_cli.config import load_recipe
    from softgpt_cli.sim.config import GoalConfig

    Console.quiet = True
    recipe = load_recipe(None, a.sets)
    if recipe.finetune.threads > 0:
        torch.set_num_threads(recipe.finetune.threads)
    with tempfile.TemporaryDirectory() as tmp:
        from softgpt_cli.sim.banks import make_bank
        os.environ["SOFTGPT_GOALS"] = tmp  # a small goal bank at these settings, for this run only
        make_bank(Path(tmp) / "rolling.h5", "rolling", replace(recipe, goals=GoalConfig(2, 1)), picture=False)
        model, skel = make_models(Path(tmp), recipe)
        ms = {v: update_ms(v, model, recipe, a.updates) for v in ("sac", "full")}
        rates = {v: env_rate(v, model, skel, Path(tmp) / v / "policy.pt", recipe, a.episodes) for v in ("sac", "full")}
    print(json.dumps({
        "benchmark": "finetune_cost", "torch_threads": torch.get_num_threads(),
        "sizes": {"n_particles": recipe.sim.n_particles, "lqt_points": recipe.sim.lqt_points,
                  "horizon": recipe.sim.horizon, "surface_points": recipe.sim.surface_points,
                  "softgpt_layers": recipe.pretrain.model.layers, "softgpt_hidden": recipe.pretrain.model.hidden,
                  "agent_hidden": recipe.finetune.hidden, "batch_size": recipe.finetune.batch_size,
                  "think_horizon": recipe.finetune.think_horizon, "update_every": recipe.finetune.update_every,
                  "updates_per_interval": recipe.finetune.updates_per_interval},
        "update_ms": {k: round(v, 2) for k, v in ms.items()},
        "thinking_cost_ratio": round(ms["full"] / ms["sac"], 2),
        "finetune": rates,
    }))


def env_rate(variant: str, model: Path, skel: Path, out: Path, recipe, episodes: int) -> dict:
    """Real env steps per second of a short finetune run (all of it, and after episode 0)."""
    from softgpt_cli.finetune.run import finetune
    finetune("rolling", variant, model, skel, out, recipe, 0, "cpu", episodes=episodes, overwrite=True)
    rows = [json.loads(line) for line in out.with_name("policy.log.jsonl").read_text().splitlines()]
    steps, later = rows[-1]["env_steps"], rows[-1]["wall_time"] - rows[0]["wall_time"]
    return {"episodes": len(rows), "env_steps": steps, "imagined_steps": rows[-1]["imagined_steps"],
            "updates": rows[-1]["updates"], "wall_s": round(rows[-1]["wall_time"], 2),
            "env_steps_per_s": round(steps / rows[-1]["wall_time"], 3),
            "env_steps_per_s_after_first_episode":
                round((steps - rows[0]["env_steps"]) / later, 3) if later > 0 else None}


if __name__ == "__main__":
    main()
