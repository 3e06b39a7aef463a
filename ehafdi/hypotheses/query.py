"""Questions a study asks about a checked hypothesis, answered from its AST (never from its text).

Every function takes a checked tree (:func:`ehafdi.hypotheses.check.check`) or anything with a
``tree`` attribute holding one (a compiled :class:`~ehafdi.hypotheses.compile.Hypothesis`).

* :func:`conjuncts`: the top-level ``&`` operands (the gates every alarm must pass).
* :func:`residual_of`: the residual a threshold is compared with directly (``Rx3 > Tx3``).
* :func:`consec_length`: ``n`` of a top-level ``consec(R > T, n)`` (1 for a bare ``R > T``).
* :func:`thresholds_of`, :func:`residuals_of`, :func:`windows_of`, :func:`max_window`.
* :func:`threshold_name`: the paper's name of a residual's threshold (``Rx3`` → ``Tx3``).
"""

from __future__ import annotations

from typing import Any

from ehafdi.hypotheses import ast
from ehafdi.hypotheses.check import threshold_for

__all__ = [
    "conjuncts",
    "consec_length",
    "max_window",
    "residual_of",
    "residuals_of",
    "threshold_name",
    "thresholds_of",
    "windows_of",
]


def _tree(hyp: Any) -> ast.Node:
    tree = getattr(hyp, "tree", hyp)
    if not isinstance(tree, ast.Node):
        raise TypeError(f"expected a checked hypothesis tree, got {type(hyp).__name__}")
    return tree


def _strip(node: ast.Node) -> ast.Node:
    """``node`` without the ``let`` bindings around it (a let is its body), when the language
    has them."""
    while type(node).__name__ == "Let":
        node = node.body  # type: ignore[attr-defined]
    return node


def _first_seen(tree: ast.Node, cls: type, attr: str) -> tuple[str, ...]:
    out: list[str] = []
    for node in ast.walk(tree):
        if isinstance(node, cls) and getattr(node, attr) not in out:
            out.append(getattr(node, attr))
    return tuple(out)


def thresholds_of(hyp: Any) -> tuple[str, ...]:
    """Threshold names in order of first appearance (a bare ``T`` under its resolved name)."""
    return _first_seen(_tree(hyp), ast.Threshold, "name")


def residuals_of(hyp: Any) -> tuple[str, ...]:
    """Residual names in order of first appearance."""
    return _first_seen(_tree(hyp), ast.Residual, "name")


def windows_of(hyp: Any) -> tuple[ast.Window, ...]:
    """Every window argument (``mean(x, 30)``, ``consec(b, 2)``, ``30ms``), in pre-order."""
    return tuple(n for n in ast.walk(_tree(hyp)) if isinstance(n, ast.Window))


def max_window(hyp: Any, rate: float | None = None) -> int:
    """The longest window in samples (0 when there is none); ``rate`` [Hz] converts durations."""
    return max((w.resolve(rate) for w in windows_of(hyp)), default=0)


def conjuncts(hyp: Any) -> tuple[ast.Node, ...]:
    """The operands of the top-level conjunction (the whole tree when it is not an ``&``)."""
    out: list[ast.Node] = []
    stack = [_tree(hyp)]
    while stack:
        node = _strip(stack.pop())
        if isinstance(node, ast.And):
            stack += [node.right, node.left]  # left first
        else:
            out.append(node)
    return tuple(out)


def _exceeds(node: ast.Node) -> tuple[str, str] | None:
    """``(residual, threshold)`` when ``node`` is ``R > T`` (or ``T < R``) on the raw residual."""
    node = _strip(node)
    if not isinstance(node, ast.Compare):
        return None
    left, right = _strip(node.left), _strip(node.right)
    if node.op == ">" and isinstance(left, ast.Residual) and isinstance(right, ast.Threshold):
        return left.name, right.name
    if node.op == "<" and isinstance(left, ast.Threshold) and isinstance(right, ast.Residual):
        return right.name, left.name
    return None


def residual_of(hyp: Any, threshold: str) -> str | None:
    """The residual ``threshold`` is compared with directly (``R > T``, ``T < R``, ``R < T`` ...),
    or ``None`` when it is compared with something computed (``abs(B1) < T``, ``mean(...)``)."""
    for node in ast.walk(_tree(hyp)):
        if not isinstance(node, ast.Compare):
            continue
        sides = (_strip(node.left), _strip(node.right))
        for a, b in (sides, sides[::-1]):
            if isinstance(a, ast.Residual) and isinstance(b, ast.Threshold) and b.name == threshold:
                return a.name
    return None


def consec_length(hyp: Any, residual: str, threshold: str, rate: float | None = None) -> int | None:
    """``n`` when the hypothesis is ``consec(residual > threshold, n) & ...`` (1 for a bare
    ``residual > threshold & ...``), else ``None``.

    Only a test that is a top-level conjunct gates every alarm, so only then does the
    white-Gaussian ceiling of that one test bound the whole hypothesis (added gates only lower
    P_D); ``mean(R, 30) > T``, ``abs(R) > T`` or a test under ``|`` or ``~`` get ``None``.
    ``rate`` [Hz] converts a duration window (``consec(Rx3 > Tx3, 2ms)``).
    """
    want = (residual, threshold)
    for node in conjuncts(hyp):
        if _exceeds(node) == want:
            return 1
        if isinstance(node, ast.Call) and node.func == "consec" and _exceeds(node.args[0]) == want:
            window = node.args[1]
            assert isinstance(window, ast.Window)  # the checker made it one
            return window.resolve(rate)
    return None


def threshold_name(residual: str) -> str:
    """The name a bare ``T`` compared with ``residual`` gets: ``Rx3`` → ``Tx3``, ``B1`` → ``TB1``."""
    return threshold_for(residual)
