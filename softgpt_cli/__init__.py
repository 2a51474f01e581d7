"""SoftGPT: goal-oriented soft-object manipulation with a pre-trained world model."""
import os as _os

# OpenMP threads that spin-wait make torch 4-8x slower when the cores are shared
# (Taichi, other processes); sleeping waiters cost nothing when they are not.
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

__version__ = "0.1.0"
