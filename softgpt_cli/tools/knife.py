"""The knife: a thin blade box, translated."""
from __future__ import annotations

from softgpt_cli.tools.base import Primitive, Tool


class Knife(Tool):
    name = "knife"
    description = "thin blade box; translation"
    # A 4 cm blade: thin next to the 20 cm ball, yet 2.5 grid cells, so that nodes on both
    # sides of its mid-plane lie inside it and push the dough apart; a blade under a cell
    # thick is not resolved by the grid and the dough flows through it.
    primitives = (Primitive("box", (0.02, 0.15, 0.16)),)
    action_dim = 3
    shapes = ("ball", "cuboid")
