"""Settings of the solver (``softgpt solve``): trajectory optimisation on the simulator toward a goal."""
from __future__ import annotations

from dataclasses import dataclass

METHODS = ("adam", "cem")
INITS = ("auto", "default", "reader", "plan")
SPREADS = ("auto", "fixed", "measured")


@dataclass(frozen=True)
class SolveConfig:
    RANGES = {"iterations": "[1, 10000]", "lr": "(0, 10]", "density_weight": "[0, inf)", "sdf_weight": "[0, inf)",
              "contact_weight": "[0, inf)", "samples": "[2, 65536]", "elites": "[1, 65536]", "noise": "(0, 2]",
              "default_noise": "(0, 2]", "min_noise": "[0, 2]", "polish": "[0, 10000]",
              "keep": "[0, 65536]"}
    method: str = "cem"
    """How the action sequence is optimised: "adam" (gradients through the differentiable twin of the
    simulator, sim/diff.py, PlasticineLab's solver) or "cem" (the cross-entropy method on the simulator
    itself: sampling, no gradients)."""
    init: str = "auto"
    """Where the optimisation starts: "default" (the task's default program), "reader" (the goal's program
    as the goal reader reads it, fitted on the bank's training goals), "plan" (the actions the zero-shot
    planner takes toward the goal in the simulator) or "auto" (the reader where the bank holds enough
    training goals to fit it, else the default program). From the reader CEM scored above the default
    program on every task and bank seed measured (program goals: rolling 0.998 against 0.960, cutting 0.967
    against 0.882, gathering 0.904 against 0.735, shaping 0.996 against 0.913 on bank seed 0;
    docs/results/solve/)."""
    iterations: int = 4
    """Optimisation iterations per goal: Adam steps (one simulated episode forward and back each) or CEM
    generations (``samples`` simulated episodes each)."""
    lr: float = 0.1
    """Adam's learning rate in action units (PlasticineLab's 0.1)."""
    backtrack: bool = True
    """Adam: take back a step that raised the loss and go on from the best point with half the learning rate
    (plain Adam at 0.1 diverged on cutting: docs/results/solve/)."""
    density_weight: float = 10.0
    """Weight of the density loss (L1 of the mass grids) in the loss Adam descends (PlasticineLab's 10)."""
    sdf_weight: float = 10.0
    """Weight of the SDF loss (the goal's distance field weighted by mass; PlasticineLab's 10)."""
    contact_weight: float = 1.0
    """Weight of the contact loss (the tool's distance to the dough while it is not touching it; 1)."""
    samples: int = 32
    """CEM: action sequences simulated per generation (the first generation includes the start itself)."""
    elites: int = 8
    """CEM: the best sequences the mean and spread are refitted to."""
    noise: float = 0.1
    """CEM: the first generation's spread (sd) around a goal's own start (the reader's program or the
    planner's actions), in action units. 0.1 scored above 0.3 on all four tasks from the reader (cutting,
    validation bank seed 1: 0.973 against 0.931); at 0.3 most of the first generations fell far from a start
    that is already near the goal."""
    default_noise: float = 0.3
    """CEM: the first generation's spread around the default program, which is the same for every goal and
    so far from most of them (0.3: docs/results/solve/)."""
    min_noise: float = 0.05
    """CEM: the floor of the refitted spread (and of a measured first spread)."""
    keep: int = 0
    """CEM: the best sequences of the generations so far carried into the next generation's elite choice
    (iCEM's kept elites, Pinneri et al. 2020): their scores are known, so they cost no episode, and a good
    sequence found early is not lost to the next draw (0: each generation's elites are its own draws)."""
    spread: str = "auto"
    """CEM's first spread: "fixed" (``noise`` around a goal's own start, ``default_noise`` around the default
    program, the same on every action entry) or "measured" (per action entry (T, A), the root mean square
    of the start's error against the goal's own actions over the bank's training goals: the goal reader's
    held out by K-fold cross-validation, the default program's directly; floored at ``min_noise``). A
    measured spread is narrow where the start reads the goal well (program goals) and wide where it
    cannot (goals made by perturbed actions). The planner's start has no measured error: ``noise``. "auto":
    "measured" from the goal reader's program where the bank holds the training goals its held-out folds
    need, else "fixed" (solutions.resolved). Measured against fixed from the reader (CEM 32 x 4): level on
    program goals (test bank seeds 0 and 2: rolling 1.000 / 0.996 against 0.998 / 0.996, cutting 0.961 / 0.944
    against 0.967 / 0.938, gathering 0.901 / 0.933 against 0.904 / 0.942), above on perturbed shaping and
    gathering (0.941 against 0.880, 0.620 against 0.557), below on perturbed cutting (0.820 against 0.835):
    the default, for goals no program made (docs/results/solve/)."""

    polish: int = 0
    """CEM: Adam iterations through the differentiable twin after the last generation, from CEM's best
    sequence (0: none). Sampling finds the basin, the gradient refines it where 7 action dimensions over 8
    steps gain slowly per sample; the sequence kept is the better of the two by the score."""

    def __post_init__(self):
        from softgpt_cli.errors import UserError
        if self.method not in METHODS:
            raise UserError(f"solve.method must be one of {', '.join(METHODS)}, got {self.method!r}")
        if self.init not in INITS:
            raise UserError(f"solve.init must be one of {', '.join(INITS)}, got {self.init!r}")
        if self.spread not in SPREADS:
            raise UserError(f"solve.spread must be one of {', '.join(SPREADS)}, got {self.spread!r}")
        if self.keep > self.elites:
            raise UserError(f"solve.keep = {self.keep} is more than solve.elites = {self.elites}")
        if self.elites > self.samples:
            raise UserError(f"solve.elites = {self.elites} is more than solve.samples = {self.samples}")

    def first_spread(self) -> float:
        """CEM's first spread around the start: ``default_noise`` from the default program, else ``noise``."""
        return self.default_noise if self.init == "default" else self.noise

    def steps(self) -> int:
        """Iterations one goal's optimisation takes: Adam steps, or CEM generations and the polish's Adam steps."""
        return self.iterations + (self.polish if self.method == "cem" else 0)

    def episodes_per_goal(self) -> int:
        """Simulated episodes one goal's optimisation costs (the unit gradients and sampling are compared
        in): an Adam iteration simulates one (forward, then back), a CEM generation ``samples``."""
        return self.iterations if self.method == "adam" else self.iterations * self.samples + self.polish
