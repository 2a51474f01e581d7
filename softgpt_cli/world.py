"""The paper's world as data: the tool registry, initial shapes, Table 1 and the four tasks.

Everything that names a tool, a shape or a task goes through this module, so a
typo is caught in one place with a message that lists what is valid.
"""
from __future__ import annotations

from dataclasses import dataclass

from softgpt_cli.errors import UserError
from softgpt_cli.tools.base import Tool
from softgpt_cli.tools.dual_flats import DualFlats
from softgpt_cli.tools.knife import Knife
from softgpt_cli.tools.rolling_ball import RollingBall
from softgpt_cli.tools.rolling_pin import RollingPin


TOOLS: dict[str, Tool] = {}
"""The registered tools by name (instances over a floor at height 0: their specs and geometry)."""
TOOL_INDEX: dict[str, int] = {}
"""Stable integer id of each tool, used for the one-hot tool-type encoding (registration order)."""


def register_tool(cls: type[Tool]) -> Tool:
    """Make a :class:`~softgpt_cli.tools.base.Tool` subclass known by its name; returns its instance."""
    if cls.name in TOOLS:
        raise ValueError(f"a tool named {cls.name!r} is already registered")
    TOOLS[cls.name] = cls()
    TOOL_INDEX[cls.name] = len(TOOL_INDEX)
    return TOOLS[cls.name]


def unregister_tool(name: str) -> None:
    """Forget the last registered tool (a test's toy tool); the paper's four stay."""
    if list(TOOL_INDEX)[-1] != name or name in PAPER_TOOLS:
        raise ValueError(f"only the last registered non-paper tool can be unregistered, not {name!r}")
    del TOOLS[name], TOOL_INDEX[name]


for _cls in (RollingPin, Knife, DualFlats, RollingBall):  # this order is the one-hot order of old files
    register_tool(_cls)
PAPER_TOOLS = tuple(TOOLS)
"""The paper's four tools."""


def make_tool(name: str, floor_y: float = 0.0) -> Tool:
    """The tool ``name`` over a floor at height ``floor_y`` (what the simulator places)."""
    return type(get_tool(name))(floor_y)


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
    return [s for s in SHAPES if s in get_tool(tool).shapes]


def check_pair(tool: str, shape: str) -> tuple[Tool, str]:
    """Validate a (tool, shape) cell of Table 1; the error lists the valid shapes."""
    t = get_tool(tool)
    if shape not in SHAPES:
        raise UserError(f"unknown shape {shape!r}; valid shapes: {', '.join(SHAPES)}")
    if shape not in t.shapes:
        raise UserError(
            f"tool {tool!r} is not paired with shape {shape!r} in Table 1; "
            f"valid shapes for {tool}: {', '.join(valid_shapes(tool))}"
        )
    return t, shape


def cells() -> list[tuple[str, str]]:
    """Table 1's cells in a stable order (row by row, as the paper prints it)."""
    return [(t, s) for s in SHAPES for t in TOOLS if (t, s) in TABLE1]
