"""Demonstrations (issue #37): files of kind ``demos`` and the two ways to make one.

``softgpt demos record`` replays a person's pose sequence in the simulator; ``softgpt demos make``
plays the task programs with drawn parameters (a scripted demonstrator). ``softgpt finetune --demos``
learns from either (finetune/demos.py).
"""
