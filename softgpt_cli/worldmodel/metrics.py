"""Does SoftGPT know dynamics? Open-loop rollouts on held-out episodes against persistence.

For every start step t of every held-out episode, the model sees the real graphs
up to G(p_{t+1}, s_t) and predicts eps~_{t+1}; for h = 2..H it feeds its own
prediction back (thinking: the predicted node latents + the real next pose, the last real
skeleton links) and predicts eps~_{t+h}. Errors at h = 1 and h = H are compared
with persistence ("nothing changes": eps_t, s_t), only over rollouts in which the
tool touches the dough, since elsewhere persistence is right by construction.

Latent error: mean squared difference per latent number (K nodes x hidden). Skeleton error: Chamfer
(L2, dough units) between the predicted and the true skeleton, each node as
(position, radius); the prediction is decoded as ``SoftGPT.decode_prediction`` does (with the
residual decoder: s_t plus the decoded change, so a prediction of no change is persistence
exactly). ``persistence`` is the true s_t, ``persistence_decoded`` the decoded E(s_t) and
``recon_floor`` the decoder's error on E(s_{t+h}): what reading a latent alone costs (the
floor the residual decoder removes).

``rollout_totals`` sums the errors over a set of episodes and ``summarise`` turns totals (of one
set, or of several added up: a file evaluated in chunks, cells into the whole) into the metrics.
"""
from __future__ import annotations

import torch

from softgpt_cli.common import evaluating, evenly_spaced
from softgpt_cli.worldmodel.graph import ShiftedDataset
from softgpt_cli.worldmodel.model import SoftGPT, chamfer


def _nodes(skeleton, radius):
    return torch.cat([skeleton, radius.unsqueeze(-1)], -1)  # (..., K, 4)


def rollout_metrics(model: SoftGPT, data: ShiftedDataset, horizon: int) -> dict:
    """1-step and H-step open-loop errors with their persistence baselines (flat dict of floats)."""
    return summarise([rollout_totals(model, data, horizon)])


class OpenLoop:
    """The open-loop rollouts of a set of episodes (what thinking does, on real tool poses), with the
    model in eval mode and no gradients.

    ``z`` (E, T+1, K, H) holds the real latents; iterating yields ``(t, h, eps~_{t+h})`` (E, K, H)
    for every start t and h = 1..H with t + h within the padded episodes, in order of t then h.
    With ``keep`` the first pass keeps them and later passes replay them, so that several measures
    of one episode (finetune's wm/* and think/* columns) share one rollout; without it a pass
    holds one step at a time (a large evaluation)."""

    def __init__(self, model: SoftGPT, data: ShiftedDataset, horizon: int, keep: bool = False):
        self.model, self.data, self.keep, self._kept = model, data, keep, None
        self.H = max(1, min(horizon, model.config.window))
        with evaluating(model), torch.no_grad():
            self.z = model.encode_objects(data.skeleton, data.radius, data.link)  # (E, T+1, K, H): the latents
            self.g_real, self.obj_real = model.encode_scene(self.z[:, :-1], data.link[:, :-1], data.pose[:, 1:],
                                                            data.tool.unsqueeze(1))  # (E, T, H), (E, T, K, H)

    def __iter__(self):
        if self._kept is not None:
            yield from self._kept
            return
        kept = []
        model, link, pose, tool, z = self.model, self.data.link, self.data.pose, self.data.tool, self.z
        W, H, T1 = model.config.window, self.H, z.shape[1]
        with evaluating(model), torch.no_grad():
            for t in range(T1 - 1):
                c0 = max(0, t + H - W)
                seq = self.g_real[:, c0:t + 1]  # (E, t+1-c0, H): the real history up to G(p_{t+1}, s_t)
                pred = model.step(z[:, t], self.obj_real[:, t], model.transformer(seq)[:, -1])  # eps~_{t+1}
                for h in range(1, H + 1):
                    if t + h > T1 - 1:
                        break
                    if h > 1:  # think: the prediction re-enters between the two graph layers
                        pred, seq = model.imagine(pred, link[:, t], pose[:, t + h], tool, seq)
                    if self.keep:
                        kept.append((t, h, pred))
                    yield t, h, pred
        if self.keep:  # a whole pass, kept for the next
            self._kept = kept


