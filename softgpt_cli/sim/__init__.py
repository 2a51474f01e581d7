"""sim stage: MLS-MPM dough simulator, tools, shapes, LQT, metrics, targets, gymnasium envs.

Nothing heavy is imported here: ``softgpt_cli.sim.engine`` loads Taichi, ``.env`` loads
gymnasium (and registers the ``softgpt/*-v0`` ids), ``.surface`` loads open3d. See README.md.
"""
from softgpt_cli.sim.vec import make_vec_env  # noqa: E402,F401  (light: gymnasium loads when called)
