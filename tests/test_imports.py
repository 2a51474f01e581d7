"""No import cycles between softgpt_cli's modules (read with ast, nothing is imported).

Two graphs are checked. Module-level imports (including those under ``if``/``try``)
must never form a cycle: that is a load-order bug. Imports inside functions (which
the stages use on purpose, to keep heavy libraries out of ``softgpt --help``) run
after every module has loaded, so a cycle through them works, but it still means
two modules each reach into the other; those are refused too, so that the layers
stay one-way (world/tools -> sim -> stages -> pipeline).
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

import softgpt_cli

ROOT = Path(softgpt_cli.__file__).parent


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(tree: ast.Module, module_level: bool):
    """Import nodes; with ``module_level`` only those outside any function or class body."""
    if not module_level:
        yield from (n for n in ast.walk(tree) if isinstance(n, (ast.Import, ast.ImportFrom)))
        return
    todo = list(tree.body)
    while todo:
        node = todo.pop()
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node
        elif not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef, ast.Lambda)):
            todo.extend(ast.iter_child_nodes(node))


def import_graph(module_level: bool = True) -> dict[str, set[str]]:
    """softgpt_cli module -> the softgpt_cli modules it imports (at module level, or anywhere)."""
    files = {module_name(p): p for p in ROOT.rglob("*.py")}
    graph: dict[str, set[str]] = {m: set() for m in files}
    for mod, path in files.items():
        package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
        for node in _imports(ast.parse(path.read_text()), module_level):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                base = node.module or ""
                if node.level:
                    base = ".".join(package.split(".")[: len(package.split(".")) - node.level + 1] + [base]).strip(".")
                # "from pkg import mod" imports the submodule pkg.mod when there is one
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in files else base for a in node.names]
            for t in targets:
                while t and t not in files:  # "import a.b.c" loads a, a.b and a.b.c
                    t = t.rpartition(".")[0]
                if t and t != mod:
                    graph[mod].add(t)
                    parent = t.rpartition(".")[0]
                    while parent:  # importing a.b runs a/__init__.py first (unless we are inside a)
                        if parent in files and not (mod + ".").startswith(parent + "."):
                            graph[mod].add(parent)
                        parent = parent.rpartition(".")[0]
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle as [m0, m1, ..., m0], or None (depth-first search with colours)."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                return stack[stack.index(n):] + [n]
            if n not in state:
                found = visit(n)
                if found:
                    return found
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state:
            found = visit(m)
            if found:
                return found
    return None


@pytest.mark.parametrize("module_level", [True, False], ids=["module-level", "including-function-level"])
def test_no_import_cycles(module_level):
    cycle = find_cycle(import_graph(module_level))
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_the_checker_finds_a_cycle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None
    graph = import_graph()
    assert "softgpt_cli.world" in graph["softgpt_cli.sim.env"]  # it reads real imports
    assert "softgpt_cli.skeleton" in graph["softgpt_cli.finetune.latent"]  # and counts package __init__s
    assert "softgpt_cli.sim.engine" not in graph["softgpt_cli.sim.env"]  # imported inside __init__ only
    assert "softgpt_cli.sim.engine" in import_graph(module_level=False)["softgpt_cli.sim.env"]
