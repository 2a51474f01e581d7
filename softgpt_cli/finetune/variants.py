"""The four variants of the paper's learning-efficiency figure (Fig. 3), as data (no torch)."""
from __future__ import annotations

from dataclasses import dataclass

from softgpt_cli.errors import UserError


@dataclass(frozen=True)
class Variant:
    name: str
    reward_model: bool
    """Learn eta(eps | E(g)) and add it to the targets."""
    thinking: bool
    """Mix imagined values into Q (needs a world model)."""
    pretrained: bool
    """The world model starts from the pre-trained SoftGPT (else from scratch)."""
    description: str


VARIANTS: dict[str, Variant] = {v.name: v for v in (
    Variant("sac", False, False, False, "plain SAC on the latent state"),
    Variant("s", True, False, False, "SAC + learned latent reward"),
    Variant("sr", True, True, False, "+ thinking with a SoftGPT trained from scratch alongside"),
    Variant("full", True, True, True, "+ thinking with the pre-trained SoftGPT, fine-tuned"),
)}
"""Every variant acts on the same frozen perception (skeleton model + pre-trained encoder)."""


def get_variant(name: str) -> Variant:
    if name not in VARIANTS:
        raise UserError(f"unknown variant {name!r}; valid variants: {', '.join(VARIANTS)}")
    return VARIANTS[name]
