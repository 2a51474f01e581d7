"""A finetuned policy for evaluation: ``load_policy(path).act(obs, t) -> action``.

The checkpoint carries everything the policy needs (skeleton model and encoder
weights, the actor, the goal input with its reader); ``set_goal`` encodes each episode's goal.
So it runs even where the model files it was trained from are gone; their paths and hashes
stay in it for provenance.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from softgpt_cli.checkpoint import load_checkpoint
from softgpt_cli.errors import UserError

CHECKPOINT_KIND = "softgpt-finetune-policy"
"""The "kind" entry of a finetune checkpoint (policy.pt)."""
CHECKPOINT_VERSION = 2
"""2: the observation carries t/T and the goal is per episode (goal banks)."""


class Policy:
    """Deterministic (mean) action of a finetuned actor on an env observation dict."""

    def __init__(self, ck: dict, device: str = "cpu"):
        from softgpt_cli.config import recipe_from_dict
        from softgpt_cli.rl.sac import Actor
        from softgpt_cli.finetune.agent import PooledObs, obs_dim_of
        from softgpt_cli.skeleton.train import skeleton_from_record
        from softgpt_cli.finetune.latent import Perception
        from softgpt_cli.finetune.prior import ActionPrior
        from softgpt_cli.worldmodel.model import SoftGPT, SoftGPTConfig
        from softgpt_cli.world import TOOLS, get_task

        self.task, self.variant, self.seed = ck["task"], ck["variant"], ck["seed"]
        self.recipe = recipe_from_dict(ck["recipe"])
        self.sim = self.recipe.sim
        self.episodes = ck["episodes_done"]
        self.device = torch.device(device)
        encoder = SoftGPT(SoftGPTConfig(**ck["encoder"]["model_config"])).to(device)
        encoder.load_state_dict(ck["encoder"]["model"])
        self.perceive = Perception(skeleton_from_record(ck["skeleton"], device), encoder, device)
        from softgpt_cli.finetune.goal_input import GoalInput, goal_surface
        tool = TOOLS[get_task(self.task).tool]
        latent = self.perceive.latent_dim
        # a checkpoint from before finetune.policy_input saw every node
        recorded = ck["recipe"].get("finetune", {})  # keys missing from older checkpoints: what they did then
        pooled = recorded.get("policy_input", "nodes") == "pooled"
        if ck.get("goal_input") is not None:
            self.goal_input = GoalInput.from_record(ck["goal_input"], self.perceive, goal_surface(self.sim))
        else:  # a checkpoint from before finetune.goal_input: E(g)
            self.goal_input = GoalInput("embedding", 1, self.sim.grid, self.perceive, goal_surface(self.sim))
        goal_dim, extra = self.goal_input.layout
        view = PooledObs(latent, self.perceive.n_nodes, tool.pose_dim, goal_dim, extra) if pooled else None
        self.actor = Actor(obs_dim_of(latent, tool.pose_dim, goal_dim, extra), tool.action_dim,
                           self.recipe.finetune.hidden, view).to(device)
        self.actor.load_state_dict(ck["agent"]["actor"])
        self.actor.eval()
        self.prior = ActionPrior(self.task, self.sim, recorded.get("residual", 0.0),  # before it: no prior
                                 recorded.get("prior", "default"))
        if ck.get("action_reader") is not None:  # finetune.prior = "actions": the fitted reader, as data
            from softgpt_cli.finetune.action_reader import ActionReader
            self.prior.reader = ActionReader.from_record(ck["action_reader"])
        self.goals_path = ck["paths"].get("goals")
        self.model_path, self.model_sim = ck["paths"].get("model", "SoftGPT"), ck["encoder"].get("sim")
        self.model_sha256 = ck.get("hashes", {}).get("model_sha256")  # the world model it was trained on
        self.goal = None

    def goal_vector(self, goal) -> np.ndarray:
        """The goal input of a goal (``sim.goals.Goal``: its particles against its start's)."""
        return self.goal_input(goal.particles, goal.initial_particles)

    def set_goal(self, goal) -> None:
        """Condition on a goal (``sim.goals.Goal``), encoded by the run's goal input."""
        self.goal = self.goal_vector(goal)

    @torch.no_grad()
    def act(self, obs: dict, t: int, goal: np.ndarray | None = None) -> np.ndarray:
        """obs {"points" (P, 3), "pose" (D,)} at step t -> the env's action in [-1, 1]^A: the tanh of
        the mean, through the run's action prior (none, or a residual on the default program).

        ``goal``: a goal input from :meth:`goal_vector` (episodes side by side), else the set goal."""
        from softgpt_cli.finetune.agent import policy_obs
        goal = self.goal if goal is None else goal
        if goal is None:
            raise RuntimeError("set_goal(goal) before act(): the policy is goal-conditioned")
        eps = self.perceive(obs["points"])["eps"]
        a = self.actor.act(policy_obs(eps, goal, obs["pose"], t, self.sim.horizon), deterministic=True)
        return self.prior.env_action(t, a, goal, eps, obs["pose"])


def read_checkpoint(path: Path) -> dict:
    """A finetune checkpoint dict, or a UserError saying what the file is not."""
    ck = load_checkpoint(path, "finetune checkpoint (policy.pt from softgpt finetune)", kind=CHECKPOINT_KIND)
    if ck.get("format_version") != CHECKPOINT_VERSION:
        raise UserError(f"{str(path)!r} is a finetune checkpoint of version {ck.get('format_version')}, "
                        f"this softgpt reads version {CHECKPOINT_VERSION}; finetune it again with --overwrite")
    return ck


def load_policy(path, device: str = "cpu") -> Policy:
    """Rebuild a finetuned policy from its checkpoint (softgpt finetune's output)."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"policy file {str(path)!r} does not exist")
    return Policy(read_checkpoint(path), device)
