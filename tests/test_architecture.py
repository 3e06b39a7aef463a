"""The import graph of ``ehafdi/``: no circle, and the layers import only what they may.

The graph is read from the source with :mod:`ast` (nothing is imported): every ``import`` and
``from ... import`` anywhere in a module counts, lazy imports inside functions included; only
imports under ``if TYPE_CHECKING:`` (never executed) are left out. An edge goes to the module
named; ``from package import name`` goes to ``package.name`` when that is a module, else to the
package. The parents of an imported module (whose ``__init__`` Python also runs) are not edges:
every module imports ``ehafdi.errors`` and so, implicitly, ``ehafdi/__init__.py``.
"""

from __future__ import annotations

import ast
import textwrap
from collections.abc import Iterable, Mapping
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "ehafdi"

# Circles tolerated for now: none. A circle not listed here fails, and a listed one that no longer
# exists fails too (so the list cannot go stale).
KNOWN_CIRCLES: set[frozenset[str]] = set()

# layer → the ehafdi layers it may import (besides itself). ``session`` is ehafdi/session.py.
CLI_MAY_IMPORT = {"study", "reports", "scenario", "errors", "session"}
# layer → the layers it must not import
FORBIDDEN = {
    "analysis": {"plant", "estimators", "bank", "study", "cli", "session"},
    "hypotheses": {"plant", "estimators", "bank", "study", "cli", "session"},
    "system": {"plant", "estimators", "bank", "study", "cli", "session", "reports"},
    "reports": {"study", "bank", "cli", "session"},
    "study": {"cli"},
    "bank": {"study", "cli", "session"},
    "estimators": {"bank", "study", "cli", "session"},
    "plant": {"estimators", "bank", "study", "cli", "session"},
    "scenario": {"plant", "estimators", "bank", "study", "cli", "session"},
}


# --- the graph ---------------------------------------------------------------------------------


def _module_name(path: Path, root: Path, package: str) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join([package, *parts])


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _imports(tree: ast.AST) -> Iterable[ast.Import | ast.ImportFrom]:
    """Every import node, skipping the bodies of ``if TYPE_CHECKING:``."""
    stack = [tree]
    while stack:
        node = stack.pop()
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            stack.extend(node.orelse)
            continue
        if isinstance(node, ast.Import | ast.ImportFrom):
            yield node
        stack.extend(ast.iter_child_nodes(node))


