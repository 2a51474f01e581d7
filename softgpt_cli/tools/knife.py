"""The knife: a thin blade box, translated."""
from __future__ import annotations

from softgpt_cli.tools.base import Primitive, Tool


class Knife(Tool):
    name = "knife"
    description = "thin blade box; translation"
    # Blade 2 cells thick on the cpu preset's 32^3 grid (4 on the paper's 64^3), the same tool
    # on both: then nodes on both sides of the blade's mid-plane lie inside it and push the
    # dough apart; a blade under a cell thick is not resolved and the dough flows through it.
    primitives = (Primitive("box", (0.032, 0.15, 0.16)),)
    action_dim = 3
    shapes = ("ball", "cuboid")
