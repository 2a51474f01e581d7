"""SoftGPT: heterogeneous graph encoder + bare GPT-2 over the shifted graph sequence (paper II-A).

Reads top-down in the order of the architecture: graph layers -> transformer
block -> the world model and its verbs -> the key/value :class:`Memory` that
thinking reuses -> checkpoint load. Its config is worldmodel/config.py.

The latent state (eps = E(s), what the policy acts on) is the K object node
embeddings of size ``hidden`` (the paper's "embedding object features" that enter
between the two graph layers), exposed flat as K x hidden numbers. The
heterogeneous layer reads them for a real state and for an imagined one alike, so a
thinking step eps~_{t+1} = SoftGPT(eps_t, p_{t+1}) skips the homogeneous layer
exactly as in the paper's encoder figure (right half). The transformer runs over
one pooled token per graph (its cost does not grow with K); a per-node head turns
its output and each node's scene embedding into that node's change.
"""
from __future__ import annotations

import math
from dataclasses import asdict
from pathlib import Path

import torch
import torch.nn as nn
import torch.nn.functional as F

from softgpt_cli.worldmodel.config import SoftGPTConfig  # noqa: F401 (the model's config, imported from here too)
from softgpt_cli.worldmodel.graph import manipulator_nodes, propagation

CHECKPOINT_KIND = "softgpt-world-model"
"""The "kind" entry of a SoftGPT checkpoint (pretrain's output)."""


# ---------------------------------------------------------------- graph layers
class GCNLayer(nn.Module):
    """Homogeneous GCN layer (Kipf & Welling) with a linear self term: relu(P X W + b) + X W_s.

    P = D^-1/2 (A+I) D^-1/2. The self term keeps each node's own features linearly
    readable from its embedding (P alone blurs a node with its neighbours), which is
    what lets a per-node decoder reconstruct the skeleton to well below one step of change.
    """

    def __init__(self, n_in: int, n_out: int):
        super().__init__()
        self.lin = nn.Linear(n_in, n_out)
        self.self_lin = nn.Linear(n_in, n_out, bias=False)

    def forward(self, x, P):
        # x (N, K, F), P (N, K, K) -> (N, K, H)
        return F.relu(P @ self.lin(x)) + self.self_lin(x)


class HeteroGCNLayer(nn.Module):
    """Heterogeneous GCN layer on the scene graph: one weight per edge type, summed per node type.

    Edge types: object-object (skeleton links, Kipf-Welling with self-loops),
    manipulator->object and object->manipulator (fully connected, normalised by
    1/sqrt(deg_src deg_dst) = 1/sqrt(K M)), and a manipulator self-loop.
    """

    def __init__(self, hidden: int, tool_features: int):
        super().__init__()
        self.obj_obj = nn.Linear(hidden, hidden)
        self.tool_obj = nn.Linear(tool_features, hidden, bias=False)
        self.obj_tool = nn.Linear(hidden, hidden, bias=False)
        self.tool_self = nn.Linear(tool_features, hidden)

    def forward(self, obj, P, tool, tmask):
        # obj (N, K, H), P (N, K, K), tool (N, M, Ft), tmask (N, M)
        K = obj.shape[1]
        c = (K * tmask.sum(-1, keepdim=True)).rsqrt().unsqueeze(-1)  # (N, 1, 1)
        from_tools = (self.tool_obj(tool) * tmask.unsqueeze(-1)).sum(1, keepdim=True)  # (N, 1, H)
        from_objs = self.obj_tool(obj).sum(1, keepdim=True)  # (N, 1, H)
        obj = F.relu(P @ self.obj_obj(obj) + c * from_tools)  # (N, K, H)
        tool = F.relu(self.tool_self(tool) + c * from_objs)  # (N, M, H)
        return obj, tool


