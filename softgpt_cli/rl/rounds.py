"""Rounds: a learning schedule whose data does not depend on how many scenes collect it.

Episodes are numbered 0, 1, 2, ... and grouped in rounds of R consecutive numbers
(``round_episodes``): round k is episodes kR .. kR + R - 1. The rule, for explore and finetune:

* every episode of a round acts with the policy as it was at the round's start (a frozen copy
  of the actor, :class:`Acting`), and takes random actions at its step t while
  (real steps before the round) + t < ``learning_starts``;
* its action noise and its random actions come from its own generators, seeded from the
  episode's seed (:func:`episode_generators`), never from a stream shared between episodes;
* after the round's episodes are collected, their steps are replayed in episode order into the
  replay buffer, each followed by the updates today's schedule assigns to that real step (the
  same number as when the agent updated while stepping), so the learner sees the same sequence
  whatever ran the episodes.

So episode i's data depends only on its seed and on the agent at the start of its round, and B
scenes can run a round's R episodes (each scene taking the next as soon as its own ends) with
bit-identical results for any B. A run that stops inside a round (its episode count is not a
multiple of R) keeps the round's acting copy in its checkpoint, so extending it later continues
the round as an uninterrupted run would. R = 1 acts with the freshest policy: the old per-episode schedule.

Explore's variant (``explore.overlap_updates``, its default): one round of policy lag. Round k
acts with the policy as it was before round k - 1's replay, so that replay runs on a
:class:`Background` thread while the scenes run round k. The rule is the same with "the round's
start" read as "the end of round k - 2's replay"; the data still depends only on the seeds,
never on B or on the timing of the threads, and the checkpoint keeps the steps not yet replayed.
"""
from __future__ import annotations

import copy
import threading

import numpy as np

def episode_generators(episode_seed: int):
    """(numpy Generator, torch CPU Generator) for one episode's random actions and action noise:
    the seed's "actions" child (seeds.py), never the stream its env draws the start shape from."""
    import torch

    from softgpt_cli import seeds

    rng = seeds.child(episode_seed, "actions")
    gen = torch.Generator().manual_seed(int(rng.integers(2**62)))
    return rng, gen


def round_end(index: int, R: int) -> int:
    """The first episode number after the round that episode ``index`` belongs to."""
    return (index // R + 1) * R


class Acting:
    """The policy a round acts with: a frozen copy of the actor taken when the round starts, and the
    agent's real step count then."""

    def __init__(self, R: int):
        self.R = R
        self.actor = None
        self.round = -1
        self.start_step = 0

    def begin(self, index: int, agent) -> None:
        """Make sure the copy is that of episode ``index``'s round (copy the actor at a new round)."""
        if self.actor is None or index // self.R != self.round:
            self.actor = copy.deepcopy(agent.actor).requires_grad_(False).eval()
            self.round, self.start_step = index // self.R, agent.global_step

    def actor_for(self, episode_seed: int, learning_starts: int, act_dim: int):
        """``act(obs, t)`` of one episode of the current round (see the module docstring)."""
        rng, gen = episode_generators(episode_seed)
        actor, start = self.actor, self.start_step

        def act(obs, t: int) -> np.ndarray:
            if start + t < learning_starts:
                return rng.uniform(-1, 1, act_dim).astype(np.float32)
            return actor.act(obs, generator=gen)
        return act

    def state_dict(self) -> dict:
        return {"actor": None if self.actor is None else self.actor.state_dict(), "round": self.round,
                "start_step": self.start_step}

    def load_state_dict(self, d: dict | None, agent) -> None:
        """Restore a checkpoint's copy (``agent`` gives the actor's architecture)."""
        if d is None or d["actor"] is None:
            return
        self.actor = copy.deepcopy(agent.actor).requires_grad_(False).eval()
        self.actor.load_state_dict(d["actor"])
        self.round, self.start_step = d["round"], d["start_step"]


class Background:
    """One job at a time on a worker thread: ``start(fn, *args)``, then ``join()`` (re-raises the
    job's exception); whatever the job changes must be read only after ``join``.

    ``stop()`` is the way out after Ctrl-C or an error: the job sees ``cancelled`` set (a
    long job checks it between units of work and returns), and the thread is joined, so the
    interpreter never exits with a thread inside torch (which aborts the process). A stopped
    job's half-done work is not to be saved: the checkpoint from before it still holds its input."""

    def __init__(self):
        self._thread, self._error = None, None
        self.cancelled = threading.Event()

    def start(self, fn, *args) -> None:
        self.join()

        def run():
            try:
                fn(*args)
            except BaseException as e:  # noqa: BLE001 (handed to join's caller)
                self._error = e
        self._thread = threading.Thread(target=run, daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Cancel the running job, wait for it to return and drop its error (the caller is
        already leaving on an error of its own)."""
        self.cancelled.set()
        try:
            self.join()
        except BaseException:  # noqa: BLE001
            pass
        finally:
            self.cancelled.clear()

    def join(self) -> None:
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        if self._error is not None:
            err, self._error = self._error, None
            raise err
