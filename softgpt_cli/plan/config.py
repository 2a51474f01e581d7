"""Settings of the planner (``softgpt plan``): MPPI over the tool's actions on SoftGPT's imagination."""
from __future__ import annotations

from dataclasses import dataclass

DISTANCES = ("both", "terms", "skeleton")
MARGINS = ("fixed", "error")


@dataclass(frozen=True)
class PlanConfig:
    RANGES = {"samples": "[1, 65536]", "iterations": "[1, 100]", "horizon": "[1, 1000]", "elites": "[1, 65536]",
              "temperature": "(0, inf)", "noise": "(0, 2]", "min_noise": "[0, 2]", "radius_weight": "[0, inf)",
              "seed_margin": "[0, 1]", "terms_weight": "[0, 1]"}
    distance: str = "both"
    """The goal distance samples are scored by: "terms" (the goal head's mass views and moments of the last
    imagined latent against the goal's own, worldmodel/goal_head.py; the head ships beside the model),
    "skeleton" (the Chamfer distance of the decoded skeleton with radii to the goal's) or "both" (their
    sum, each relative to its value at the episode's real start, weighted by ``terms_weight``)."""
    terms_weight: float = 0.5
    """With ``distance = "both"``: the terms' share of the distance (the skeleton's is 1 minus it)."""
    samples: int = 64
    """Action sequences drawn per iteration (MPPI's population)."""
    iterations: int = 4
    """MPPI iterations per real step: draw, score, refit the mean and spread to the elites."""
    horizon: int = 8
    """Imagined steps per plan, cut at the episode's end (8 = to the end of an 8-step episode, so
    the plan is scored on the state the episode ends in). Longer than sim.horizon is refused."""
    elites: int = 8
    """Best sequences the mean and spread are refitted to (TD-MPC2: 64 of 512)."""
    temperature: float = 0.5
    """MPPI temperature: elite weights exp(-(cost - min cost) / (temperature x cost spread))."""
    noise: float = 0.3
    """Initial spread (sd) of the actions around the mean, in action units ([-1, 1])."""
    min_noise: float = 0.05
    """Floor of the refitted spread, so a plan keeps exploring around its mean."""
    radius_weight: float = 1.0
    """Weight of the skeletal radii beside the positions in the goal distance (Chamfer over
    (x, y, z, w r) points of the decoded skeleton against the goal's)."""
    seed_margin: float = 0.6
    """With ``--policy`` only: act on the refitted plan only where its predicted goal distance is below
    the policy's own sequence's by more than this share of it, else act as the policy does. A policy
    trained on real rewards is worth more than the model's ranking of small differences (the model's
    one-step distance error is about a third of a near-oracle plan's distance). 0 acts on any
    predicted gain (0.810 against the policy's 0.887 on rolling, validation seed 1), 1 always acts as
    the policy; 0.6 was the best of 0, 0.3, 0.45, 0.6 and 0.8 there (0.902; docs/results/plan/)."""

    margin: str = "error"
    """With ``--policy`` only, how much better the refit must be predicted than the policy's own sequence to be
    acted on: "error" (by the model's own measured error of the predicted end distance on the goal head's test
    starts, models/goal_head.md: a task whose model is wrong by more needs a larger predicted gain) or "fixed"
    (by ``seed_margin`` of the policy's predicted distance). Where the error is not known (a distance other
    than "both", no goal head beside the model, or none measured for the task) "error" is the fixed margin,
    with a log line. "error" was at least the policy alone on all four tasks where "fixed" lost 0.01 on
    cutting (cpu-study-3's sac, perturbed goals, seed 0; docs/results/plan/)."""

    def __post_init__(self):
        from softgpt_cli.errors import UserError
        if self.margin not in MARGINS:
            raise UserError(f"plan.margin must be one of {', '.join(MARGINS)}, got {self.margin!r}")
        if self.distance not in DISTANCES:
            raise UserError(f"plan.distance must be one of {', '.join(DISTANCES)}, got {self.distance!r}")
