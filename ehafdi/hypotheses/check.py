"""The semantic pass: raw AST → checked AST (names resolved, kinds and windows checked).

Rules (the language is fixed by issue 4):

- an identifier that is a declared residual is a :class:`~ehafdi.hypotheses.ast.Residual`;
- any other identifier starting with ``T`` is a :class:`~ehafdi.hypotheses.ast.Threshold`;
- a bare ``T`` is the threshold of the one residual its (nearest enclosing) comparison involves,
  named ``T`` + the residual without a leading ``R`` (``Rx3 > T`` → ``Tx3``, ``abs(B1) < T`` → ``TB1``);
- any other identifier is an unknown residual (with a close-match suggestion);
- arithmetic takes numbers, comparisons take numbers and give decisions, ``~ & |`` take decisions;
  functions take what :data:`~ehafdi.hypotheses.primitives.FUNCTIONS` says;
- a window is a literal positive whole number of samples or a positive duration;
- the whole expression is a decision and involves at least one residual.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Collection

from ehafdi.errors import HypothesisError, Span
from ehafdi.hypotheses import ast
from ehafdi.hypotheses.primitives import BOOL, FUNCTIONS, NUM, WINDOW

__all__ = ["check", "kind_of", "resolve_window", "threshold_for"]

_CMP_SYMBOL = {"&": "'&'", "|": "'|'", "~": "'~'"}


def threshold_for(residual: str) -> str:
    """The paper's threshold name for a residual: ``Rx3`` → ``Tx3``, ``B1`` → ``TB1``."""
    return "T" + (residual[1:] if residual.startswith("R") and len(residual) > 1 else residual)


def kind_of(node: ast.Node) -> str:
    """:data:`NUM` or :data:`BOOL` for a checked node (:data:`WINDOW` for a window)."""
    if isinstance(node, (ast.Compare, ast.Not, ast.And, ast.Or)):
        return BOOL
    if isinstance(node, ast.Call):
        return FUNCTIONS[node.func].result
    if isinstance(node, ast.Window):
        return WINDOW
    return NUM


def _describe(node: ast.Node) -> str:
    if isinstance(node, ast.Residual):
        return f"residual {node.name} (a number)"
    if isinstance(node, ast.Threshold):
        return f"threshold {node.name} (a number)"
    if isinstance(node, ast.Number):
        return f"the number {node.text}"
    return "a decision" if kind_of(node) == BOOL else "a number"


def resolve_window(window: ast.Window, rate: float | None) -> int:
    """The length of ``window`` in samples; a duration is converted with ``rate`` (Hz).

    Raises
    ------
    HypothesisError
        When a duration has no rate, or is not a whole number (≥ 1) of samples at that rate.
    """
    if window.samples is not None:
        return window.samples
    if rate is None:
        raise HypothesisError(
            f"window {window.text} is a duration: it needs the residuals' sample rate (pass rate=...)",
            window.span,
        )
    if not (isinstance(rate, (int, float)) and math.isfinite(rate) and rate > 0):
        raise HypothesisError(f"sample rate must be a positive number of Hz, got {rate!r}")
    exact = window.seconds * rate
    n = round(exact)
    # a duration must land on a whole sample count; 1e-9 relative absorbs decimal-to-binary rounding
    if n < 1 or abs(exact - n) > 1e-9 * max(1.0, abs(exact)):
        raise HypothesisError(
            f"window {window.text} is {exact:g} samples at {rate:g} Hz; "
            "expected a whole number of samples (at least 1)",
            window.span,
        )
    return n


