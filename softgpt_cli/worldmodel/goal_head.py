"""The goal head (issue #47): from SoftGPT's latent of a state to the metric's own terms of it.

The score is computed on the mass grid (sim/metrics.py); the planner and thinking only have latents.
The head reads a latent eps = E(s) (the encoder's 30 node latents, flat) and gives the state's

* three mass views: the mass grid summed along y (from above), z (from the front) and x (from the
  side), average-pooled to ``head.cells`` x ``head.cells`` each (sim.metrics.mass_views);
* moments: the particles' centroid (3) and covariance (its 6 upper entries), in workspace units.

Its goal distance between two sets of terms is the mean squared difference of the views plus
``head.moments_weight`` times that of the moments, each block in units of its terms' spread over
the head's data. A cut moves dough by about one grid cell, which a 30-point skeleton barely shows;
the views show it as mass gone from a column.

``softgpt goal-head`` (goal_head_fit.py) fits it on states it simulates: from each task's start
distribution, several episodes per start, the task's program with Gaussian noise on every step
(``head.noises``), every frame perceived as the camera sees it (the tracked surface) by the shipped
perception. Split by start: what the card reports is on starts the head never saw. The card's
ranking figure asks what the planner asks: among the states reached from one start, does the
distance rank them as the score (the soft IoU with the goal) does? The skeleton Chamfer distance
(the planner's other distance) and the true terms are measured beside it.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from torch import nn

from softgpt_cli.errors import UserError

HEAD_FILE, HEAD_META = "goal_head.safetensors", "goal_head.json"
FORMAT = "softgpt-goal-head/2"
MOMENTS = 9
"""Centroid (3) and covariance (6) after the views."""
SPLIT_EVERY, TEST_STARTS, VALID_STARTS = 20, (0, 1, 2), (3, 4, 5)
"""Start i is a test start when i % 20 is in TEST_STARTS, a validation start in VALID_STARTS."""


def state_terms(particles: np.ndarray, grid: int, cells: int) -> np.ndarray:
    """(3 cells^2 + 9,) the metric's terms of one state: its three mass views pooled to cells x cells,
    then its particles' centroid and covariance (upper entries)."""
    from softgpt_cli.sim.metrics import mass_views, pool_cells
    p = np.asarray(particles, np.float64)
    views = pool_cells(mass_views(p, grid), cells).reshape(-1)
    cov = np.cov(p.T)[np.triu_indices(3)]
    return np.concatenate([views, p.mean(0), cov]).astype(np.float32)


def split_of(start: int) -> str:
    k = start % SPLIT_EVERY
    return "test" if k in TEST_STARTS else "valid" if k in VALID_STARTS else "train"


