"""The skeleton stage: the Point2Skeleton visual model and the skeleton graph files.

Public API (each name's module, and torch, is imported on first use, so importing
this package, as the recipe does for its config, stays instant):

* ``load_skeleton_model(path, device="cpu") -> Point2Skeleton``; then
  ``model.skeletonise(points (B, P, 3)) -> (skeleton (B, K, 3), radius (B, K))``
* ``links(skeleton (..., K, 3)) -> (..., K)`` nearest-other-node index (numpy);
  ``edges(link (K,)) -> (2, E)`` the symmetric edge list
* ``fit(points (N, P, 3), cfg, seed, device) -> (trainer, history)`` to train one
"""
_LAZY = {
    "links": "softgpt_cli.skeleton.graph",
    "edges": "softgpt_cli.skeleton.graph",
    "load_skeleton_model": "softgpt_cli.skeleton.train",
    "fit": "softgpt_cli.skeleton.train",
    "Point2Skeleton": "softgpt_cli.skeleton.model",
    "SkeletonModelConfig": "softgpt_cli.skeleton.model",
}
__all__ = list(_LAZY)


def __getattr__(name):
    if name in _LAZY:
        import importlib
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
