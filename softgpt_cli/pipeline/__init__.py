"""``softgpt run``: the whole pipeline as one resumable command, above the stages it calls.

``run.Pipeline`` runs explore -> skeletonise -> pretrain -> finetune -> evaluate in one
run folder (a manifest records each stage's settings and outputs); ``report`` writes
report.md; ``config.RunConfig`` is the recipe's [run] section.
"""