class GoalHead(nn.Module):
    """eps (B, F) -> terms (B, D), with its goal :meth:`distance`; standardisation kept as buffers."""

    def __init__(self, latent_dim: int, n_terms: int, hidden: int = 256, moments_weight: float = 1.0):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(latent_dim, hidden), nn.GELU(), nn.Linear(hidden, hidden), nn.GELU(),
                                 nn.Linear(hidden, n_terms))
        self.n_views, self.moments_weight = n_terms - MOMENTS, float(moments_weight)
        self.cells = int(round((self.n_views / 3) ** 0.5))
        for name, n in (("x_mean", latent_dim), ("x_std", latent_dim), ("y_mean", n_terms), ("y_std", n_terms)):
            self.register_buffer(name, torch.zeros(n) if "mean" in name else torch.ones(n))
        self.register_buffer("block_var", torch.ones(2))  # the views' and the moments' mean variance

    def set_stats(self, x: torch.Tensor, y: torch.Tensor) -> None:
        self.x_mean.copy_(x.mean(0)), self.x_std.copy_(x.std(0).clamp_min(1e-6))
        var, v = y.var(0), self.n_views
        self.block_var.copy_(torch.stack([var[:v].mean(), var[v:].mean()]).clamp_min(1e-12))
        # the views in one unit (a cell the dough never reaches must not weigh like one it often does),
        # each moment in its own
        self.y_mean.copy_(y.mean(0))
        self.y_std.copy_(torch.cat([self.block_var[0].sqrt().expand(v), var[v:].sqrt().clamp_min(1e-6)]))

    def standardised(self, eps: torch.Tensor) -> torch.Tensor:
        return self.net((eps - self.x_mean) / self.x_std)

    def forward(self, eps: torch.Tensor) -> torch.Tensor:
        return self.standardised(eps) * self.y_std + self.y_mean

    def distance(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """Goal distance (N,) of terms a (N, D) to b (N or 1, D)."""
        d2 = (a - b) ** 2
        v, m = self.n_views, self.moments_weight
        return d2[:, :v].mean(1) / self.block_var[0] + m * d2[:, v:].mean(1) / self.block_var[1]


# ---------------------------------------------------------------- fitting and measuring
def _splits(data: dict[str, dict]) -> dict[str, tuple[torch.Tensor, torch.Tensor]]:
    """{"train"|"valid"|"test": (eps, terms)} over every task's frames, split by start: the perceived
    latents of the real states and, where ``data`` has them ("im_eps"), the model's imagined latents of
    the same states (each with the real state's terms)."""
    out: dict[str, list] = {"train": [], "valid": [], "test": []}
    for d in data.values():
        which = np.array([split_of(int(s)) for s in d["start"]])
        for name in out:
            m = which == name
            eps, terms = d["eps"][m], d["terms"][m]
            out[name].append((eps.reshape(-1, eps.shape[-1]), terms.reshape(-1, terms.shape[-1])))
            if "im_eps" in d:
                im, im_terms = d["im_eps"][m], terms[:, d["im_frame"]]
                out[name].append((im.reshape(-1, im.shape[-1]), im_terms.reshape(-1, im_terms.shape[-1])))
    return {k: (torch.as_tensor(np.concatenate([a for a, _ in v])), torch.as_tensor(np.concatenate([b for _, b in v])))
            for k, v in out.items()}


def fit(data: dict[str, dict], cfg, seed: int) -> tuple[GoalHead, dict]:
    """Fit a GoalHead on the training starts' frames of every task; keep the step with the lowest
    validation error. Returns (head, {"best_step", "valid_error", "curve"})."""
    sp = _splits(data)
    (x, y), (xv, yv) = sp["train"], sp["valid"]
    if len(x) == 0 or len(xv) == 0:
        raise UserError(f"head.episodes = {cfg.episodes} leaves no training or validation start; give at least "
                        f"{SPLIT_EVERY * len(cfg.noises)}")
    g = torch.Generator().manual_seed(int(seed))
    with torch.random.fork_rng():
        torch.manual_seed(int(seed))
        head = GoalHead(x.shape[1], y.shape[1], cfg.hidden, cfg.moments_weight)
    head.set_stats(x, y)
    opt = torch.optim.AdamW(head.parameters(), lr=cfg.lr, weight_decay=1e-4)
    zy, zyv = (y - head.y_mean) / head.y_std, (yv - head.y_mean) / head.y_std
    best, best_state, curve = float("inf"), None, []
    every = max(1, cfg.steps // 40)
    for step in range(1, cfg.steps + 1):
        idx = torch.randint(0, len(x), (min(cfg.batch_size, len(x)),), generator=g)
        loss = ((head.standardised(x[idx]) - zy[idx]) ** 2).mean()
        opt.zero_grad(), loss.backward(), opt.step()
        if step % every == 0 or step == cfg.steps:
            with torch.no_grad():
                err = float(((head.standardised(xv) - zyv) ** 2).mean())
            curve.append((step, round(loss.item(), 5), round(err, 5)))
            if err < best:
                best, best_step = err, step
                best_state = {k: v.clone() for k, v in head.state_dict().items()}
    head.load_state_dict(best_state)
    return head.eval(), {"best_step": best_step, "valid_error": round(best, 5), "curve": curve}


def _r2(pred: np.ndarray, true: np.ndarray) -> float:
    """Share of the terms' variance (pooled over the block) the prediction explains."""
    return float(1.0 - ((pred - true) ** 2).sum() / max(((true - true.mean(0)) ** 2).sum(), 1e-12))


def _spearman(a: np.ndarray, b: np.ndarray) -> float:
    ra, rb = np.argsort(np.argsort(a)), np.argsort(np.argsort(b))
    if ra.std() == 0 or rb.std() == 0:
        return 0.0
    return float(np.corrcoef(ra, rb)[0, 1])


def both(dh, ds, dh0, ds0, terms_weight: float = 0.5):
    """plan.distance "both": ``terms_weight`` x the head's distance dh plus the rest x the skeleton's ds,
    each in units of its value at the episode's start (dh0, ds0)."""
    return terms_weight * dh / max(dh0, 1e-12) + (1 - terms_weight) * ds / max(ds0, 1e-12)


def _points(data: dict, rows, radius_weight: float) -> torch.Tensor:
    """The perceived skeletons with weighted radii (..., K, 4) of ``data``'s episodes ``rows``."""
    return torch.as_tensor(np.concatenate([data["skeleton"][rows], radius_weight * data["radius"][rows][..., None]],
                                          -1))


@torch.no_grad()
def measure(head: GoalHead, data: dict, radius_weight: float = 1.0, terms_weight: float = 0.5) -> dict:
    """The head on one task's test starts: R^2 of its views and moments, and how each goal distance ranks
    the states reached from one start against the score (Spearman of -distance with the soft IoU with
    the goal, the goal's own frame left out), mean over goals: the head's terms, the skeleton Chamfer
    distance, both (as plan.distance "both" weighs them: each relative to the start's), the true terms."""
    from softgpt_cli.sim.metrics import soft_iou
    from softgpt_cli.worldmodel.model import chamfer
    test = np.array([split_of(int(s)) == "test" for s in data["start"]])
    eps, terms = data["eps"][test], torch.as_tensor(data["terms"][test])
    E, F = eps.shape[:2]
    pred = head(torch.as_tensor(eps.reshape(E * F, -1))).reshape(E, F, -1)
    out = {"test_starts": int(len(set(data["start"][test].tolist()))), "test_states": int(E * F),
           **_r2_blocks(head, pred, terms)}
    starts, mass = data["start"][test], data["mass"][test].astype(np.float32)
    pts = _points(data, test, radius_weight)
    ranks: dict[str, list] = {"head": [], "skeleton": [], "both": [], "terms": []}
    for s in sorted(set(starts.tolist())):
        eis = np.flatnonzero(starts == s)
        for e in eis:
            others = [(ce, cf) for ce in eis for cf in range(F) if (ce, cf) != (e, F - 1)]
            iou = np.array([soft_iou(mass[ce, cf], mass[e, F - 1]) for ce, cf in others])
            ix = (torch.as_tensor([c[0] for c in others]), torch.as_tensor([c[1] for c in others]))
            goal_t, goal_s = terms[e, F - 1][None], pts[e, F - 1][None]
            dh, ds = head.distance(pred[ix], goal_t), chamfer(pts[ix], goal_s, squared=True)
            dh0, ds0 = float(head.distance(pred[e, :1], goal_t)[0]), float(chamfer(pts[e, :1], goal_s, squared=True)[0])
            true = head.distance(terms[ix], goal_t)
            for name, dist in (("head", dh), ("skeleton", ds), ("both", both(dh, ds, dh0, ds0, terms_weight)),
                               ("terms", true)):
                ranks[name].append(_spearman(-dist.numpy(), iou))
    out["ranking"] = {k: round(float(np.mean(r)), 4) for k, r in ranks.items()}
    out["goals"] = len(ranks["head"])
    return out


def _r2_blocks(head: GoalHead, pred: torch.Tensor, true: torch.Tensor) -> dict:
    """R^2 of the views and of the moments of predicted terms (..., D) against the true ones."""
    v = head.n_views
    return {"r2_views": round(_r2(pred[..., :v].reshape(-1, v).numpy(), true[..., :v].reshape(-1, v).numpy()), 4),
            "r2_moments": round(_r2(pred[..., v:].reshape(-1, MOMENTS).numpy(),
                                    true[..., v:].reshape(-1, MOMENTS).numpy()), 4)}


@torch.no_grad()
def measure_imagined(head: GoalHead, softgpt, data: dict, radius_weight: float = 1.0,
                     terms_weight: float = 0.5) -> dict:
    """As :func:`measure`, on what the planner scores: the model's imagined latents of the test starts'
    episodes, rolled out from the start (real step 0) along each episode's real actions. R^2 of the head
    on them against the real states' terms; the ranking of those imagined states by each distance against
    the score of the real states they stand for (the goal's own imagined path included: the planner may
    find it), the skeleton decoded as the planner decodes it; and "end_error": how far the "both" distance
    predicted for each episode's end is from its real end's, for every goal of its start, in the start's
    units (what plan.margin = "error" asks the planner's gain to exceed), beside persistence's (the
    start's own distance, 1)."""
    from softgpt_cli.sim.metrics import soft_iou
    from softgpt_cli.worldmodel.model import chamfer
    test = np.flatnonzero([split_of(int(s)) == "test" for s in data["start"]])
    frames, froms = data["im_frame"], data["im_from"]
    terms = torch.as_tensor(data["terms"][test])
    im = torch.as_tensor(data["im_eps"][test])  # (E, M, F)
    E, M = im.shape[:2]
    pred = head(im.reshape(E * M, -1)).reshape(E, M, -1)
    out = _r2_blocks(head, pred, terms[:, frames])
    first = np.flatnonzero(froms == 0)  # rolled out from the start
    T = terms.shape[1] - 1
    end = int(np.flatnonzero(frames[first] == T)[0])  # the imagined end among them
    eps = torch.as_tensor(data["eps"][test])
    real_pts = _points(data, test, radius_weight)
    s, r = softgpt.decode_prediction(im[:, first], eps[:, :1], real_pts[:, :1, :, :3],
                                     torch.as_tensor(data["radius"][test][:, :1]))  # (E, M0, K, .)
    pts = torch.cat([s, radius_weight * r.unsqueeze(-1)], -1)
    start_terms, real_end_terms = head(eps[:, 0]), head(eps[:, T])
    mass = data["mass"][test].astype(np.float32)
    starts = data["start"][test]
    ranks: dict[str, list] = {"head": [], "skeleton": [], "both": []}
    errors: dict[str, list] = {"model": [], "persistence": []}
    for st in sorted(set(starts.tolist())):
        eis = np.flatnonzero(starts == st)
        cand = [(e, j) for e in eis for j in range(len(first))]
        ix = (torch.as_tensor([c[0] for c in cand]), torch.as_tensor([c[1] for c in cand]))
        for g in eis:
            iou = np.array([soft_iou(mass[e, frames[first[j]]], mass[g, T]) for e, j in cand])
            goal_t, goal_s = terms[g, T][None], real_pts[g, T][None]
            dh0 = float(head.distance(start_terms[g][None], goal_t)[0])
            ds0 = float(chamfer(real_pts[g, :1], goal_s, squared=True)[0])
            dh = head.distance(pred[ix[0], torch.as_tensor(first)[ix[1]]], goal_t)
            ds = chamfer(pts[ix], goal_s, squared=True)
            predicted = both(dh, ds, dh0, ds0, terms_weight)
            for name, dist in (("head", dh), ("skeleton", ds), ("both", predicted)):
                ranks[name].append(_spearman(-dist.numpy(), iou))
            real = both(head.distance(real_end_terms[eis], goal_t), chamfer(real_pts[eis, T], goal_s, squared=True),
                        dh0, ds0, terms_weight)  # the real ends of the start's episodes
            imagined = predicted.view(len(eis), len(first))[:, end]
            errors["model"] += (imagined - real).abs().tolist()
            errors["persistence"] += (1.0 - real).abs().tolist()
    out["ranking"] = {k: round(float(np.mean(x)), 4) for k, x in ranks.items()}
    out["end_error"] = {k: round(float(np.mean(v)), 4) for k, v in errors.items()} | {"pairs": len(errors["model"])}
    return out


# ---------------------------------------------------------------- files
def save(head: GoalHead, out_dir: Path, meta: dict) -> Path:
    """Write goal_head.safetensors (weights and standardisation) and goal_head.json (sizes, lineage,
    figures) into ``out_dir``; loading them runs no code."""
    from safetensors.torch import save_file

    from softgpt_cli.checkpoint import atomic_write
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    atomic_write(out_dir / HEAD_FILE, lambda tmp: save_file({k: v.contiguous() for k, v in head.state_dict().items()},
                                                           str(tmp)))
    atomic_write(out_dir / HEAD_META, json.dumps(meta, indent=1, sort_keys=True) + "\n")
    return out_dir / HEAD_FILE


def load_goal_head(model_path: Path) -> tuple[GoalHead, dict]:
    """The goal head beside a SoftGPT file (goal_head.safetensors in its folder), fitted on that very model's
    latents; one UserError when there is none or it was fitted on another model."""
    from safetensors.torch import load_file

    from softgpt_cli import dataformat as fmt
    folder = Path(model_path).parent
    meta_path, weights = folder / HEAD_META, folder / HEAD_FILE
    if not meta_path.is_file() or not weights.is_file():
        raise UserError(f"no goal head beside {str(model_path)!r} ({HEAD_FILE}); make one with softgpt goal-head "
                        f"--model {model_path} -o {folder}, or plan with plan.distance = \"skeleton\"")
    try:
        meta = json.loads(meta_path.read_text())
        if meta.get("format") != FORMAT:
            raise ValueError(meta.get("format"))
        state = load_file(str(weights))
        head = GoalHead(meta["latent_dim"], meta["n_terms"], meta["config"]["hidden"], meta["config"]["moments_weight"])
        head.load_state_dict(state)
    except Exception as e:  # noqa: BLE001 (a foreign file fails in many ways, safetensors' own error among them)
        raise UserError(f"{str(weights)!r} is not a goal head of this softgpt ({type(e).__name__})") from None
    if meta["model_sha256"] != fmt.file_sha256(model_path):
        raise UserError(f"the goal head in {str(folder)!r} was fitted on another SoftGPT than {str(model_path)!r}; "
                        f"fit it again with softgpt goal-head --model {model_path}")
    return head.eval(), meta
