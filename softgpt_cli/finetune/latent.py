"""The latent side of finetuning: perception into eps = E(s), and SoftGPT as thinking dynamics.

Perception is frozen and shared by every variant: surface cloud -> Point2Skeleton
(skeleton, radii) -> topology-prior links -> the pre-trained SoftGPT's state
embedding. The world model the variants think with is a *copy* whose state encoder
(the homogeneous layer) is frozen to the pre-trained one, so an
imagined latent lives in the same space as eps: ``full`` copies the whole
pre-trained SoftGPT, ``sr`` keeps only the encoder and learns the rest from scratch.
"""
from __future__ import annotations

import copy

import numpy as np
import torch
import torch.nn as nn

from softgpt_cli.skeleton.graph import links
from softgpt_cli.world import TOOL_INDEX

ENCODER_MODULES = ("obj_gcn",)
"""SoftGPT's state encoder eps = E(s): frozen in every variant."""


class Perception:
    """Surface cloud (P, 3) -> skeleton, radii, links and eps = E(s) (F,)."""

    def __init__(self, skeleton_model, encoder, device="cpu"):
        self.skeleton_model, self.encoder = skeleton_model.eval(), encoder.eval()
        self.device = torch.device(device)
        self.latent_dim = encoder.latent_dim  # K object nodes x hidden, flat
        self.n_nodes = encoder.config.n_object_nodes

    @classmethod
    def of_model(cls, path, device="cpu", skeleton=None):
        """(Perception, SoftGPT, its checkpoint) of a SoftGPT file and its skeleton model (``skeleton``, else
        the one the model names: worldmodel.model.resolve_skeleton)."""
        from softgpt_cli.skeleton.train import load_skeleton_model
        from softgpt_cli.worldmodel.model import load_softgpt, resolve_skeleton
        softgpt, ck = load_softgpt(path, device)
        return cls(load_skeleton_model(resolve_skeleton(path, ck, skeleton), device), softgpt, device), softgpt, ck

    @torch.no_grad()
    def __call__(self, points: np.ndarray) -> dict[str, np.ndarray]:
        pts = torch.as_tensor(np.asarray(points, np.float32), device=self.device)[None]  # (1, P, 3)
        skeleton, radius = self.skeleton_model.skeletonise(pts)  # (1, K, 3), (1, K)
        link = torch.as_tensor(links(skeleton.cpu().numpy()), device=self.device)  # (1, K): topology prior
        eps = self.encoder.state_embedding(skeleton, radius, link)  # (1, F)
        return {"eps": eps[0].cpu().numpy(), "skeleton": skeleton[0].cpu().numpy(),
                "radius": radius[0].cpu().numpy(), "link": link[0].cpu().numpy().astype(np.int16)}


def freeze_encoder(model) -> None:
    for name in ENCODER_MODULES:
        getattr(model, name).requires_grad_(False)


def world_model_for(variant, pretrained, seed: int):
    """The SoftGPT a variant thinks with: the pre-trained one or one from scratch, encoder frozen."""
    if variant.pretrained:
        model = copy.deepcopy(pretrained)
    else:
        from softgpt_cli.worldmodel.model import SoftGPT
        with torch.random.fork_rng():
            torch.manual_seed(seed)
            model = SoftGPT(pretrained.config).to(next(pretrained.parameters()).device)
        for name in ENCODER_MODULES:
            getattr(model, name).load_state_dict(getattr(pretrained, name).state_dict())
        for name in ("pos_mean", "pos_std", "rad_mean", "rad_std"):
            getattr(model, name).copy_(getattr(pretrained, name))
    freeze_encoder(model)
    return model.train()


class SoftGPTDynamics(nn.Module):
    """A SoftGPT and the env's action semantics, as the agent's LatentDynamics."""

    def __init__(self, model, tool: str, pose_fn):
        super().__init__()
        self.model, self.pose_fn = model, pose_fn
        self.tool_id = TOOL_INDEX[tool]

    def next_pose(self, pose, action):
        return self.pose_fn(pose, action)

    def imagine(self, eps, link, next_pose, memory=None):
        from softgpt_cli.worldmodel.model import Memory

        tool = torch.full(eps.shape[:1], self.tool_id, dtype=torch.long, device=eps.device)
        return self.model.imagine(eps, link, next_pose, tool, history=Memory(None) if memory is None else memory)

    def history(self, eps, link, next_pose):
        """Memory of h real steps (B, h, ...): each step's scene embedding, as imagine extends its
        memory, and the transformer's cache of them (worldmodel.model.Memory); a rollout from it
        continues at position h, as the real window did."""
        from softgpt_cli.worldmodel.model import Memory

        B, h = eps.shape[:2]
        tool = torch.full((B * h,), self.tool_id, dtype=torch.long, device=eps.device)
        # the scene tokens alone: imagine's transformer pass and step head over them would be discarded
        g, _ = self.model.encode_scene(eps.flatten(0, 1), link.flatten(0, 1), next_pose.flatten(0, 1), tool)  # (Bh, H)
        return Memory.of(self.model, g.view(B, h, -1))

    def prefix(self, memory, n: int):
        return memory.prefix(n) if n else None


