"""Simulator settings (PlasticineLab's physics; sizes for this machine by default)."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class SimConfig:
    RANGES = {  # valid values, checked when a recipe is loaded (not a field: no annotation)
        "n_particles": "[100, 2000000]", "grid": "[16, 256]", "dt": "(0, 0.01]", "substeps": "[1, 1000]",
        "E": "(0, 1e8]", "nu": "[0, 0.5)", "yield_stress": "(0, 1e6]", "gravity": "[0, 1000]",
        "floor_friction": "[0, 100]", "tool_friction": "[0, 100]", "lqt_points": "[1, 1000]",
        "horizon": "[1, 100000]", "surface_points": "[32, 65536]", "alpha": "(0, 1]", "threads": "[0, 1024]",
        "move_scale": "(0, 1]", "rotate_scale": "(0, 3.1416]", "gap_scale": "(0, 1]",
    }
    n_particles: int = 3000
    """Dough particles per scene (10k at paper size)."""
    grid: int = 64
    """Grid cells per side on the unit cube (dx = 1/grid)."""
    dt: float = 1e-4
    """Substep length in seconds."""
    substeps: int = 19
    """MPM substeps per environment step."""
    E: float = 5e3
    """Young's modulus."""
    nu: float = 0.2
    """Poisson ratio."""
    yield_stress: float = 50.0
    """Von Mises yield stress (tasks may override)."""
    gravity: float = 30.0
    """Gravity (0, -1, 0) scaled by this factor, as PlasticineLab does."""
    floor_friction: float = 1.5
    """Coulomb friction of the floor (>= 10 means sticky)."""
    tool_friction: float = 0.9
    """Coulomb friction between tools and dough."""
    lqt_points: int = 10
    """Environment steps per agent action: LQT trajectory points between two poses (50 in the paper)."""
    horizon: int = 8
    """Agent actions (recorded frames) per episode."""
    surface_points: int = 512
    """P: points resampled from the alpha-shape surface."""
    tracked_surface: bool = True
    """Surface cloud of tracked shell particles (no resampling noise between frames) instead of
    points drawn afresh on the shell's triangles each frame."""
    alpha: float = 0.03
    """Alpha of the alpha shape, in dough units."""
    deterministic: bool = False
    """One CPU thread, so the same seed gives bit-identical states."""
    threads: int = 0
    """CPU threads for Taichi (0: all cores; forced to 1 when deterministic)."""
    randomize: bool = True
    """Randomise size and placement of the initial shape from the episode seed."""
    move_scale: float = 0.05
    """Tool translation per action at |a| = 1 (unit-cube units; the rolling pin's roll moves it this far)."""
    rotate_scale: float = 0.5
    """Tool rotation per action at |a| = 1 (radians)."""
    gap_scale: float = 0.08
    """Change of the dual flats' gap per action at |a| = 1."""
