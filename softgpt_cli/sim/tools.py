"""Names engine.py imports from here; tools live in softgpt_cli/tools/, rotations in softgpt_cli/quat.py.

Only sim/engine.py (rewritten separately) still imports this module; once it imports
``softgpt_cli.world.make_tool``, ``softgpt_cli.tools.base.FLOOR_BOUND`` and ``softgpt_cli.quat``
itself, this file goes. It defines nothing of its own.
"""
from softgpt_cli.quat import qconj, qexp, qlog, qmat, qmul  # noqa: F401
from softgpt_cli.tools.base import FLOOR_BOUND  # noqa: F401
from softgpt_cli.world import make_tool as ToolModel  # noqa: F401
