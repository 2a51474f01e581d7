"""The goal reader: goal features -> the task program's parameters, fitted in closed form.

A probe in the statistician's sense (issue #35): ridge regression (linear) or RBF kernel
ridge (non-linear) from a goal input (finetune/goal_input.py) to the parameters of the
program that made the goal (sim/programs.py), each with its regularisation (and bandwidth)
chosen by K-fold cross-validation on the training goals alone. ``benchmarks/goal_probe.py``
measures how well each goal input is read this way; ``finetune.goal_input = "reader"`` gives
the policy what the reader reads (the parameters, scaled to [-1, 1] in their ranges), fitted
on the run's own training goals. Everything it keeps is arrays (``state_dict``), so a saved
reader loads as data.
"""
from __future__ import annotations

import numpy as np

FOLDS = 5
MIN_GOALS = 2 * FOLDS
"""Training goals the reader's cross-validation needs at the least (two per fold)."""
GRIDS = {
    "linear": [{"alpha": a} for a in (1e-3, 1e-2, 1e-1, 1.0, 10.0, 100.0)],
    "kernel": [{"alpha": a, "width": w} for a in (1e-3, 1e-2, 1e-1, 1.0) for w in (0.25, 0.5, 1.0, 2.0, 4.0)],
}
"""The hyperparameters cross-validation chooses from, per probe."""


def r2(Y: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Per column: 1 - SSE / SST (SST about the held-out mean)."""
    sst = ((Y - Y.mean(0)) ** 2).sum(0)
    return 1 - ((Y - P) ** 2).sum(0) / np.maximum(sst, 1e-12)


def _sqdist(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    return np.maximum((A * A).sum(1)[:, None] + (B * B).sum(1)[None] - 2 * A @ B.T, 0)


class Probe:
    """One fitted probe: ``predict(X)``; linear (dual-form ridge) or kernel (RBF kernel ridge)."""

    def __init__(self, kind: str, X: np.ndarray, Y: np.ndarray, alpha: float, width: float = 1.0):
        X, Y = np.asarray(X, np.float64), np.asarray(Y, np.float64)
        self.kind, self.alpha, self.width = kind, float(alpha), float(width)
        # centre each feature; scale it by its sd floored at a tenth of the mean sd (nearly empty
        # grid cells would otherwise weigh as much as the informative ones)
        self.mu, sd = X.mean(0), X.std(0)
        self.sd = np.maximum(sd, 0.1 * sd.mean() + 1e-12)
        self.X, self.y_mean = (X - self.mu) / self.sd, Y.mean(0)
        n = len(X)
        if kind == "linear":
            K, self.gamma = self.X @ self.X.T, 0.0
            self.A = np.linalg.solve(K + self.alpha * n * np.eye(n), Y - self.y_mean)
        else:
            D = _sqdist(self.X, self.X)
            self.gamma = 1.0 / (self.width * float(np.median(D[D > 0])) if (D > 0).any() else 1.0)
            self.A = np.linalg.solve(np.exp(-self.gamma * D) + self.alpha * np.eye(n), Y - self.y_mean)

    def predict(self, X: np.ndarray) -> np.ndarray:
        Xs = (np.asarray(X, np.float64) - self.mu) / self.sd
        K = Xs @ self.X.T if self.kind == "linear" else np.exp(-self.gamma * _sqdist(Xs, self.X))
        return K @ self.A + self.y_mean

    def state_dict(self) -> dict:
        return {"kind": self.kind, "alpha": self.alpha, "width": self.width, "gamma": self.gamma, "mu": self.mu,
                "sd": self.sd, "X": self.X, "y_mean": self.y_mean, "A": self.A}

    @classmethod
    def from_state(cls, d: dict) -> "Probe":
        p = cls.__new__(cls)
        p.kind, p.alpha, p.width, p.gamma = str(d["kind"]), float(d["alpha"]), float(d["width"]), float(d["gamma"])
        for k in ("mu", "sd", "X", "y_mean", "A"):
            setattr(p, k, np.asarray(d[k], np.float64))
        return p


def cross_validated(kind: str, X: np.ndarray, Y: np.ndarray, rng: np.random.Generator) -> tuple[dict, float]:
    """The hyperparameters of ``kind`` with the best mean K-fold R^2 on (X, Y), and that R^2."""
    folds = np.array_split(rng.permutation(len(X)), FOLDS)
    best = None
    for hp in GRIDS[kind]:
        P = np.zeros_like(Y, dtype=np.float64)
        for f in folds:
            tr = np.setdiff1d(np.arange(len(X)), f)
            P[f] = Probe(kind, X[tr], Y[tr], **hp).predict(X[f])
        score = float(r2(Y, P).mean())
        if best is None or score > best[1]:
            best = (hp, score)
    return best


def fit_reader(X: np.ndarray, Y: np.ndarray, seed: int = 0, kinds=("linear", "kernel")) -> tuple[Probe, dict]:
    """The probe (of ``kinds``) with the best cross-validated R^2, refitted on all of (X, Y), and each
    kind's cross-validation result {kind: {"hyper", "cv_r2"}}."""
    rng = np.random.default_rng(seed)
    found = {}
    for kind in kinds:
        hp, cv = cross_validated(kind, X, Y, rng)
        found[kind] = {"hyper": hp, "cv_r2": round(cv, 4)}
    kind = max(found, key=lambda k: found[k]["cv_r2"])
    return Probe(kind, X, Y, **found[kind]["hyper"]), found
