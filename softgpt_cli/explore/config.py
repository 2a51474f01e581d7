"""Maximum-exploration SAC settings (the SAC fields themselves are ``rl.config.SACConfig``'s)."""
from __future__ import annotations

from dataclasses import dataclass

from softgpt_cli.rl.config import SACConfig


@dataclass(frozen=True)
class ExploreConfig(SACConfig):
    RANGES = {**SACConfig.RANGES,  # valid values, checked when a recipe is loaded (not a field)
              "samples": "[0, inf)", "episodes": "[1, 16777215]", "scale": "(0, 1000]", "updates_per_step": "[0, 1000]",
              "start_clearance": "[-0.05, 0.5]", "contact_weight": "[0, inf)", "contact_bonus": "[0, inf)",
              "release_steps": "[0, 100000]"}
    samples: int = 0
    """Stop a cell at this many contact samples (0: use episodes)."""
    episodes: int = 4
    """Episodes per cell when samples is 0."""
    keep_noncontact: bool = True
    """Keep steps without tool-dough contact in the file (they are counted separately)."""
    scale: float = 1.0
    """With --all: multiply Table 1's counts by this."""
    round_episodes: int = 8
    """R (rl/rounds.py): episodes per round. Explorer episodes end early (``release_steps``), and a
    scene that finishes takes the round's next episode at once, so R > --envs keeps every scene
    busy (benchmarks/explore_rate.py; docs/figures.md)."""
    overlap_updates: bool = True
    """Replay a whole round's steps (their SAC updates) on a learner thread while the scenes run the
    next round, which then acts with the policy from before that replay: one round of policy lag
    (rl/rounds.py). Between rounds the scene workers would wait for the updates;
    benchmarks/explore_rate.py measures both settings side by side. False: replay before the next
    round starts (the freshest policy)."""
    updates_per_step: int = 4
    """Gradient steps per environment step (4: an explorer that learns within a few dozen episodes;
    benchmarks/explore_vs_random.py)."""
    start_clearance: float = 0.0
    """Gap between tool and dough when an episode starts (dough units). The simulator's own start
    (0.02 above the dough, or around it) made a random first step miss it about half the time."""
    contact_weight: float = 10.0
    """Weight of the explorer's pull towards the dough: + w (d_{t-1} - d_t), d the tool-dough distance
    (sqrt of the contact loss). The env's own contact term (squared distances, weight 1) is about
    1,000x smaller than its shape terms, so alone it draws nothing to the dough."""
    contact_bonus: float = 0.1
    """Reward per step that ends with the tool touching the dough (the shape change is about 0.05-0.4
    per step), so the explorer stays where it can deform the dough."""
    release_steps: int = 1
    """End an episode once the tool has been out of contact for this many steps in a row (0: every
    episode runs the whole horizon). A step without contact shows the world model nothing of dough
    dynamics (persistence is exact there) and costs a whole simulated step; the explorer drove the
    tool flat in two or three steps and slid off, so much of its data had no contact (issue #12).
    The end is terminal for the explorer's critic, so leaving the dough forfeits the rest of the
    episode's reward: the pull to stay in contact that a larger bonus did not give."""
    record_particles: bool = False
    """Also store the full particle state of every frame."""
