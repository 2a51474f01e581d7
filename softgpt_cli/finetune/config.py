"""Goal-oriented SAC with thinking (paper section II-B); the SAC fields are ``rl.config.SACConfig``'s.

Defaults are sized for a 2-core CPU, where an episode is only ``sim.horizon`` = 8
agent steps; ``recipes/paper.toml`` restores the paper's 250 / 500-step schedule and policy.
The policy's defaults are the learning check's chosen combination (issue #35,
docs/results/learn/README.md): the goal reader's parameters as the goal input and its program
as the prior, under a zero-initialised residual of 0.1 held near it (prior_weight 0.4);
``recipes/cpu-study.toml`` pins the first study's (E(g), the default program, residual 0.25).
"""
from __future__ import annotations

from dataclasses import dataclass

from softgpt_cli.rl.config import SACConfig


@dataclass(frozen=True)
class FinetuneConfig(SACConfig):
    RANGES = {**SACConfig.RANGES,  # valid values, checked when a recipe is loaded (not a field)
              "episodes": "[1, 16777215]", "update_every": "[1, inf)", "updates_per_interval": "[1, inf)",
              "softgpt_every": "[1, inf)", "softgpt_updates": "[0, inf)", "think_horizon": "[1, 1000]",
              "lam": "[0, 1]", "softgpt_lr": "(0, 1]", "softgpt_batch_size": "[1, inf)", "threads": "[0, 1024]",
              "plain_updates_per_step": "[1, 1000]", "alpha0": "(0, 100]", "target_entropy": "[-100, 100]",
              "residual": "[0, 2]", "goal_cells": "[1, 64]", "relabel": "[0, 0.95]", "bc_steps": "[0, 1000000]",
              "demo_ratio": "[0, 1]", "demo_decay": "[0, 1]",
              "prior_weight": "[0, 100]", "critic_dropout": "[0, 0.5]"}
    episodes: int = 10
    """Real training episodes."""
    variant: str = "full"
    """full | sac | s | sr (the paper's learning-efficiency figure)."""
    update_every: int = 8
    """Actor, critic and reward model update interval, in env steps (paper: 250)."""
    updates_per_interval: int = 8
    """Gradient steps at each update for the variants that think (sr, full; each update also runs
    the imagined rollouts, so it costs several plain ones: docs/figures.md)."""
    plain_updates_per_step: int = 4
    """For the variants that do not think (sac, s): gradient steps per real
    step, taken ``update_every`` x this at each update. With 1 per step a 100-episode run has too
    few updates to leave the initial entropy (issue #16's calibration used 4)."""
    alpha0: float = 0.1
    """Initial SAC temperature. Adam moves log alpha by ~lr per update, so a short run stays
    near it; at 1 the entropy bonus outweighs the reward of an 8-step episode."""
    target_entropy: float = -0.5
    """Target entropy per action dimension (SAC's usual -1 per dimension keeps short-horizon
    policies too random; -A/2 in all)."""
    softgpt_every: int = 16
    """SoftGPT update interval, in env steps (paper: 500)."""
    softgpt_updates: int = 8
    """SoftGPT gradient steps per SoftGPT update."""
    think_horizon: int = 3
    """H: imagined steps per thinking rollout."""
    lam: float = 0.5
    """lambda: weight of imagined value against the real Q, and its discount."""
    softgpt_lr: float = 3e-4
    """Adam learning rate of the world model while finetuning (sr from scratch, full fine-tuned)."""
    softgpt_batch_size: int = 16
    """Windows of real episodes per SoftGPT gradient step."""
    policy_input: str = "pooled"
    """What the actor, critics and reward model see of eps and E(g): "pooled" (mean and max over
    the object nodes, 2 x hidden numbers each) or "nodes" (every node's embedding, K x hidden
    each). Pooled is the default: with every node's embedding (2Kh + D + 1 ~ 1,930 inputs for a
    few hundred updates) the policy did not learn within 100 episodes, the pooled one did
    (docs/results/learning_check.md)."""
    goal_input: str = "reader"
    """What the actor, critics and reward model see of the goal (finetune/goal_input.py): "embedding"
    (the paper's E(g), viewed as policy_input says), "reader" (the goal's program parameters as a
    probe fitted on the run's training goals reads them from reader_input, in [-1, 1]), "moments"
    (where the mass went, 37 numbers), "height", "height-diff" or "views-diff" (the goal's grid
    against the start's, pooled to goal_cells). Chosen by benchmarks/goal_probe.py (docs/results/learn/)."""
    goal_cells: int = 8
    """Cells per side that the grid goal inputs are average-pooled to (a divisor of sim.grid)."""
    reader_input: str = "moments"
    """The goal features the "reader" goal input reads the parameters from (a goal input other than
    "embedding" and "reader")."""
    prior: str = "reader"
    """The program under the residual (finetune/prior.py): "default" (the task's default program) or
    "reader" (the goal's own program as the goal reader reads it: needs goal_input = "reader"; the
    residual then learns corrections to the read program, whose own score evaluate reports as the
    reference "prior"), or "actions" (closed loop: the next action as the action reader reads it from
    E(g) against the state's latent at every step, real or imagined, fitted on the training goals' own
    paths, finetune/action_reader.py: for goals made by actions; needs goal_input = "embedding")."""
    action_input: str = "embedding"
    """What the action reader of prior "actions" reads the next action from (finetune/action_reader.py):
    "embedding" (E(g) against the state's latent, the tool pose and the step) or "program+embedding"
    (the same with the goal reader's program at that step: the goal input becomes E(g) joined with the
    read program's parameters, fitted on the run's training goals as goal_input "reader" is). Chosen by
    benchmarks/closed_loop_probe.py (docs/results/anygoal/)."""
    residual_init: str = "zero"
    """How the actor's last layer starts: "random" (PyTorch's init, as SAC does) or "zero" (the policy's
    mean action starts at 0, so a residual policy starts as its prior, as residual RL does: Johannink
    et al. 2019). With the reader prior the program alone already scores near the ceiling on some
    tasks, and a random start moves the policy away from it."""
    prior_weight: float = 0.4
    """Weight of a penalty that keeps the policy's mean residual near 0, i.e. the policy near its prior:
    TD3+BC's cloning term (Fujimoto & Gu 2021) with the prior as the behaviour, scaled by the critic's
    mean |value| (TD3+BC's alpha = 2.5 is 0.4 here), so the actor leaves the prior only where the critic's
    gain outweighs it. For a strong prior (the reader's) and a critic fitted on a few hundred real
    steps. 0: none."""
    critic_dropout: float = 0.0
    """DroQ (Hiraoka et al. 2022): > 0 gives both critics (and their targets) dropout at this rate and
    layer norm after each hidden layer, so they can take many more updates per real step
    (plain_updates_per_step, updates_per_interval) without overfitting a few hundred transitions;
    DroQ itself uses 0.01 with 20 updates per step. 0: plain SAC critics."""
    relabel: float = 0.0
    """Share of the replay buffer's rows that are relabelled (hindsight goals, Andrychowicz et al.
    2017): each real episode is also stored round(relabel / (1 - relabel)) more times (carried over
    episodes), each row against a goal the episode reached later (a state t' > t of its own, the
    final one included), with the reward the env would have given for that goal. 0: none."""
    residual: float = 0.1
    """s > 0: the policy learns a residual on its prior's program (``prior``: the task's default one or
    the goal reader's), the env getting clip(program_t + s a, -1, 1) (finetune/prior.py; residual
    policy learning, beyond the paper).
    0: the paper's policy, whose action goes to the env as it is (recipes/paper.toml). 0.25 was
    the best of 0, 0.25 and 0.5 on the default program (docs/results/learning_check.md); on the
    reader's program 0.1 keeps more of it (docs/results/learn/README.md)."""
    think_dropout: bool = True
    """Whether the world model thinks in train mode, drawing its dropout masks on every imagined
    step (as the cpu-study ran; the shipped model was trained with dropout 0.1), or in eval mode
    (false: deterministic predictions, what the wm/* and think/* log columns measure). Issue #28
    item 5's lever (recipes/cpu-study-lever.toml)."""
    think_gate: bool = False
    """Whether thinking looks ahead only as far as the world model has beaten persistence on the
    policy's own real episodes (the wm/* columns of the last ``GATE_EPISODES`` = 10 that touched
    the dough, measured before the model trained on each): think_horizon steps where it beat
    persistence at think_horizon steps, 1 where only at 1 step, none where at neither (Q~ = Q).
    False: always think_horizon steps. Issue #28 item 5's second lever (recipes/cpu-study-gate.toml)."""
    demos: str = ""
    """A demos file (softgpt demos record / make) to learn from as well (finetune/demos.py): behaviour
    cloning first, then its rows in every replay batch; "" none. ``finetune --demos`` sets it."""
    bc_steps: int = 1000
    """Behaviour-cloning steps of the actor on the demonstrations before the first real episode."""
    demo_ratio: float = 0.5
    """Share of each replay batch drawn from the demonstrations' rows at the first real episode."""
    demo_decay: float = 0.97
    """The share is demo_ratio x demo_decay ^ episode (MoDem's decaying oversampling): 0.97 halves it
    in about 23 episodes."""
    threads: int = 1
    """CPU threads for torch while finetuning (0: torch's default); its networks are small,
    and more threads than free cores slow every update many times over."""

    def __post_init__(self):
        from softgpt_cli.errors import UserError
        from softgpt_cli.finetune.goal_input import GOAL_INPUTS
        if self.policy_input not in ("nodes", "pooled"):
            raise UserError(f"finetune.policy_input must be 'nodes' or 'pooled', got {self.policy_input!r}")
        if self.goal_input not in GOAL_INPUTS + ("reader",):
            raise UserError(f"finetune.goal_input must be one of {', '.join(GOAL_INPUTS + ('reader',))}, "
                            f"got {self.goal_input!r}")
        if self.residual_init not in ("random", "zero"):
            raise UserError(f"finetune.residual_init must be 'random' or 'zero', got {self.residual_init!r}")
        if self.prior not in ("default", "reader", "actions"):
            raise UserError(f"finetune.prior must be 'default', 'reader' or 'actions', got {self.prior!r}")
        if self.prior == "actions" and (self.goal_input != "embedding" or self.residual <= 0):
            raise UserError("finetune.prior = 'actions' reads the next action from E(g) against the state's "
                            "latent: it needs finetune.goal_input = 'embedding' and a finetune.residual above 0")
        if self.action_input not in ("embedding", "program+embedding"):
            raise UserError(f"finetune.action_input must be 'embedding' or 'program+embedding', "
                            f"got {self.action_input!r}")
        if self.action_input != "embedding" and self.prior != "actions":
            raise UserError("finetune.action_input is what the action reader reads: it needs finetune.prior = "
                            "'actions'")
        if self.prior == "reader" and (self.goal_input != "reader" or self.relabel > 0):
            raise UserError("finetune.prior = 'reader' reads the program from the goal input: it needs "
                            "finetune.goal_input = 'reader' and no relabelling (finetune.relabel = 0: a relabelled "
                            "goal would change the program under the stored actions); with another goal input "
                            "or relabelling, set finetune.prior = 'default'")
        if self.reader_input in ("embedding", "reader") or self.reader_input not in GOAL_INPUTS:
            raise UserError(f"finetune.reader_input must be one of "
                            f"{', '.join(k for k in GOAL_INPUTS if k != 'embedding')}, got {self.reader_input!r}")
