"""Simulator settings (PlasticineLab's physics) and the two named sizes, ``cpu`` and ``paper``.

Sizes come as presets: ``sim.preset = "cpu"`` (the default: 32^3 grid, 1,500 particles)
or ``"paper"`` (64^3, 10,000 particles) sets the grid and the particle count together;
keys given beside it override it. Both keep at least 8 particles per occupied cell on
every canonical start shape (``particles_per_cell``).

The time step is not a size: it follows from the physics. The substep is the CFL limit
of the elastic wave speed plus the tools' top speed, times a safety factor, and the
substeps per environment step fill a fixed physical time per action (``action_time``),
so an action moves the tool the same way in the same time on any grid.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from softgpt_cli.errors import UserError

PRESETS: dict[str, dict] = {
    "cpu": {"grid": 32, "n_particles": 1500},
    "paper": {"grid": 64, "n_particles": 10000},
}
"""Named sizes: what ``sim.preset`` sets."""

DENSITY = 1.0
"""PlasticineLab's density. Its particle mass and volume are both (dx/2)^2, so the grid's
mass and stress scale alike and the wave speed is that of density 1 on every grid."""
TOOL_REACH = 0.4
"""Farthest tool point from a tool's centre (the dual flats' plate edges at the widest gap)."""
LQT_PEAK = 1.5
"""Peak over mean speed of an LQT segment that starts and ends at rest (a cubic's 3/2)."""
SHAPE_VOLUMES = {"ball": 4 / 3 * math.pi * 0.1 ** 3, "two-balls": 2 * 4 / 3 * math.pi * 0.07 ** 3,
                 "cuboid": 0.2 * 0.1 * 0.2, "random": 4 * 4 / 3 * math.pi * 0.04 ** 3}
"""Volume of each canonical start shape (shapes.py's sizes), for particles per cell."""


@dataclass(frozen=True)
class SimConfig:
    RANGES = {  # valid values, checked when a recipe is loaded (not a field: no annotation)
        "n_particles": "[100, 2000000]", "grid": "[16, 256]", "dt": "[0, 0.01]", "cfl_safety": "(0, 1]",
        "action_time": "(0, 10]", "settle_time": "[0, 10]",
        "E": "(0, 1e8]", "nu": "[0, 0.5)", "yield_stress": "(0, 1e6]", "gravity": "[0, 1000]",
        "floor_friction": "[0, 100]", "tool_friction": "[0, 100]", "lqt_points": "[1, 1000]",
        "horizon": "[1, 100000]", "surface_points": "[32, 65536]", "alpha": "(0, 1]", "threads": "[0, 1024]",
        "move_scale": "(0, 1]", "rotate_scale": "(0, 3.1416]", "gap_scale": "(0, 1]",
    }
    preset: str = "cpu"
    """Named sizes ("cpu": 32^3 grid, 1500 particles; "paper": 64^3, 10000) that grid and
    n_particles came from; in a recipe it sets both, and keys given beside it win."""
    n_particles: int = PRESETS["cpu"]["n_particles"]
    """Dough particles per scene."""
    grid: int = PRESETS["cpu"]["grid"]
    """Grid cells per side on the unit cube (dx = 1/grid)."""
    dt: float = 0.0
    """Substep length in seconds; 0: the CFL limit times cfl_safety. A dt above the CFL limit is refused."""
    cfl_safety: float = 0.9
    """Fraction of the CFL limit dx / (wave speed + tool top speed) the automatic substep uses."""
    action_time: float = 0.019
    """Physical seconds per agent action (all its LQT points); the same on every grid."""
    settle_time: float = 0.1
    """Longest time (s) the dough settles under gravity (kinetic damping, no tool) before the
    first frame; settling stops earlier once the dough is still. 0: no settling."""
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
    """P: points in the surface cloud."""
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

    # ---- derived (recorded with the settings, never set)
    wave_speed: float = field(init=False)
    """Derived: elastic P-wave speed sqrt((lambda + 2 mu) / density)."""
    tool_speed: float = field(init=False)
    """Derived: top speed of any tool point at full-speed actions (LQT peak)."""
    cfl_dt: float = field(init=False)
    """Derived: the CFL limit dx / (wave_speed + tool_speed)."""
    substep: float = field(init=False)
    """Derived: the substep length used (s), at most dt (or cfl_safety x cfl_dt)."""
    substeps: int = field(init=False)
    """Derived: MPM substeps per environment step (one LQT point)."""
    particles_per_cell: float = field(init=False)
    """Derived: fewest particles per occupied cell over the canonical start shapes (n dx^3 / volume)."""

    def __post_init__(self):
        if self.preset not in PRESETS:
            raise UserError(f"unknown sim.preset {self.preset!r}; valid presets: {', '.join(PRESETS)}")
        for key in ("grid", "n_particles", "lqt_points"):
            if getattr(self, key) < 1:
                raise UserError(f"sim.{key}={getattr(self, key)} is out of range; it must be >= 1")
        for key in ("E", "action_time", "cfl_safety"):
            if not getattr(self, key) > 0:
                raise UserError(f"sim.{key}={getattr(self, key)} is out of range; it must be > 0")
        if not 0 <= self.nu < 0.5:
            raise UserError(f"sim.nu={self.nu} is out of range [0, 0.5)")
        dx = 1.0 / self.grid
        mu, lam = lame(self.E, self.nu)
        c = math.sqrt((lam + 2 * mu) / DENSITY)
        per_action = math.sqrt(3) * (self.move_scale + self.rotate_scale * TOOL_REACH) + 0.5 * self.gap_scale
        v_tool = LQT_PEAK * per_action / self.action_time
        limit = dx / (c + v_tool)
        if self.dt < 0 or self.dt > limit:
            raise UserError(f"sim.dt={self.dt:g} is out of range (0, {limit:.3g}]: the CFL limit of a "
                            f"{self.grid}^3 grid with E={self.E:g}, nu={self.nu:g} and the tools' top speed "
                            f"{v_tool:.1f}/s (0 picks {self.cfl_safety:g} of it)")
        target = self.dt or self.cfl_safety * limit
        step_time = self.action_time / self.lqt_points
        n_sub = max(1, math.ceil(step_time / target - 1e-9))
        ppc = min(self.n_particles * dx ** 3 / v for v in SHAPE_VOLUMES.values())
        for k, v in dict(wave_speed=c, tool_speed=v_tool, cfl_dt=limit, substep=step_time / n_sub,
                         substeps=n_sub, particles_per_cell=round(ppc, 2)).items():
            object.__setattr__(self, k, v)

    @classmethod
    def expand(cls, overrides: dict) -> dict:
        """Recipe overrides with ``preset`` expanded into its sizes (explicit keys win)."""
        if "preset" not in overrides:
            return overrides
        name = str(overrides["preset"])
        if name not in PRESETS:
            raise UserError(f"unknown sim.preset {name!r}; valid presets: {', '.join(PRESETS)}")
        return {**PRESETS[name], **overrides}

    @classmethod
    def of_preset(cls, name: str, **kw) -> "SimConfig":
        """The settings of a named preset, with ``kw`` overriding fields."""
        return cls(**cls.expand({"preset": name, **kw}))

    @property
    def step_time(self) -> float:
        """Physical seconds per environment step (one LQT point)."""
        return self.substeps * self.substep


def lame(E: float, nu: float) -> tuple[float, float]:
    """Lame parameters (mu, lambda) of Young's modulus and Poisson ratio."""
    return E / (2 * (1 + nu)), E * nu / ((1 + nu) * (1 - 2 * nu))


def particles_per_cell(cfg: SimConfig, shape: str) -> float:
    """Particles per occupied grid cell of ``shape``'s canonical start: n dx^3 / volume."""
    return cfg.n_particles / (SHAPE_VOLUMES[shape] * cfg.grid ** 3)

@dataclass(frozen=True)
class GoalConfig:
    """The goal bank of each task (sim/goals.py), made at the recipe's sim settings."""
    RANGES = {"train": "[1, 99999]", "test": "[1, 99999]",  # seeds.py: a goal index has 24 bits
              "noise": "[0, 2]", "noise_share": "(0, 1]"}
    SOURCES = ("program", "perturbed")
    train: int = 96
    """Training goals per task (an episode starts from one drawn at random; the goal reader is fitted
    on them: on 16 it reads the goal's program worse, docs/results/learn/README.md). A goal costs one
    program run: 96 take about 5 minutes per task on 2 cores."""
    test: int = 16
    """Test goals per task (evaluation cycles through them), from seeds disjoint from training's."""
    source: str = "program"
    """What makes each goal: "program" (the task's program with drawn parameters) or "perturbed" (that
    program with Gaussian noise added to its actions step by step, clipped to [-1, 1]: a goal no program
    makes, reachable by construction). Either way the goal stores the actions that made it, and their
    replay from the goal's start is its oracle."""
    noise: float = 0.3
    """With source = "perturbed": the noise's standard deviation, in action units per step and dimension."""
    noise_share: float = 1.0
    """With source = "perturbed": the share of the program's steps that get noise (each step drawn
    independently; 1: every step)."""

    def __post_init__(self):
        if self.source not in self.SOURCES:
            raise UserError(f"goals.source must be one of {', '.join(self.SOURCES)}, got {self.source!r}")
