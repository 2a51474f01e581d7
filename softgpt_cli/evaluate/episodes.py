"""A test episode: one actor from a goal's own start, its per-step metrics, and their summary; a goal's
oracle path (its own actions replayed, the state before each)."""
from __future__ import annotations

from typing import Callable

import numpy as np

from softgpt_cli.sim.metrics import METRICS
from softgpt_cli.sim.vec import Episode

Actor = Callable[[dict, int], np.ndarray]
"""act(obs, t) -> action for one episode."""


class TestEpisode(Episode):
    """One test episode from its goal's own start: per-step metrics (T+1), rewards (T), frames."""

    def __init__(self, name: str, act: Actor, seed: int, goal, keep_frames: bool, episode: int = 0,
                 film: bool = False):
        super().__init__(seed, {"goal": goal, "film": film})
        self.name, self.policy, self.goal, self.episode = name, act, goal, episode
        self.reads = ("particles",) if keep_frames or film else ()
        if film:  # every LQT point of every step, for its video
            self.reads += ("film_frames",)

    def start(self, obs, info, extra) -> None:
        self.rows, self.rewards = [info], []
        self.frames = [(extra["particles"], obs["pose"])] if self.reads else []
        self.film = list(self.frames) if "film_frames" in self.reads else []

    def act(self, obs, t: int) -> np.ndarray:
        return self.policy(obs, t)

    def record(self, obs, reward, terminated, truncated, info, extra) -> bool:
        if info.get("blowup", False):
            return True
        self.rows.append(info)
        self.rewards.append(reward)
        if self.reads:
            self.frames.append((extra["particles"], obs["pose"]))
        if "film_frames" in extra:
            self.film += extra["film_frames"]
        return False

    def result(self) -> dict:
        out = {m: np.array([row[m] for row in self.rows], np.float32) for m in METRICS}
        out["reward"] = np.array(self.rewards, np.float32)
        out.update(frames=self.frames, film=self.film, seed=self.seed, goal=self.goal, episode=self.episode,
                   name=self.name)
        return out


def summarise(episodes: list[dict]) -> dict:
    """Final-state metrics per episode, with mean and standard deviation."""
    final = {m: [float(e[m][-1]) for e in episodes] for m in METRICS}
    final["return"] = [float(e["reward"].sum()) for e in episodes]
    return {"per_episode": final,
            "mean": {k: float(np.mean(v)) for k, v in final.items()},
            "std": {k: float(np.std(v)) for k, v in final.items()}}


class OraclePath(Episode):
    """A goal's oracle replayed from the goal's start (``Goal.oracle_actions``, no-ops after their end),
    keeping the state before each action: ``states[t]`` = {"points", "pose", "action"} and, with
    ``particles``, "particles". What the closed-loop probe and the action reader learn from."""

    def __init__(self, task: str, sim_cfg, goal, particles: bool = False):
        super().__init__(goal.seed, {"goal": goal})
        self.goal, self.actions, self.states = goal, goal.oracle_actions(task, sim_cfg), []
        self.reads = ("particles",) if particles else ()
        self.now: dict = {}

    def _see(self, obs, extra) -> None:
        self.now = {"points": obs["points"], "pose": obs["pose"], **({"particles": extra["particles"]}
                                                                     if self.reads else {})}

    def start(self, obs, info, extra) -> None:
        self._see(obs, extra)

    def act(self, obs, t: int) -> np.ndarray:
        a = self.actions[t] if t < len(self.actions) else np.zeros_like(self.actions[0])
        self.states.append({**self.now, "action": a})
        return a

    def record(self, obs, reward, terminated, truncated, info, extra) -> bool:
        self._see(obs, extra)
        return False