@torch.no_grad()
def rollout_totals(model: SoftGPT, data: ShiftedDataset, horizon: int, rollouts: OpenLoop | None = None) -> dict:
    """Summed errors and counts of the contact rollouts of ``data`` (``rollouts``: its OpenLoop, when the
    caller has one): {"horizon": H, "sums": {key: float}, "counts": {h: rollouts}} (see ``summarise``)."""
    rollouts = rollouts or OpenLoop(model, data, horizon)
    H, z = rollouts.H, rollouts.z
    skel, rad = data.skeleton, data.radius  # (E, T+1, ...)
    lengths, contact = data.lengths, data.contact  # (E,), (E, T)
    truth = _nodes(skel, rad)  # (E, T+1, K, 4)
    decoded = _nodes(*model.decode(z))  # (E, T+1, K, 4)
    recon = chamfer(decoded, truth)  # (E, T+1)
    sums: dict[str, float] = {}
    counts = {1: 0, H: 0}

    def add(key, values, keep):
        sums[key] = sums.get(key, 0.0) + float((values * keep).sum())

    for t, h, pred in rollouts:
        if h not in counts:
            continue
        keep = ((t + h <= lengths) & (contact[:, t:t + h].sum(1) > 0)).float()  # (E,)
        counts[h] += int(keep.sum())
        true_z, true_nodes = z[:, t + h], truth[:, t + h]
        add(f"latent/{h}step_model", ((pred - true_z) ** 2).mean((-1, -2)), keep)
        add(f"latent/{h}step_persistence", ((z[:, t] - true_z) ** 2).mean((-1, -2)), keep)
        predicted = model.decode_prediction(pred, z[:, t], skel[:, t], rad[:, t])  # from the last real s_t
        add(f"skeleton/{h}step_model", chamfer(_nodes(*predicted), true_nodes), keep)
        add(f"skeleton/{h}step_persistence", chamfer(truth[:, t], true_nodes), keep)
        add(f"skeleton/{h}step_persistence_decoded", chamfer(decoded[:, t], true_nodes), keep)
        add(f"skeleton/{h}step_recon_floor", recon[:, t + h], keep)
    return {"horizon": H, "sums": sums, "counts": counts}


def summarise(totals: list[dict]) -> dict:
    """The metrics of ``rollout_totals`` of one or more sets of episodes, added up: mean errors,
    ``frames/{h}step`` (contact rollouts) and ``{space}/{h}step_gain`` (share of persistence's
    error removed)."""
    H = totals[0]["horizon"]
    assert all(t["horizon"] == H for t in totals), "totals of different horizons"
    sums: dict[str, float] = {}
    counts = {1: 0, H: 0}
    for t in totals:
        for key, v in t["sums"].items():
            sums[key] = sums.get(key, 0.0) + v
        for h, n in t["counts"].items():
            counts[h] += n
    out: dict = {"horizon": H}
    for key, v in sums.items():
        h = int(key.split("/")[1].split("step")[0])
        out[key] = v / max(counts[h], 1)
    for h in counts:
        out[f"frames/{h}step"] = counts[h]
        for space in ("latent", "skeleton"):
            m, p = out.get(f"{space}/{h}step_model"), out.get(f"{space}/{h}step_persistence")
            if m is not None and p:
                out[f"{space}/{h}step_gain"] = 1.0 - m / p  # share of persistence's error removed
    return out


@torch.no_grad()
def validation_loss(model, data: ShiftedDataset, batch_size: int, aux_weight: float = 1.0,
                    node_weight: float = 1.0, max_windows: int = 1024) -> dict[str, float]:
    """World-model loss over (up to max_windows, evenly spaced) held-out windows."""
    n = len(data)
    idx = torch.tensor(evenly_spaced(n, max_windows), dtype=torch.long)
    totals: dict[str, float] = {}
    with evaluating(model):
        for chunk in idx.split(batch_size):
            _, logs = model(data.batch(chunk.to(data.index.device)), aux_weight=aux_weight, node_weight=node_weight)
            for k, v in logs.items():
                totals[k] = totals.get(k, 0.0) + float(v) * len(chunk)
    return {k.replace("losses/", "valid/"): v / len(idx) for k, v in totals.items() if k.startswith("losses/")}


def format_metrics(m: dict) -> list[str]:
    """Human-readable lines: model vs persistence at 1 and H steps, in both spaces."""
    lines = []
    for h in sorted({1, m["horizon"]}):
        for space, unit in (("latent", "MSE"), ("skeleton", "Chamfer")):
            key = f"{space}/{h}step"
            if f"{key}_model" not in m:
                continue
            g = m.get(f"{key}_gain")
            gain = "n/a" if g is None else f"{100 * abs(g):.1f}% {'below' if g >= 0 else 'ABOVE'} persistence"
            lines.append(f"{h}-step {space} {unit}: model {m[key + '_model']:.4g}, persistence "
                         f"{m[key + '_persistence']:.4g} ({gain})")
            if space == "skeleton":
                lines.append(f"  decoded persistence {m[key + '_persistence_decoded']:.4g}, decoder floor "
                             f"{m[key + '_recon_floor']:.4g} (dough units, {m[f'frames/{h}step']} contact rollouts)")
    return lines
