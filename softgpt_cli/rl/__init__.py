"""Reinforcement learning shared by the stages: SAC (``rl.sac``) and its settings (``rl.config``).

explore uses SAC as is (maximum exploration); finetune extends it (learned reward, thinking).
"""
