"""The cross-entropy method on the simulator itself: the sampling baseline a gradient solver must beat.

Each generation simulates ``samples`` open-loop action sequences (T, A) from the goal's own start,
drawn around the mean with a per-entry spread and clipped to the action box; the mean and spread are
refitted to the ``elites`` best by the final normalized incremental IoU (the score itself: sampling
needs no differentiable stand-in). The first generation holds the start sequence itself, so the
result is never below it. Costs ``iterations x samples`` simulated episodes (+ nothing: the best
sequence was simulated already). With ``keep`` (iCEM's kept elites) the best sequences so far join each
generation's draws in the elite choice: the simulator is deterministic on the CPU (on CUDA to rounding),
so their scores are known.
"""
from __future__ import annotations

import numpy as np


def cem(scenes, goal, start: np.ndarray, cfg, rng: np.random.Generator, spread, on_generation=None) -> dict:
    """Optimise ``start`` (T, A) toward ``goal`` on ``scenes`` (a task's Scenes on the goal's bank), the first
    generation's spread ``spread`` (a number, or per entry (T, A): solutions.first_spread).
    Returns {actions (T, A) of the best sequence, score, history: per generation the best score so far, the
    mean of its draws, the mean of its elites and the episodes simulated so far}."""
    from softgpt_cli.evaluate.episodes import TestEpisode
    from softgpt_cli.sim.programs import ActionPolicy

    T, A = start.shape
    mean, sd = start.astype(np.float64), np.broadcast_to(np.asarray(spread, np.float64), (T, A)).copy()
    best, best_score, history, simulated = start.astype(np.float32), -np.inf, [], 0
    kept, kept_scores = np.zeros((0, T, A), np.float32), np.zeros(0)
    for it in range(cfg.iterations):
        draws = np.clip(mean + sd * rng.standard_normal((cfg.samples, T, A)), -1, 1).astype(np.float32)
        if it == 0:
            draws[0] = start
        runs = [TestEpisode("cem", ActionPolicy(d, A).act, goal.seed, goal, False) for d in draws]
        scenes.run(runs)
        simulated += len(runs)
        scores = np.array([float(r.result()["norm_inc_iou"][-1]) if len(r.rows) == T + 1 else -np.inf
                           for r in runs])  # a blown-up episode ends early: never an elite
        pool, pool_scores = np.concatenate([draws, kept]), np.concatenate([scores, kept_scores])
        order = np.argsort(-pool_scores)
        if pool_scores[order[0]] > best_score:
            best, best_score = pool[order[0]].copy(), float(pool_scores[order[0]])
        top = order[:cfg.elites]
        elite = pool[top].astype(np.float64)
        kept, kept_scores = pool[order[:cfg.keep]], pool_scores[order[:cfg.keep]]
        mean, sd = elite.mean(0), np.maximum(elite.std(0), cfg.min_noise)
        finite = scores[np.isfinite(scores)]
        history.append({"iteration": it + 1, "best": best_score, "mean": float(finite.mean()) if len(finite) else None,
                        "elites": float(pool_scores[top].mean()), "episodes": simulated})
        if on_generation is not None:
            on_generation(history[-1])
    return {"actions": best, "score": best_score, "history": history, "episodes": simulated}
