"""The paper's world as data: tools, initial shapes, Table 1 and the four tasks.

Everything that names a tool, a shape or a task goes through this module, so a
typo is caught in one place with a message that lists what is valid.
"""
from __future__ import annotations

from dataclasses import dataclass

from softgpt_cli.errors import UserError


@dataclass(frozen=True)
class Tool:
    name: str
    action_dim: int
    """Dimension of the agent's action (the increment that defines the next pose)."""
    pose_dim: int
    """Dimension of the recorded pose: position (3) + quaternion wxyz (4) [+ gap (1)]."""
    n_nodes: int
    """Manipulator nodes in the scene graph (dual flats are two plates)."""
    has_gap: bool
    description: str


TOOLS: dict[str, Tool] = {
    t.name: t
    for t in (
        Tool("rolling-pin", 3, 7, 1, False, "capsule; roll about its axis, yaw, vertical motion"),
        Tool("knife", 3, 7, 1, False, "thin blade box; translation"),
        Tool("dual-flats", 7, 8, 2, True, "two facing plates; translation, rotation, gap"),
        Tool("rolling-ball", 3, 7, 1, False, "sphere; translation"),
    )
}
TOOL_INDEX = {name: i for i, name in enumerate(TOOLS)}
"""Stable integer id of each tool, used for the one-hot tool-type encoding."""

SHAPES: tuple[str, ...] = ("ball", "two-balls", "cuboid", "random")

TABLE1: dict[tuple[str, str], int] = {
    ("rolling-pin", "ball"): 11398,
    ("knife", "ball"): 8973,
    ("rolling-ball", "ball"): 8083,
    ("dual-flats", "two-balls"): 2980,
    ("rolling-pin", "cuboid"): 7937,
    ("knife", "cuboid"): 5072,
    ("rolling-ball", "cuboid"): 8923,
    ("dual-flats", "random"): 4000,
}
"""Interaction samples with tool-dough contact per (tool, shape) cell, paper Table 1."""


@dataclass(frozen=True)
class Task:
    name: str
    tool: str
    shape: str
    yield_stress: float
    goal: str


TASKS: dict[str, Task] = {
    t.name: t
    for t in (
        Task("rolling", "rolling-pin", "ball", 50.0, "roll and spread a ball into a cake"),
        Task("cutting", "knife", "ball", 50.0, "separate a ball into at least two parts"),
        Task("gathering", "dual-flats", "random", 50.0, "gather scattered pieces into one shape"),
        Task("shaping", "rolling-ball", "ball", 50.0, "press a ball into a cake"),
    )
}


def get_tool(name: str) -> Tool:
    if name not in TOOLS:
        raise UserError(f"unknown tool {name!r}; valid tools: {', '.join(TOOLS)}")
    return TOOLS[name]


def get_task(name: str) -> Task:
    if name not in TASKS:
        raise UserError(f"unknown task {name!r}; valid tasks: {', '.join(TASKS)}")
    return TASKS[name]


def valid_shapes(tool: str) -> list[str]:
    return [s for s in SHAPES if (tool, s) in TABLE1]


def check_pair(tool: str, shape: str) -> tuple[Tool, str]:
    """Validate a (tool, shape) cell of Table 1; the error lists the valid shapes."""
    t = get_tool(tool)
    if shape not in SHAPES:
        raise UserError(f"unknown shape {shape!r}; valid shapes: {', '.join(SHAPES)}")
    if (tool, shape) not in TABLE1:
        raise UserError(
            f"tool {tool!r} is not paired with shape {shape!r} in Table 1; "
            f"valid shapes for {tool}: {', '.join(valid_shapes(tool))}"
        )
    return t, shape


def cells() -> list[tuple[str, str]]:
    """Table 1's cells in a stable order (row by row, as the paper prints it)."""
    return [(t, s) for s in SHAPES for t in TOOLS if (t, s) in TABLE1]
