"""Which recipe fields the settings hashes cover (``Recipe.section_hash``): a dependency-free home,
so that the dataset module can explain a hash without importing the recipe and its stages."""
from __future__ import annotations

ADDED_FIELDS: dict[str, object] = {"finetune.think_dropout": True, "evaluate.videos": 0,
                                     "finetune.think_gate": False, "run.levers": (),
                                     "finetune.goal_input": "embedding", "finetune.goal_cells": 8,
                                     "finetune.reader_input": "moments", "finetune.relabel": 0.0,
                                     "finetune.prior": "default", "finetune.residual_init": "random",
                                     "pretrain.augment": "none", "finetune.demos": "", "finetune.bc_steps": 1000,
                                     "finetune.demo_ratio": 0.5, "finetune.demo_decay": 0.97, "run.demos": (),
                                     "run.beside": "", "finetune.prior_weight": 0.0,
                                     "finetune.critic_dropout": 0.0, "finetune.action_input": "embedding",
                                     **{f"plan.{k}": v for k, v in (
                                         ("samples", 64), ("iterations", 4), ("horizon", 8), ("elites", 8),
                                         ("temperature", 0.5), ("noise", 0.3), ("min_noise", 0.05),
                                         ("radius_weight", 1.0), ("seed_margin", 0.0), ("distance", "skeleton"),
                                         ("terms_weight", 0.5), ("margin", "fixed"))},
                                     "goals.source": "program", "goals.noise": 0.3, "goals.noise_share": 1.0,
                                     "evaluate.solver": False, "run.planner": False,
                                     **{f"solve.{k}": v for k, v in (
                                         ("method", "cem"), ("init", "default"), ("iterations", 4), ("lr", 0.1),
                                         ("backtrack", True),
                                         ("density_weight", 10.0), ("sdf_weight", 10.0), ("contact_weight", 1.0),
                                         ("samples", 32), ("elites", 8), ("noise", 0.3), ("min_noise", 0.05),
                                         ("default_noise", 0.3), ("spread", "fixed"), ("polish", 0), ("keep", 0))},
                                     **{f"head.{k}": v for k, v in (
                                         ("episodes", 160), ("noises", (0.0, 0.3, 0.6, 1.0)), ("cells", 8),
                                         ("hidden", 256), ("steps", 4000), ("lr", 1e-3), ("batch_size", 256),
                                         ("moments_weight", 1.0))}}
"""Recipe fields added after the hashed field set was fixed (tests/data/recipe_fields.json lists the
fields there were then), each as "section.field" with the value it was added at. At that value a
field is left out of :meth:`Recipe.section_hash`, so adding a knob changes no stage's settings and
no committed study part's key (issue #28's parts span sessions); at any other value it enters the
hash. tests/test_recipe_ranges.py checks that every field is in one list or the other."""


def hashed_section(d: dict, prefix: str) -> dict:
    """A section's values as the hash sees them: ADDED_FIELDS at their added value left out."""
    out = {}
    for k, v in d.items():
        key = f"{prefix}.{k}"
        if isinstance(v, dict):
            out[k] = hashed_section(v, key)
        elif key not in ADDED_FIELDS or v != ADDED_FIELDS[key]:
            out[k] = v
    return out


def field_names(d: dict, prefix: str = "") -> list[str]:
    """Every leaf of a recipe dict as "section.field[.sub]"."""
    out = []
    for k, v in d.items():
        key = f"{prefix}.{k}" if prefix else k
        out += field_names(v, key) if isinstance(v, dict) else [key]
    return out