# ---------------------------------------------------------------- world-model training
def graph_episode(frames: list[dict], poses: list[np.ndarray], contacts: list[bool], tool: str) -> dict:
    """One finished real episode in graph.graph_features layout (what ShiftedDataset reads)."""
    from softgpt_cli.worldmodel.graph import POSE_DIM
    pose = np.zeros((len(poses), POSE_DIM), np.float32)
    pose[:, :len(poses[0])] = np.stack(poses)
    return {"skeleton": np.stack([f["skeleton"] for f in frames]).astype(np.float32),
            "radius": np.stack([f["radius"] for f in frames]).astype(np.float32),
            "link": np.stack([f["link"] for f in frames]).astype(np.int64), "pose": pose,
            "contact": np.asarray(contacts, bool), "tool": np.int64(TOOL_INDEX[tool])}


def train_world_model(model, optimizer, episodes: list[dict], steps: int, batch_size: int,
                      rng: np.random.Generator, pretrain) -> dict[str, float]:
    """``steps`` of pretrain's own ``train_step`` on windows of the run's real episodes.

    ``pretrain`` (a PretrainConfig) gives the loss weights and the clip, as in pre-training.
    """
    from softgpt_cli.worldmodel.graph import ShiftedDataset
    from softgpt_cli.worldmodel.train import train_step
    device = next(model.parameters()).device
    data = ShiftedDataset(episodes, model.config.window, device=device)
    logs: dict[str, float] = {}
    model.train()
    for _ in range(steps):
        idx = torch.as_tensor(rng.integers(0, len(data), batch_size), device=device)
        out = train_step(model, data.batch(idx), optimizer, grad_clip=pretrain.grad_clip,
                         aux_weight=pretrain.aux_weight, node_weight=pretrain.node_weight)
        logs = {f"world_model/{k.split('/')[-1]}": v for k, v in out.items() if k.startswith("losses/")}
    return logs


def return_gap(rollouts, agent, rewards: list[float], goal_eps: np.ndarray) -> dict:
    """Imagined against real H-step returns on one finished real episode (sums over its starts).

    ``rollouts``: the episode's open-loop rollouts from each real state on the real tool poses
    (worldmodel.metrics.OpenLoop, eval mode, as the wm/* columns measure). From each s_t with
    t + H <= T: real sum_k gamma^(k-1) (r_{t+k-1} + eta(eps_{t+k})), what the real steps earn in
    the critic's target; imagined sum_k gamma^(k-1) 2 eta(eps~_{t+k}), what thinking credits the
    same steps (ThinkingSAC.values); reward_model: the imagined formula on the real latents. So
    |imagined - reward_model| is the dynamics' share of the gap and |reward_model - real| the
    reward model's own.
    """
    H, T, z = rollouts.H, len(rewards), rollouts.z
    with torch.no_grad():
        goal = torch.as_tensor(goal_eps, device=z.device)
        eta_real = agent.eta(z[0, 1:T + 1].flatten(-2), goal.expand(T, -1))  # (T,): eta(eps_{t+1})
        eta_pred = torch.zeros(T, H, device=z.device)  # eta(eps~_{t+h}) of the rollout from s_t
        for t, h, pred in rollouts:
            if t + H <= T:
                eta_pred[t, h - 1] = agent.eta(pred[0].flatten(-2), goal)
    disc = agent.gamma ** np.arange(H)
    r = np.asarray(rewards, np.float64)
    e_real, e_pred = eta_real.double().cpu().numpy(), eta_pred.double().cpu().numpy()
    sums = dict.fromkeys(("real", "imagined", "reward_model", "abs_gap", "abs_reward_gap"), 0.0)
    for t in range(T - H + 1):
        real = float(disc @ (r[t:t + H] + e_real[t:t + H]))
        imagined, modelled = float(disc @ (2 * e_pred[t])), float(disc @ (2 * e_real[t:t + H]))
        for k, v in (("real", real), ("imagined", imagined), ("reward_model", modelled),
                     ("abs_gap", abs(imagined - real)), ("abs_reward_gap", abs(modelled - real))):
            sums[k] += v
    return {"think/starts": max(0, T - H + 1), **{f"think/{k}_sum": round(v, 6) for k, v in sums.items()}}


def pose_fn(scenes):
    """The scenes' action -> next-pose mapping as a batched torch function (every scene's is the same)."""
    tool, scale = scenes.call("tool")[0], scenes.call("scale")[0]
    return tool.pose_fn(scale)
