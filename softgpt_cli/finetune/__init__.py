"""finetune stage: goal-oriented SAC on SoftGPT latent states, with thinking (paper II-B).

Public API: ``run.finetune(task, variant, model_path, skeleton_path, output, recipe, seed, device,
episodes=None, overwrite=False, goals=None, envs=1) -> Path`` (``model_path`` None: the shipped
world model, worldmodel/shipped.py); ``policy.load_policy(path, device) -> Policy``
(``Policy.act(obs, t) -> action``); ``agent.ThinkingSAC``; ``variants.VARIANTS``. See README.md.
"""
