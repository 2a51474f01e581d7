"""The heterogeneous scene graph G(p_{t+1}, s_t, e_t) and the shifted dataset (paper II-A).

Object subgraph: K skeletal nodes (position, radius) with the undirected edges
{(i, link[i])} + reverses. Manipulator nodes: where each tool puts them
(``Tool.graph_nodes``; dual flats have two) with pose features and a one-hot tool type; manipulator-object edges are
fully connected, so they need no storage. Everything is dense and batched: a
fixed K makes a (B, K, K) adjacency cheaper than any sparse format.

The shifted dataset pairs the object state s_t with the *next* pose p_{t+1}
(manipulator nodes shifted right) and asks for s_{t+1}; a window holds L steps,
so L+1 object frames and L next-poses, and starts at any offset in its episode.
"""
from __future__ import annotations

import math

import numpy as np
import torch

from softgpt_cli.world import TOOL_INDEX, TOOLS
from softgpt_cli.worldmodel.config import tool_features

POSE_DIM = max(t.pose_dim for t in TOOLS.values())
"""Dmax: poses are zero-padded to this (position 3, quaternion 4, gap 1)."""
MAX_TOOL_NODES = max(t.n_nodes for t in TOOLS.values())
"""Manipulator node slots per graph; unused slots are masked."""
TOOL_FEATURES = tool_features(len(TOOLS))
"""Per manipulator node: position, quaternion, gap, plate side (-1/0/+1), one-hot tool type
(the paper's four tools; a model's own count is ``SoftGPTConfig.tool_features``)."""


# ---------------------------------------------------------------- object subgraph
def adjacency(link: torch.Tensor) -> torch.Tensor:
    """Symmetric 0/1 adjacency (..., K, K) from link (..., K): edges (i, link[i]) and reverses."""
    K = link.shape[-1]
    A = torch.zeros(*link.shape, K, dtype=torch.float32, device=link.device)  # (..., K, K)
    A.scatter_(-1, link.long().unsqueeze(-1), 1.0)
    A = torch.maximum(A, A.transpose(-1, -2))
    return A * (1 - torch.eye(K, device=link.device))  # a self-link is not an edge


def gcn_norm(A: torch.Tensor) -> torch.Tensor:
    """Kipf-Welling propagation matrix D^-1/2 (A + I) D^-1/2 with D the degrees of A + I."""
    A_hat = A + torch.eye(A.shape[-1], device=A.device)
    d = A_hat.sum(-1).rsqrt()  # (..., K)
    return d.unsqueeze(-1) * A_hat * d.unsqueeze(-2)


def propagation(link: torch.Tensor) -> torch.Tensor:
    """gcn_norm(adjacency(link)) in fewer passes (the hot path): (..., K) -> (..., K, K)."""
    K = link.shape[-1]
    idx = link.long()
    A_hat = torch.zeros(*link.shape, K, dtype=torch.float32, device=link.device)  # (..., K, K)
    A_hat.scatter_(-1, idx.unsqueeze(-1), 1.0)  # i -> link[i]
    A_hat.scatter_(-2, idx.unsqueeze(-2), 1.0)  # link[i] -> i
    A_hat.diagonal(dim1=-2, dim2=-1).fill_(1.0)  # self-loops (a self-link adds nothing more)
    d = A_hat.sum(-1).rsqrt()  # (..., K)
    return A_hat.mul_(d.unsqueeze(-1)).mul_(d.unsqueeze(-2))


