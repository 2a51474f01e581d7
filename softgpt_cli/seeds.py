"""One home for every random stream: each is named by its stream and its parts, never by a formula.

A stream's seed is a 63-bit integer made of bit fields: the stream's tag in the top bits, then
its parts, each in a field of fixed width (``STREAMS``)::

    seed("explore", seed=0, shard=3, cell=0, episode=7)

Two different (stream, parts) give two different integers by construction: the tag tells the
streams apart, the fields (every part is checked against its width here) tell the parts apart.
So no stream can reach another's seeds, whatever the shard count, bank seed or episode count
(tests/test_seeds.py enumerates what the recipes can reach). The integer is what numpy's
``SeedSequence`` (and so gymnasium's ``reset(seed=...)``) takes as entropy, and it fits the
int64 attributes the data files record it in.

What is drawn *within* an episode from its seed (its random actions and action noise, a goal
program's parameters) is a child of that seed's SeedSequence with its own spawn key
(:func:`child`), numpy's own way of splitting one seed into independent streams.
"""
from __future__ import annotations

import numpy as np

from softgpt_cli.errors import UserError

VERSION = 2
"""Recorded in the settings of explore, goal banks and finetune. Files of version 1 (seeds from
per-module formulas) keep their meaning; resuming one with this code is refused."""

TAG_BITS, TOTAL_BITS = 7, 63
SEED_BITS = 16
"""A run's --seed is a part of every stream: [0, 65535]."""

STREAMS: dict[str, tuple[int, tuple[tuple[str, int], ...]]] = {
    # name: (tag, ((part, bits), ...)), the first part in the lowest bits
    "explore": (1, (("episode", 24), ("cell", 8), ("shard", 8), ("seed", SEED_BITS))),  # a start shape
    "explore-agent": (2, (("cell", 8), ("shard", 8), ("seed", SEED_BITS))),  # a cell's SAC weights
    "goal-train": (3, (("index", 24), ("seed", SEED_BITS))),  # a training goal's start and program
    "goal-test": (4, (("index", 24), ("seed", SEED_BITS))),  # a test goal's start and program
    "finetune": (5, (("episode", 24), ("seed", SEED_BITS))),  # a real episode's (start, goal) draw
    "evaluate": (6, (("episode", 24), ("seed", SEED_BITS))),  # a test episode (policy and references)
    "demo": (7, (("index", 24), ("seed", SEED_BITS))),  # a demonstration's start and program (demos make/record)
    "solve": (8, (("index", 24), ("seed", SEED_BITS))),  # a test goal's solver draws (softgpt solve)
    "goal-head": (9, (("index", 24), ("seed", SEED_BITS))),  # a start of the goal head's data (softgpt goal-head)
}

CHILDREN = {"actions": 1, "params": 2, "import": 3, "relabel": 4, "solve": 5}
"""Spawn keys of the streams drawn from one seed: an episode's random actions and action noise,
a goal program's parameters, an imported goal's particles inside its shape, the hindsight goals
a finetune episode is relabelled with, a solver's samples."""


def seed(stream: str, **parts: int) -> int:
    """The seed of ``stream`` at ``parts`` (every part named, each within its field)."""
    tag, fields = STREAMS[stream]
    if set(parts) != {name for name, _ in fields}:
        raise TypeError(f"stream {stream!r} takes parts {[n for n, _ in fields]}, got {sorted(parts)}")
    value, shift = 0, 0
    for name, bits in fields:
        part = int(parts[name])
        if not 0 <= part < 2**bits:
            raise UserError(f"{name} = {part} is out of range for the {stream} seeds: it must be in [0, {2**bits - 1}]")
        value |= part << shift
        shift += bits
    return value | tag << (TOTAL_BITS - TAG_BITS)


def parts_of(value: int) -> tuple[str, dict[str, int]]:
    """The (stream, parts) a seed was made from (the inverse of :func:`seed`)."""
    tag = value >> (TOTAL_BITS - TAG_BITS)
    for name, (t, fields) in STREAMS.items():
        if t == tag:
            parts, shift = {}, 0
            for part, bits in fields:
                parts[part] = value >> shift & (2**bits - 1)
                shift += bits
            if seed(name, **parts) == value:
                return name, parts
    raise ValueError(f"{value} is not a seed of any stream")


def child(value: int, kind: str, k: int = 0) -> np.random.Generator:
    """The generator of ``kind`` (CHILDREN) drawn from seed ``value``: independent of the stream
    ``default_rng(value)`` gives, and of every other kind; ``k`` > 0 numbers more of that kind (several
    episodes from one start, each with its own draws)."""
    key = (CHILDREN[kind],) if k == 0 else (CHILDREN[kind], int(k))
    return np.random.default_rng(np.random.SeedSequence(int(value), spawn_key=key))


def check_seed(value: int, option: str = "--seed") -> int:
    """``value`` if it can be a part of every stream, else a UserError naming ``option``."""
    if not 0 <= int(value) < 2**SEED_BITS:
        raise UserError(f"{option} must be in [0, {2**SEED_BITS - 1}], got {value}")
    return int(value)
