"""SoftGPT: goal-oriented soft-object manipulation with a pre-trained world model."""

__version__ = "0.1.0"