# ---------------------------------------------------------------- transformer (nanoGPT)
class CausalSelfAttention(nn.Module):
    def __init__(self, C: int, n_head: int, dropout: float = 0.0):
        super().__init__()
        assert C % n_head == 0, "hidden must be divisible by heads"
        self.n_head = n_head
        self.c_attn = nn.Linear(C, 3 * C)
        self.c_proj = nn.Linear(C, C)
        self.dropout = dropout
        self.resid_drop = nn.Dropout(dropout)

    def forward(self, x, past=None):
        """Attention of tokens x (B, T, C); with ``past`` ((B, nh, T', hs) keys and values of the
        T' tokens before them), x's tokens attend to those too. Returns (out, (keys, values) of
        past and x's tokens): what a later call takes as its ``past``."""
        B, T, C = x.shape
        q, k, v = self.c_attn(x).split(C, dim=2)
        q, k, v = (z.view(B, T, self.n_head, C // self.n_head).transpose(1, 2) for z in (q, k, v))  # (B, nh, T, hs)
        mask = None
        if past is not None:
            k, v = torch.cat([past[0], k], 2), torch.cat([past[1], v], 2)
            if T > 1:  # the new tokens among themselves causally, every past token to all
                mask = torch.ones(T, k.shape[2], dtype=torch.bool, device=x.device).tril(k.shape[2] - T)
        y = F.scaled_dot_product_attention(q, k, v, attn_mask=mask, is_causal=past is None,
                                           dropout_p=self.dropout if self.training else 0.0)  # (B, nh, T, hs)
        return self.resid_drop(self.c_proj(y.transpose(1, 2).contiguous().view(B, T, C))), (k, v)  # (B, T, C)


class MLP(nn.Module):
    def __init__(self, C: int, dropout: float = 0.0):
        super().__init__()
        self.c_fc = nn.Linear(C, 4 * C)
        self.c_proj = nn.Linear(4 * C, C)
        self.drop = nn.Dropout(dropout)

    def forward(self, x):
        return self.drop(self.c_proj(F.gelu(self.c_fc(x))))


class Block(nn.Module):
    """Pre-norm GPT-2 block."""

    def __init__(self, C: int, n_head: int, dropout: float = 0.0):
        super().__init__()
        self.ln_1 = nn.LayerNorm(C)
        self.attn = CausalSelfAttention(C, n_head, dropout)
        self.ln_2 = nn.LayerNorm(C)
        self.mlp = MLP(C, dropout)

    def forward(self, x, past=None):
        """(out, keys and values): see CausalSelfAttention.forward."""
        a, kv = self.attn(self.ln_1(x), past)
        x = x + a
        return x + self.mlp(self.ln_2(x)), kv


# ---------------------------------------------------------------- config
# SoftGPTConfig lives in worldmodel/config.py (torch-free: recipes hold it as pretrain.model).


def chamfer(a: torch.Tensor, b: torch.Tensor, squared: bool = False) -> torch.Tensor:
    """Symmetric Chamfer distance between node sets a (..., K, F) and b (..., K', F) -> (...); b's
    leading dims broadcast to a's (one goal against many samples).

    Mean nearest-neighbour distance both ways; ``squared`` uses squared distances (the
    smooth training loss), otherwise L2 distances (the metric, in the inputs' units).
    """
    lead, (K, C), K2 = a.shape[:-2], a.shape[-2:], b.shape[-2]
    b = b.expand(*lead, K2, C)
    a, b = a.reshape(-1, K, C), b.reshape(-1, K2, C)  # (N, K, C), (N, K', C)
    sq = a.pow(2).sum(-1, keepdim=True) + b.pow(2).sum(-1).unsqueeze(-2)  # (N, K, K')
    d = torch.baddbmm(sq, a, b.transpose(-1, -2), alpha=-2).view(*lead, K, K2)  # |a|^2 + |b|^2 - 2ab
    if not squared:
        d = d.clamp_min(1e-12).sqrt()
    # min(...).values, not amin: the same minima, and with its backward (a scatter to the one
    # index) the loss's forward and backward take ~0.6x the time of amin's (ties are measure zero)
    return d.min(-1).values.mean(-1) + d.min(-2).values.mean(-1)


def _window_moments(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and mean square over steps and nodes of each window's latents (B, L, K, H) -> (B, H)
    each, over a view (B, L*K, H) (a view when each window's frames are contiguous): ~20x faster
    on CPU than ``x.var(dim=(1, 2))``'s strided reduction, and in float32 exact enough for
    latents of order one."""
    v = x.reshape(x.shape[0], -1, x.shape[-1])
    return v.mean(1), (v * v).mean(1)


# ---------------------------------------------------------------- the world model
class SoftGPT(nn.Module):
    """The goal-agnostic world model: encode, think (imagine), decode."""

    def __init__(self, config: SoftGPTConfig):
        super().__init__()
        self.config = c = config
        H = c.hidden
        # encoder: homogeneous layer -> per-node latent -> heterogeneous layer with the tool
        self.obj_gcn = GCNLayer(c.object_features, H)
        self.scene_gcn = HeteroGCNLayer(H, c.tool_features)
        self.scene_readout = nn.Linear(2 * H, H)  # [mean objects, mean tools] -> the graph's token
        # bare GPT-2: learned positions, blocks, final norm
        self.wpe = nn.Embedding(c.window, H)
        self.h = nn.ModuleList(Block(H, c.heads, c.dropout) for _ in range(c.layers))
        self.ln_f = nn.LayerNorm(H)
        # per-node head: (scene node embedding, transformer output) -> change of that node's latent;
        # the last layer is zero at init, so the untrained model is persistence exactly
        self.head_node = nn.Linear(H, H)
        self.head_ctx = nn.Linear(H, H, bias=False)
        self.head_out = nn.Linear(H, H)
        nn.init.zeros_(self.head_out.weight)
        nn.init.zeros_(self.head_out.bias)
        # anti-collapse decoder, per node: latent node -> (position, radius); a prediction is read as
        # a change from the real state it came from (decode_prediction, config.residual_decoder)
        self.decoder = nn.Sequential(nn.Linear(H, c.decoder_hidden), nn.GELU(),
                                     nn.Linear(c.decoder_hidden, c.object_features))
        # feature normalisation, set from the training data (set_feature_stats), saved with the weights
        self.register_buffer("pos_mean", torch.full((3,), 0.5))
        self.register_buffer("pos_std", torch.full((3,), 0.1))
        self.register_buffer("rad_mean", torch.tensor(0.05))
        self.register_buffer("rad_std", torch.tensor(0.02))
        for mod in [self.wpe, *self.h]:
            mod.apply(self._init_gpt)
        for name, p in self.h.named_parameters():
            if name.endswith("c_proj.weight"):  # GPT-2's scaled init of residual projections
                nn.init.normal_(p, 0.0, 0.02 / math.sqrt(2 * c.layers))

    @staticmethod
    def _init_gpt(m):
        if isinstance(m, (nn.Linear, nn.Embedding)):
            nn.init.normal_(m.weight, 0.0, 0.02)
            if getattr(m, "bias", None) is not None:
                nn.init.zeros_(m.bias)

    @property
    def latent_dim(self) -> int:
        """Size of the flat latent eps = E(s): K object nodes x hidden."""
        return self.config.n_object_nodes * self.config.hidden

    def set_feature_stats(self, stats: dict[str, torch.Tensor]) -> None:
        """Adopt normalisation statistics (graph.feature_stats) of the training data."""
        for k, v in stats.items():
            getattr(self, k).copy_(v)

    # -------------------------------------------------------- encoder verbs
    def object_features(self, skeleton, radius):
        """Normalised object node features (..., K, 4) from positions (..., K, 3) and radii (..., K)."""
        return torch.cat([(skeleton - self.pos_mean) / self.pos_std,
                          ((radius - self.rad_mean) / self.rad_std).unsqueeze(-1)], -1)

    def nodes(self, latent):
        """A flat latent (..., K*H) as object node embeddings (..., K, H) (a view; nodes pass through)."""
        if latent.shape[-1] == self.config.hidden and latent.dim() >= 2 \
                and latent.shape[-2] == self.config.n_object_nodes:
            return latent
        return latent.unflatten(-1, (self.config.n_object_nodes, self.config.hidden))

    def state_embedding(self, skeleton, radius, link):
        """eps = E(s) (..., K*H): the object node embeddings, flat."""
        return self.encode_objects(skeleton, radius, link).flatten(-2)

    def encode_objects(self, skeleton, radius, link):
        """Object node embeddings (..., K, H): the homogeneous layer's output."""
        K = skeleton.shape[-2]
        return self._embed(skeleton, radius, propagation(link.reshape(-1, K)))

    def _embed(self, skeleton, radius, P):
        lead, K = skeleton.shape[:-2], skeleton.shape[-2]
        x = self.object_features(skeleton, radius).reshape(-1, K, self.config.object_features)  # (N, K, 4)
        # no LayerNorm: per node it would remove the embedding's mean and scale, two of the
        # four numbers a node carries (the decoder floor was 2-3x higher with it)
        return self.obj_gcn(x, P).view(*lead, K, -1)  # (..., K, H)

    def encode_scene(self, obj_emb, link, pose, tool_id):
        """Graph token E(p, s) (..., H) and scene node embeddings (..., K, H) of object embeddings
        (..., K, H) (or a flat latent) with tool pose (..., Dmax)."""
        obj_emb = self.nodes(obj_emb)
        K = obj_emb.shape[-2]
        return self._scene(obj_emb, propagation(link.reshape(-1, K)), pose, tool_id)

    def _scene(self, obj_emb, P, pose, tool_id):
        lead, (K, H) = obj_emb.shape[:-2], obj_emb.shape[-2:]
        if pose.shape[-1] < self.config.pose_dim:
            pose = F.pad(pose, (0, self.config.pose_dim - pose.shape[-1]))
        tool_id = torch.as_tensor(tool_id, device=obj_emb.device).expand(lead)
        tool, tmask = manipulator_nodes(pose.reshape(-1, pose.shape[-1]), tool_id.reshape(-1), self.pos_mean,
                                        self.pos_std, self.config.n_tools, self.config.tool_nodes)  # (N, M, Ft), (N, M)
        obj, tool = self.scene_gcn(obj_emb.reshape(-1, K, H), P, tool, tmask)  # (N, K, H), (N, M, H)
        tool_mean = (tool * tmask.unsqueeze(-1)).sum(1) / tmask.sum(1, keepdim=True)  # (N, H)
        g = self.scene_readout(torch.cat([obj.mean(1), tool_mean], -1))  # (N, H)
        return g.view(*lead, H), obj.view(*lead, K, H)

    # -------------------------------------------------------- dynamics verbs
    def transformer(self, seq):
        """GPT-2 over graph tokens (B, T, H) -> context (B, T, H), causal."""
        return self.transformer_cached(seq)[0]

    def transformer_cached(self, seq, past: list | None = None):
        """GPT-2 over graph tokens (B, T, H) that follow the tokens whose per-layer keys and values
        ``past`` holds (None: none) -> (context (B, T, H), keys and values of all of them).

        The same context as ``transformer`` over the whole sequence (causal attention: a token's
        keys and values do not depend on later tokens), at the cost of the new tokens only; what
        thinking uses to extend a rollout one imagined step at a time (:class:`Memory`).
        """
        T0 = 0 if past is None else past[0][0].shape[2]
        T = T0 + seq.shape[1]
        assert T <= self.config.window, f"sequence of {T} graphs exceeds the window {self.config.window}"
        x = seq + self.wpe(torch.arange(T0, T, device=seq.device))  # (B, T - T0, H)
        present = []
        for i, block in enumerate(self.h):
            x, kv = block(x, None if past is None else past[i])
            present.append(kv)
        return self.ln_f(x), present

    def step(self, state, scene_nodes, context):
        """eps~_{t+1} (..., K, H) = eps_t + head(scene node embeddings, transformer context (..., H))."""
        u = self.head_node(scene_nodes) + self.head_ctx(context).unsqueeze(-2)  # (..., K, H)
        return state + self.head_out(F.gelu(u))

    def next(self, state, seq, scene_nodes):
        """Predicted next latents (B, T, K, H) from latents (B, T, K, H), graph tokens E(p_{t+1}, s_t)
        (B, T, H) and scene node embeddings (B, T, K, H)."""
        return self.step(state, scene_nodes, self.transformer(seq))

    def imagine(self, state, link, next_pose, tool_id, history=None):
        """One thinking step eps~_{t+1} = SoftGPT(eps_t, p_{t+1}), skipping the homogeneous layer.

        state: a latent (B, K*H) (from state_embedding or a previous imagine) or object
        embeddings (B, K, H); link (B, K); next_pose (B, D); tool_id (B,) or int;
        history: graph tokens of earlier steps (B, T', H) or None.
        Returns (next latent in the layout of ``state``, history extended by this step and
        cropped to the window) so the prediction can be fed straight back in.
        """
        z = self.nodes(state)  # (B, K, H)
        g, obj = self.encode_scene(z, link, next_pose, tool_id)  # (B, H), (B, K, H)
        if isinstance(history, Memory):
            ctx, history = history.extend(self, g)
            return self.step(z, obj, ctx).reshape(state.shape), history
        seq = g.unsqueeze(1) if history is None else torch.cat([history, g.unsqueeze(1)], 1)[:, -self.config.window:]
        nxt = self.step(z, obj, self.transformer(seq)[:, -1])  # (B, K, H)
        return nxt.reshape(state.shape), seq

    def decode(self, latent):
        """Skeleton (..., K, 3) and radii (..., K) of a latent (..., K*H) or (..., K, H), in dough units."""
        x = self.decoder(self.nodes(latent))
        return x[..., :3] * self.pos_std + self.pos_mean, x[..., 3] * self.rad_std + self.rad_mean

    def decode_prediction(self, pred, latent, skeleton, radius):
        """Skeleton (..., K, 3) and radii (..., K) of a predicted latent, rolled out from the real state
        (its latent E(s_t), skeleton (..., K, 3), radii (..., K)), in dough units.

        With ``config.residual_decoder``: the real skeleton plus the decoded change
        decoder(pred) - decoder(E(s_t)), so a latent that did not change decodes to the real
        skeleton exactly and the decoder's own error cancels where it is the same for both;
        otherwise ``decode(pred)`` (models written before the field).
        """
        if not self.config.residual_decoder:
            return self.decode(pred)
        d = self.decoder(self.nodes(pred)) - self.decoder(self.nodes(latent))  # (..., K, 4): normalised change
        return skeleton + d[..., :3] * self.pos_std, radius + d[..., 3] * self.rad_std

    # -------------------------------------------------------- training loss
    def forward(self, batch, aux_weight: float = 1.0, node_weight: float = 1.0):
        """World-model loss of a graph.make_batch batch -> (loss, logs of detached scalars).

        latent: MSE of the predicted eps~_{t+1} against E(s_{t+1}) (stop-gradient target), divided by
        the variance of the window's targets.
        recon / pred_skeleton: decoder loss of E(s_t) against s_t and of the prediction
        against s_{t+1} (decoded as decode_prediction does: with ``residual_decoder``, s_t plus
        the decoded change), on normalised (position, radius) nodes: squared Chamfer plus
        ``node_weight`` x the node-matched squared error (Point2Skeleton's slots keep their
        order). These keep the encoder from collapsing to a constant, which would zero
        the latent term on its own.
        """
        B, L1, K = batch["link"].shape
        P = propagation(batch["link"].reshape(-1, K)).view(B, L1, K, K)  # once for both layers
        z_all = self._embed(batch["skeleton"], batch["radius"], P.flatten(0, 1))  # (B, L+1, K, H)
        z, target = z_all[:, :-1], z_all[:, 1:].detach()
        g, obj = self._scene(z, P[:, :-1].flatten(0, 1), batch["next_pose"], batch["tool"].unsqueeze(1))
        pred = self.next(z, g, obj)  # (B, L, K, H)
        mask = batch["mask"]  # (B, L)
        # every term is a mean over windows of a per-window mean, so a batch split across DDP
        # ranks averages to the same loss whatever each window's share of padding
        n = mask.sum(1).clamp_min(1)  # (B,) real steps per window
        # relative to the targets' spread, so shrinking the latent cannot lower it (no collapse by scale)
        m1, m2 = _window_moments(target)
        spread = (m2 - m1 * m1).clamp_min(0).mean(-1).clamp_min(1e-8)  # (B,): per-window variance, mean over channels
        latent = ((((pred - target) ** 2).mean((-1, -2)) * mask).sum(1) / n / spread).mean()
        truth = self.object_features(batch["skeleton"], batch["radius"])  # (B, L+1, K, 4)

        def node_loss(x, true):  # (B, T, K, 4) decoded and true nodes -> (B, T)
            return chamfer(x, true, squared=True) + node_weight * (x - true).pow(2).sum(-1).mean(-1)
        frame_mask = batch.get("frame_mask")  # (B, L+1): real frames (front padding is not)
        if frame_mask is None:
            frame_mask = torch.cat([torch.ones_like(mask[:, :1]), mask], 1)
        decoded = self.decoder(z_all)  # (B, L+1, K, 4)
        per_frame = node_loss(decoded, truth)  # (B, L+1): E(s_t) against s_t
        recon = ((per_frame * frame_mask).sum(1) / frame_mask.sum(1).clamp_min(1)).mean()
        x = self.decoder(pred)  # (B, L, K, 4)
        if self.config.residual_decoder:  # s_t plus the decoded change: exactly s_t where nothing changes
            x = truth[:, :-1] + (x - decoded[:, :-1])
        per_step = node_loss(x, truth[:, 1:])  # (B, L): prediction against s_{t+1}
        pred_skel = ((per_step * mask).sum(1) / n).mean()
        loss = latent + aux_weight * (recon + pred_skel)
        with torch.no_grad():  # a collapse monitor: std of each channel over all windows, steps and nodes
            m1, m2 = (m.mean(0) for m in _window_moments(z))
            latent_std = (m2 - m1 * m1).clamp_min(0).sqrt().mean()
        logs = {"losses/latent": latent, "losses/recon": recon, "losses/pred_skeleton": pred_skel,
                "losses/total": loss, "stats/latent_std": latent_std}
        return loss, {k: v.detach() for k, v in logs.items()}


# ---------------------------------------------------------------- checkpoint
class Memory:
    """What ``imagine`` remembers of a rollout: the graph tokens so far (B, T, H) and, while they
    fit the window, the transformer's per-layer keys and values of them, so each imagined step
    costs one token's pass instead of the whole sequence's (the same context to float rounding).
    Past the window the sequence is cropped, positions shift and the cache is dropped: those
    steps pass the whole cropped sequence, as ``imagine`` with a token history does."""

    def __init__(self, tokens, kv: list | None = None):
        self.tokens, self.kv = tokens, kv

    @classmethod
    def of(cls, model: "SoftGPT", tokens) -> "Memory":
        """The memory of real graph tokens (B, T, H) (None or T = 0: an empty one)."""
        if tokens is None or tokens.shape[1] == 0:
            return cls(None)
        return cls(tokens, model.transformer_cached(tokens)[1] if tokens.shape[1] <= model.config.window else None)

    def prefix(self, n: int) -> "Memory":
        """The memory of the first ``n`` tokens (causal: their cache is the first n entries)."""
        if n == 0:
            return Memory(None)
        kv = None if self.kv is None else [(k[:, :, :n], v[:, :, :n]) for k, v in self.kv]
        return Memory(self.tokens[:, :n], kv)

    def extend(self, model: "SoftGPT", g) -> tuple:
        """(context of the new token g (B, H), the memory with it)."""
        tokens = g.unsqueeze(1) if self.tokens is None else torch.cat([self.tokens, g.unsqueeze(1)], 1)
        if tokens.shape[1] <= model.config.window and (self.kv is not None or self.tokens is None):
            ctx, kv = model.transformer_cached(g.unsqueeze(1), self.kv)
            return ctx[:, -1], Memory(tokens, kv)
        tokens = tokens[:, -model.config.window:]
        return model.transformer(tokens)[:, -1], Memory(tokens, None)


def load_softgpt(path: str | Path, device="cpu") -> tuple[SoftGPT, dict]:
    """Rebuild the model from a checkpoint's config and weights -> (model in eval mode, ckpt dict)."""
    from softgpt_cli.checkpoint import load_checkpoint
    from softgpt_cli.errors import UserError
    # None: files from before the kind was recorded (a skeleton model or a policy has its own kind)
    ckpt = load_checkpoint(path, "SoftGPT checkpoint", kind=(CHECKPOINT_KIND, None),
                           keys=("model_config", "model"), hint="run softgpt pretrain first", device=device)
    if "pool_proj.weight" in ckpt["model"]:
        raise UserError(f"{str(path)!r} is a SoftGPT with the old pooled 32-number latent; this version's "
                        f"latent is per node (worldmodel/README.md): run softgpt pretrain again")
    mc = dict(ckpt["model_config"])
    mc.setdefault("residual_decoder", False)  # written before the field: the decoder read a prediction alone
    try:
        model = SoftGPT(SoftGPTConfig(**mc)).to(device)
        model.load_state_dict(ckpt["model"])
    except (TypeError, RuntimeError) as e:  # unknown config keys, or weights of another shape
        raise UserError(f"{str(path)!r} holds a SoftGPT this softgpt cannot rebuild "
                        f"({str(e).splitlines()[0]}); run softgpt pretrain again") from None
    return model.eval(), ckpt


def resolve_skeleton(model_path: Path, model_ckpt: dict, skeleton_path: Path | None) -> Path:
    """The visual model: the one given, else the one the SoftGPT's graph files were made with.

    Each graph file records its skeleton model among its parents (skeletonise); a
    graph file that has moved is looked for beside the SoftGPT checkpoint, and a
    model file beside its graph file (GRAPHS.skel.pt, skeletonise's default).
    """
    import json

    from softgpt_cli import dataformat as fmt
    from softgpt_cli.errors import UserError
    if skeleton_path is not None:
        if not Path(skeleton_path).is_file():
            raise UserError(f"skeleton model {str(skeleton_path)!r} does not exist")
        return Path(skeleton_path)
    if model_ckpt.get("skeleton_model"):  # a shipped model names its own, beside it (worldmodel/shipped.py)
        path = Path(model_path).parent / model_ckpt["skeleton_model"]
        if not path.is_file():
            raise UserError(f"{str(model_path)!r} was shipped with the skeleton model {path.name}, which is not "
                            f"beside it; put it back or pass --skeleton-model PATH")
        want = model_ckpt.get("skeleton_model_sha256")
        if want and fmt.file_sha256(path) != want:
            raise UserError(f"{str(path)!r} is not the skeleton model {Path(model_path).name} was trained with "
                            f"(its sha256 differs from the one recorded); restore it or pass --skeleton-model")
        return path
    candidates: list[Path] = []
    for d in model_ckpt.get("dataset_hashes", []):
        g = Path(d["path"] if isinstance(d, dict) else d)
        g = g if g.is_file() else model_path.parent / g.name
        if g.is_file():
            try:
                with fmt.open_dataset(g, "graph") as ds:
                    candidates += [Path(p["path"]) for p in json.loads(ds.attrs.get("parents", "[]"))
                                   if str(p["path"]).endswith(".pt")]
            except UserError:
                pass
        candidates.append(g.with_name(g.stem + ".skel.pt"))
    for c in candidates:
        for cand in (c, model_path.parent / c.name):
            if cand.is_file():
                return cand
    raise UserError(f"no skeleton model found for {str(model_path)!r} (none recorded by its graph files or "
                    f"beside them); pass --skeleton-model PATH, the GRAPHS.skel.pt that softgpt skeletonise "
                    f"writes beside its output")


def model_record(model: SoftGPT) -> dict:
    """The model part of a checkpoint dict."""
    return {"kind": CHECKPOINT_KIND, "model_config": asdict(model.config), "model": model.state_dict()}
