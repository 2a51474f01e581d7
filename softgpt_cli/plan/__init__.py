"""plan stage: shape dough toward a goal with no training, by MPPI on the shipped SoftGPT (issue #38).

Public API: ``run.plan(task, out_dir, recipe, seed, device, model=None, policy=None, goals=None,
goal_file=None, episodes=None, envs=1, video=0) -> summary`` (``model`` None: the shipped world
model; "persistence": the control that predicts no change); ``mppi.Planner``; settings in
``config.PlanConfig`` (the recipe's ``[plan]``).
"""