class _Checker:
    def __init__(self, residuals: Collection[str] | None, text: str, filename: str | None):
        self.residuals = None if residuals is None else tuple(residuals)
        self.known = None if residuals is None else set(residuals)
        self.text = text
        self.filename = filename

    def error(self, message: str, span: Span) -> HypothesisError:
        return HypothesisError(message, span, self.text, self.filename)

    def is_residual(self, name: str) -> bool:
        if self.known is None:
            return not name.startswith("T")
        return name in self.known

    # --- names -----------------------------------------------------------------------------
    def resolve_name(self, node: ast.Name, compare: ast.Compare | None) -> ast.Node:
        name = node.id
        if name in FUNCTIONS:
            raise self.error(
                f"{name} is a function: call it as {FUNCTIONS[name].signature}", node.span
            )
        if self.is_residual(name):
            return ast.Residual(node.span, name)
        if name == "T":
            return self.bare_t(node, compare)
        if name.startswith("T"):
            return ast.Threshold(node.span, name)
        message = f"unknown residual {name!r}"
        if self.residuals:
            close = difflib.get_close_matches(name, self.residuals, n=1, cutoff=0.5)
            if close:
                message += f" (did you mean {close[0]!r}?)"
            else:
                message += f"; known residuals: {', '.join(sorted(self.residuals))}"
        raise self.error(message, node.span)

    def bare_t(self, node: ast.Name, compare: ast.Compare | None) -> ast.Threshold:
        if compare is None:
            raise self.error(
                "a bare T must be compared with exactly one residual (e.g. Rx3 > T); "
                "here it is not in a comparison",
                node.span,
            )
        names = sorted(
            {
                n.id
                for n in ast.walk(compare)
                if isinstance(n, ast.Name) and n.id != "T" and self.is_residual(n.id)
            }
        )
        if len(names) != 1:
            found = "involves no residual" if not names else "involves " + ", ".join(names)
            hint = f" (e.g. {threshold_for(names[0])})" if names else ""
            raise self.error(
                f"ambiguous bare T: its comparison {found}; a bare T needs exactly one residual, "
                f"so name the threshold{hint}",
                node.span,
            )
        return ast.Threshold(node.span, threshold_for(names[0]), bare=True)

    # --- windows ---------------------------------------------------------------------------
    def window(self, node: ast.Node, func: str) -> ast.Window:
        expected = "expected a positive whole number of samples or a duration (e.g. 30 or 30ms)"
        if isinstance(node, ast.Number):
            if node.is_integer_literal and node.value >= 1:
                return ast.Window(node.span, int(node.text), None, node.text)
            raise self.error(f"bad window {node.text} in {func}(): {expected}", node.span)
        if isinstance(node, ast.Duration):
            if node.seconds > 0:
                return ast.Window(node.span, None, node.seconds, node.text)
            raise self.error(f"bad window {node.text} in {func}(): {expected}", node.span)
        if isinstance(node, ast.Neg):
            raise self.error(f"bad window in {func}(): it is negative; {expected}", node.span)
        raise self.error(f"bad window in {func}(): it must be a literal; {expected}", node.span)

    # --- the walk --------------------------------------------------------------------------
    def visit(self, node: ast.Node, compare: ast.Compare | None) -> ast.Node:
        if isinstance(node, ast.Number):
            return node
        if isinstance(node, ast.Duration):
            raise self.error(
                f"a duration ({node.text}) is only allowed as a window argument, "
                "e.g. mean(Rp1, 30ms)",
                node.span,
            )
        if isinstance(node, ast.Name):
            return self.resolve_name(node, compare)
        if isinstance(node, ast.Neg):
            operand = self.visit(node.operand, compare)
            self.expect(operand, NUM, "unary '-'")
            return ast.Neg(node.span, operand)
        if isinstance(node, ast.Arith):
            left, right = self.visit(node.left, compare), self.visit(node.right, compare)
            self.expect(left, NUM, f"'{node.op}'")
            self.expect(right, NUM, f"'{node.op}'")
            return ast.Arith(node.span, node.op, left, right)
        if isinstance(node, ast.Compare):
            left, right = self.visit(node.left, node), self.visit(node.right, node)
            self.expect(left, NUM, f"'{node.op}'")
            self.expect(right, NUM, f"'{node.op}'")
            return ast.Compare(node.span, node.op, left, right)
        if isinstance(node, ast.Not):
            operand = self.visit(node.operand, None)
            self.expect(operand, BOOL, "'~'")
            return ast.Not(node.span, operand)
        if isinstance(node, (ast.And, ast.Or)):
            op = "&" if isinstance(node, ast.And) else "|"
            left, right = self.visit(node.left, None), self.visit(node.right, None)
            self.expect(left, BOOL, f"'{op}'")
            self.expect(right, BOOL, f"'{op}'")
            return type(node)(node.span, left, right)
        if isinstance(node, ast.Call):
            return self.call(node, compare)
        raise TypeError(f"not a raw AST node: {node!r}")  # a bug, not a user error

    def call(self, node: ast.Call, compare: ast.Compare | None) -> ast.Call:
        prim = FUNCTIONS.get(node.func)
        name_span = node.name_span or node.span
        if prim is None:
            message = f"unknown function {node.func!r}"
            close = difflib.get_close_matches(node.func, FUNCTIONS, n=1, cutoff=0.6)
            if close:
                message += f" (did you mean {close[0]!r}?)"
            message += f"; known functions: {', '.join(sorted(FUNCTIONS))}"
            raise self.error(message, name_span)
        if len(node.args) != len(prim.params):
            raise self.error(
                f"{prim.name}() takes {len(prim.params)} argument"
                f"{'s' if len(prim.params) != 1 else ''} {prim.signature}, got {len(node.args)}",
                node.span,
            )
        args: list[ast.Node] = []
        for i, (arg, kind) in enumerate(zip(node.args, prim.kinds, strict=True)):
            if kind == WINDOW:
                args.append(self.window(arg, prim.name))
                continue
            # a decision argument starts a new context: a bare T inside it binds to its own compare
            checked = self.visit(arg, compare if kind == NUM else None)
            if kind_of(checked) != kind:
                want = "a decision (e.g. Rx3 > T)" if kind == BOOL else "a number"
                raise self.error(
                    f"{prim.name}() argument {i + 1} ({prim.params[i]}) must be {want}, "
                    f"got {_describe(checked)}",
                    arg.span,
                )
            args.append(checked)
        return ast.Call(node.span, node.func, tuple(args), name_span=name_span)

    def expect(self, node: ast.Node, kind: str, where: str) -> None:
        if kind_of(node) == kind:
            return
        if kind == BOOL:
            hint = ""
            if isinstance(node, ast.Residual):
                hint = f" (compare it, e.g. {node.name} > T)"
            raise self.error(
                f"{where} needs decisions as operands, got {_describe(node)}{hint}", node.span
            )
        raise self.error(f"{where} needs numbers as operands, got a decision", node.span)


def check(
    raw: ast.Node,
    residuals: Collection[str] | None,
    text: str,
    filename: str | None = None,
) -> ast.Node:
    """Stage 3: resolve names, check kinds and windows; return the checked AST.

    Parameters
    ----------
    raw
        The tree from :func:`ehafdi.hypotheses.parser.parse`.
    residuals
        The residual names the caller declares known; ``None`` accepts every identifier that
        does not start with ``T`` as a residual.
    text, filename
        The source, for error messages.

    Raises
    ------
    HypothesisError
        The first problem found, located in ``text``.
    """
    checker = _Checker(residuals, text, filename)
    tree = checker.visit(raw, None)
    if kind_of(tree) != BOOL:
        raise checker.error(
            "the expression must be a decision (a comparison such as Rx3 > T, or a combination "
            "of them with ~ & |), but it is a number",
            tree.span,
        )
    if not any(isinstance(n, ast.Residual) for n in ast.walk(tree)):
        raise checker.error("the expression involves no residual", tree.span)
    return tree