def module_graph(root: Path, package: str) -> dict[str, set[str]]:
    """Module → the modules of ``package`` it imports, from the ``.py`` files under ``root``."""
    files = {_module_name(p, root, package): p for p in sorted(root.rglob("*.py"))}
    graph: dict[str, set[str]] = {}
    for mod, path in files.items():
        is_pkg = path.name == "__init__.py"
        edges: set[str] = set()
        for node in _imports(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                base = node.module or ""
                if node.level:  # relative: from the module's package, up level - 1
                    pkg = mod.split(".") if is_pkg else mod.split(".")[:-1]
                    pkg = pkg[: len(pkg) - (node.level - 1)]
                    base = ".".join([*pkg, *([base] if base else [])])
                targets = [
                    f"{base}.{a.name}" if f"{base}.{a.name}" in files else base for a in node.names
                ]
            edges.update(t for t in targets if t in files and t != mod)
        graph[mod] = edges
    return graph


def circles(graph: Mapping[str, set[str]]) -> list[frozenset[str]]:
    """The strongly connected components with more than one module (Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    out: list[frozenset[str]] = []
    counter = 0

    def visit(v: str) -> None:
        nonlocal counter
        index[v] = low[v] = counter
        counter += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(frozenset(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def layer(module: str) -> str:
    """``ehafdi.cli.roc`` → ``cli``; ``ehafdi.session`` → ``session``; ``ehafdi`` → ``""``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def layer_violations(graph: Mapping[str, set[str]]) -> list[str]:
    """``"a -> b"`` for every import that breaks :data:`CLI_MAY_IMPORT` or :data:`FORBIDDEN`."""
    bad = []
    for mod, targets in sorted(graph.items()):
        src = layer(mod)
        for t in sorted(targets):
            dst = layer(t)
            if dst == src:
                continue
            if src == "cli" and dst not in CLI_MAY_IMPORT:
                bad.append(f"{mod} -> {t}")
            elif dst in FORBIDDEN.get(src, ()):
                bad.append(f"{mod} -> {t}")
    return bad


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    return module_graph(ROOT, "ehafdi")


# --- the rules on ehafdi/ ----------------------------------------------------------------------


def test_the_graph_sees_lazy_imports_and_skips_type_checking_ones(graph):
    # a function-level import (cli.roc imports the study inside the command) is an edge...
    assert "ehafdi.session" in graph["ehafdi.cli._common"]
    assert "ehafdi.study.roc" in graph["ehafdi.session"]  # lazy, inside Session.roc
    # ...and an import only for type hints is not (study.roc names Session under TYPE_CHECKING)
    assert "ehafdi.session" not in graph["ehafdi.study.roc"]
    assert len(graph) > 60  # every module of the package was read


def test_no_import_circle(graph):
    found = set(circles(graph))
    new = found - KNOWN_CIRCLES
    assert not new, "import circles: " + "; ".join(" <-> ".join(sorted(c)) for c in new)
    gone = KNOWN_CIRCLES - found
    assert not gone, f"remove from KNOWN_CIRCLES (they are broken now): {gone}"


def test_cli_imports_only_study_reports_scenario_errors_and_the_session(graph):
    bad = [v for v in layer_violations(graph) if v.startswith("ehafdi.cli")]
    assert not bad, bad


@pytest.mark.parametrize("src", ["analysis", "hypotheses", "system", "reports"])
def test_lower_layers_import_nothing_above_them(graph, src):
    bad = [v for v in layer_violations(graph) if layer(v.split(" -> ")[0]) == src]
    assert not bad, bad


def test_no_layer_imports_against_the_flow(graph):
    assert layer_violations(graph) == []


# --- the checker itself, on a fake package -----------------------------------------------------


def _fake_package(tmp_path: Path, files: Mapping[str, str]) -> Path:
    root = tmp_path / "fakepkg"
    for rel, text in files.items():
        p = root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(textwrap.dedent(text))
    return root


FAKE = {
    "__init__.py": "",
    "errors.py": "",
    "analysis/__init__.py": "",
    "analysis/roc.py": "from fakepkg.errors import X\n",
    "study/__init__.py": "",
    "study/roc.py": """
        from typing import TYPE_CHECKING
        from fakepkg.analysis import roc
        if TYPE_CHECKING:
            from fakepkg.cli import app  # types only: no edge
        """,
    "cli/__init__.py": "",
    "cli/app.py": """
        def main():
            from fakepkg.study.roc import run  # lazy: an edge
        """,
}


def test_a_clean_fake_package_passes(tmp_path):
    g = module_graph(_fake_package(tmp_path, FAKE), "fakepkg")
    assert g["fakepkg.cli.app"] == {"fakepkg.study.roc"}
    assert g["fakepkg.study.roc"] == {"fakepkg.analysis.roc"}
    assert circles(g) == [] and layer_violations(g) == []


def test_a_deliberate_back_arrow_is_caught(tmp_path):
    # analysis/roc.py now imports the study inside a function: a back-arrow and a circle
    # (study.roc → analysis.roc → study.roc), relative import spelling included
    files = dict(FAKE)
    files["analysis/roc.py"] = """
        from fakepkg.errors import X

        def helper():
            from ..study import roc
        """
    g = module_graph(_fake_package(tmp_path, files), "fakepkg")
    assert g["fakepkg.analysis.roc"] == {"fakepkg.errors", "fakepkg.study.roc"}
    assert circles(g) == [frozenset({"fakepkg.analysis.roc", "fakepkg.study.roc"})]
    assert layer_violations(g) == ["fakepkg.analysis.roc -> fakepkg.study.roc"]


def test_a_cli_import_outside_its_list_is_caught(tmp_path):
    files = dict(FAKE, **{"bank/__init__.py": "", "cli/app.py": "import fakepkg.bank\n"})
    g = module_graph(_fake_package(tmp_path, files), "fakepkg")
    assert layer_violations(g) == ["fakepkg.cli.app -> fakepkg.bank"]