# ---------------------------------------------------------------- manipulator nodes
def manipulator_nodes(pose: torch.Tensor, tool_id: torch.Tensor, pos_mean: torch.Tensor,
                      pos_std: torch.Tensor, n_tools: int | None = None,
                      slots: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Manipulator node features (..., M, F) and mask (..., M) from poses (..., Dmax).

    Each tool places its own nodes (``Tool.graph_nodes``: the dual flats one per
    plate, at its inner face); a batch may mix tools. Positions are normalised like
    the object nodes so the encoder sees tool and dough in one frame. ``n_tools`` and
    ``slots`` (M) are the model's one-hot width and node slots (default: the registry's).
    """
    n_tools = len(TOOLS) if n_tools is None else n_tools
    M = MAX_TOOL_NODES if slots is None else slots
    tool_id = tool_id.long()
    lead = pose.shape[:-1]
    centre, side = pose.new_zeros(*lead, M, 3), pose.new_zeros(*lead, M)
    gap = pose.new_zeros(*lead, 1)
    for name, i in TOOL_INDEX.items():
        if i >= n_tools:
            continue
        c, sd = TOOLS[name].graph_nodes(pose)  # (..., n, 3), (n,)
        n = c.shape[-2]
        sel = (tool_id == i).unsqueeze(-1)  # (..., 1)
        centre = torch.where(sel.unsqueeze(-1), torch.nn.functional.pad(c, (0, 0, 0, M - n)), centre)
        side = torch.where(sel, torch.nn.functional.pad(sd, (0, M - n)).expand(*lead, M), side)
        gap = torch.where(sel, TOOLS[name].graph_gap(pose), gap)
    onehot = torch.nn.functional.one_hot(tool_id, n_tools).float()  # (..., n_tools)
    feats = torch.cat([
        (centre - pos_mean) / pos_std,
        pose[..., 3:7].unsqueeze(-2).expand(*lead, M, 4),
        (gap / pos_std.mean()).unsqueeze(-2).expand(*lead, M, 1),
        side.unsqueeze(-1),
        onehot.unsqueeze(-2).expand(*lead, M, n_tools),
    ], -1)  # (..., M, F)
    n_nodes = torch.tensor([TOOLS[name].n_nodes for name in list(TOOL_INDEX)[:n_tools]], device=pose.device)
    mask = torch.arange(M, device=pose.device) < n_nodes[tool_id].unsqueeze(-1)  # (..., M)
    return feats, mask.float()


# ---------------------------------------------------------------- episodes
def graph_features(episode: dict, tool: str) -> dict[str, np.ndarray]:
    """One graph-file episode as the arrays the model reads (pose padded to Dmax)."""
    pose = np.zeros((len(episode["tool_pose"]), POSE_DIM), np.float32)
    pose[:, : episode["tool_pose"].shape[1]] = episode["tool_pose"]
    return {
        "skeleton": np.asarray(episode["skeleton"], np.float32),  # (T+1, K, 3)
        "radius": np.asarray(episode["radius"], np.float32),  # (T+1, K)
        "link": np.asarray(episode["link"], np.int64),  # (T+1, K)
        "pose": pose,  # (T+1, Dmax)
        "contact": np.asarray(episode["contact"], bool),  # (T,)
        "tool": np.int64(TOOL_INDEX[tool]),
    }


def make_batch(skeleton, radius, link, pose, tool, mask=None, contact=None,
               frame_mask=None) -> dict[str, torch.Tensor]:
    """A shifted-dataset batch from sequences of L+1 frames.

    skeleton (B, L+1, K, 3), radius (B, L+1, K), link (B, L+1, K), pose (B, L+1, Dmax or D),
    tool (B,) ids; mask (B, L) marks real steps (default all), frame_mask (B, L+1) real
    frames (default: the first and those after real steps). Step t of the batch is the
    graph G(p_{t+1}, s_t, e_t) with target s_{t+1}.
    """
    skeleton = torch.as_tensor(skeleton, dtype=torch.float32)
    pose = torch.as_tensor(pose, dtype=torch.float32)
    if pose.shape[-1] < POSE_DIM:
        pose = torch.nn.functional.pad(pose, (0, POSE_DIM - pose.shape[-1]))
    B, L1 = skeleton.shape[:2]
    ones = torch.ones(B, L1 - 1, device=skeleton.device)
    out = {
        "skeleton": skeleton,
        "radius": torch.as_tensor(radius, dtype=torch.float32),
        "link": torch.as_tensor(link).long(),
        "next_pose": pose[:, 1:],  # (B, L, Dmax): the manipulator shifted right
        "tool": torch.as_tensor(tool).long(),
        "mask": ones if mask is None else torch.as_tensor(mask, dtype=torch.float32),
        "contact": ones if contact is None else torch.as_tensor(contact, dtype=torch.float32),
    }
    if frame_mask is not None:
        out["frame_mask"] = torch.as_tensor(frame_mask, dtype=torch.float32)
    return out


class ShiftedDataset:
    """Windows of L steps at every offset of a set of episodes, batched by fancy indexing.

    A window may start anywhere from L-1 steps *before* an episode (front padding) to its
    last step, so every real step appears at every position 0..L-1 of the transformer:
    mid-episode frames at position 0 (what a cropped thinking history looks like) and
    early frames at positions past the episode's length (thinking from late in a short
    episode runs past it). Front padding is the first frame with the tool resting at
    its first pose (nothing happens, as before the episode began); end padding repeats
    the last frame. Both are masked out of the loss; the causal transformer sees front
    padding as context only.
    """

    def __init__(self, episodes: list[dict], window: int, device="cpu"):
        if not episodes:
            raise ValueError("no episodes")
        lengths = np.array([len(e["contact"]) for e in episodes])
        self.window = int(window)
        Tmax = int(lengths.max())
        pad = lambda a: np.concatenate([a, np.repeat(a[-1:], Tmax + 1 - len(a), 0)])  # noqa: E731
        stack = lambda k: torch.as_tensor(np.stack([pad(e[k]) for e in episodes])).to(device)  # noqa: E731
        self.skeleton, self.radius = stack("skeleton"), stack("radius")  # (E, Tmax+1, K, 3), (E, Tmax+1, K)
        self.link, self.pose = stack("link"), stack("pose")  # (E, Tmax+1, K), (E, Tmax+1, Dmax)
        self.contact = torch.as_tensor(np.stack([np.pad(e["contact"], (0, Tmax - len(e["contact"])))
                                                 for e in episodes])).float().to(device)  # (E, Tmax)
        self.tool = torch.as_tensor(np.array([e["tool"] for e in episodes])).to(device)  # (E,)
        self.lengths = torch.as_tensor(lengths).to(device)
        starts = [(e, s) for e, T in enumerate(lengths) for s in range(1 - self.window, int(T))]
        self.index = torch.as_tensor(np.array(starts)).to(device)  # (N, 2): episode, first step (< 0: padded)
        self.n_graphs = int(lengths.sum())

    def __len__(self) -> int:
        return len(self.index)

    def batch(self, idx: torch.Tensor) -> dict[str, torch.Tensor]:
        """Windows idx (B,) -> a make_batch dict with L+1 frames each."""
        e, s = self.index[idx].unbind(-1)  # (B,), (B,)
        L, T = self.window, self.lengths[e].unsqueeze(1)  # T (B, 1)
        rel = s.unsqueeze(1) + torch.arange(L + 1, device=s.device)  # (B, L+1): episode frame per position
        steps = rel[:, :-1]  # (B, L): step j goes from frame j to j+1
        mask = ((steps >= 0) & (steps < T)).float()
        frame_mask = ((rel >= 0) & (rel <= T)).float()
        frames = torch.minimum(rel.clamp_min(0), T)  # (B, L+1): clamped to the first and last frame
        E = e.unsqueeze(1)
        return make_batch(self.skeleton[E, frames], self.radius[E, frames], self.link[E, frames],
                          self.pose[E, frames], self.tool[e], mask,
                          self.contact[E, steps.clamp(0, self.contact.shape[1] - 1)] * mask, frame_mask)


def feature_stats(episodes: list[dict]) -> dict[str, torch.Tensor]:
    """Normalisation of node features from training episodes: per-axis position, radius."""
    pos = np.concatenate([e["skeleton"].reshape(-1, 3) for e in episodes])
    rad = np.concatenate([e["radius"].reshape(-1) for e in episodes])
    return {"pos_mean": torch.tensor(pos.mean(0)), "pos_std": torch.tensor(pos.std(0) + 1e-6),
            "rad_mean": torch.tensor(rad.mean()), "rad_std": torch.tensor(rad.std() + 1e-6)}


# ---------------------------------------------------------------- augmentation
AXIS_XZ = 0.5
"""The vertical axis the scene turns about: x = z = 0.5, the centre of the tool workspace and of the
start shapes (``tools.base.WORKSPACE_XZ``)."""


def scene_symmetry(batch: dict[str, torch.Tensor], mode: str, generator: torch.Generator) -> dict:
    """The batch with each window's dough and tool moved by one random symmetry of the scene.

    Skeletal points and tool positions turn (and mirror) together about the vertical axis through
    (0.5, 0.5); the tool's quaternion turns with them (a mirror conjugates it: (w, x, y, z) ->
    (w, x, -y, -z), then the turn multiplies from the left), kept with w >= 0 like the recorded
    poses. Radii, links, masks and contact do not change: a mirrored or turned window is one the
    physics could have produced (every tool is symmetric under the mirror; the dual flats' two
    plates swap sides). ``mode`` is one of ``config.AUGMENTATIONS``; "none" returns the batch as is.
    The draws come from ``generator`` (CPU) and move to the batch's device.
    """
    if mode == "none":
        return batch
    from softgpt_cli import quat
    B, dev = batch["skeleton"].shape[0], batch["skeleton"].device
    if mode == "d4":
        theta = torch.randint(4, (B,), generator=generator).float() * (math.pi / 2)
    else:
        theta = torch.rand(B, generator=generator) * (2 * math.pi)
    mirror = (torch.rand(B, generator=generator) < 0.5).to(dev)  # (B,)
    theta = theta.to(dev)
    c, s = theta.cos(), theta.sin()

    def turn(p):  # (B, ..., 3) world positions -> turned; R_y(theta) [[c, 0, s], [0, 1, 0], [-s, 0, c]]
        shape = (B,) + (1,) * (p.dim() - 2)
        u = p[..., 0] - AXIS_XZ
        u = torch.where(mirror.view(shape), -u, u)
        v = p[..., 2] - AXIS_XZ
        cb, sb = c.view(shape), s.view(shape)
        return torch.stack([AXIS_XZ + cb * u + sb * v, p[..., 1], AXIS_XZ - sb * u + cb * v], -1)

    pose = batch["next_pose"]  # (B, L, Dmax): position, quaternion, extra numbers
    q = pose[..., 3:7]
    q = torch.where(mirror.view(B, 1, 1), q * q.new_tensor([1.0, 1.0, -1.0, -1.0]), q)
    half, zero = theta / 2, torch.zeros_like(theta)
    q_turn = torch.stack([half.cos(), zero, half.sin(), zero], -1)  # (B, 4) about y
    q = quat.qmul(q_turn.unsqueeze(1).expand_as(q), q)
    q = torch.where(q[..., :1] < 0, -q, q)
    out = dict(batch)
    out["skeleton"] = turn(batch["skeleton"])
    out["next_pose"] = torch.cat([turn(pose[..., :3]), q, pose[..., 7:]], -1)
    return out
