"""No module of ``ehafdi/hypotheses/`` imports another in a circle (issue 11), counting the imports
inside functions too (a lazy import only hides a circle, it does not break it)."""

from __future__ import annotations

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[2] / "ehafdi" / "hypotheses"
NAME = "ehafdi.hypotheses"


def _graph() -> dict[str, set[str]]:
    modules = {p.stem for p in PKG.glob("*.py")}
    graph: dict[str, set[str]] = {}
    for path in PKG.glob("*.py"):
        deps: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                for alias in node.names:
                    if alias.name.startswith(NAME + "."):
                        deps.add(alias.name.split(".")[2])
                    elif alias.name == NAME:
                        deps.add("__init__")
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                if node.module == NAME:  # from ehafdi.hypotheses import ast → the submodule
                    for alias in node.names:
                        deps.add(alias.name if alias.name in modules else "__init__")
                elif node.module.startswith(NAME + "."):
                    deps.add(node.module.split(".")[2])
            elif isinstance(node, ast.ImportFrom) and node.level:
                raise AssertionError(f"{path.name}: relative imports are not used in ehafdi")
        graph[path.stem] = deps - {path.stem}
    return graph


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for d in sorted(graph.get(m, ())):
            if state.get(d) == 1:
                return [*stack[stack.index(d) :], d]
            if d not in state:
                found = visit(d)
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


def test_no_import_circle_inside_hypotheses():
    graph = _graph()
    assert {"ast", "check", "compile", "sweep", "batch", "stream"} <= set(graph)
    assert _cycle(graph) is None, " -> ".join(_cycle(graph) or [])
    # the two circles of issue 11 are gone in both directions
    assert "check" not in graph["ast"] and "compile" not in graph["sweep"]
    # only the package's __init__ imports the package's public surface
    assert all("__init__" not in deps for m, deps in graph.items() if m != "__init__")


def test_the_cycle_finder_finds_one():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None
