"""sim stage: MLS-MPM dough simulator, tools, shapes, LQT, metrics, targets, gymnasium envs.

Nothing heavy is imported here: ``softgpt_cli.sim.engine`` loads Taichi, ``.env`` loads
gymnasium (and registers the ``softgpt/*-v0`` ids), ``.surface`` loads open3d. See README.md.
"""


def make_vec_env(task_or_cell, num_envs: int, sim=None, **kw):
    """B scenes as one ``gymnasium.vector.VectorEnv`` (see ``sim.vec.make_vec_env``)."""
    from softgpt_cli.sim.vec import make_vec_env as make

    return make(task_or_cell, num_envs, sim, **kw)
