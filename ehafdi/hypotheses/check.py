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
from collections.abc import Collection

from ehafdi.errors import HypothesisError, Span
from ehafdi.hypotheses import ast
from ehafdi.hypotheses.ast import resolve_window
from ehafdi.hypotheses.primitives import BOOL, FUNCTIONS, NUM, PARAM, WINDOW, in_range, range_text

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
    if isinstance(node, ast.Let):
        return kind_of(node.body)
    return NUM


def _describe(node: ast.Node) -> str:
    if isinstance(node, ast.Let):
        d = node.definition
        what = "a decision" if kind_of(node) == BOOL else "a number"
        return f"{node.name} ({what}, defined by the let at {d.line}:{d.column})"
    if isinstance(node, ast.Residual):
        return f"residual {node.name} (a number)"
    if isinstance(node, ast.Threshold):
        return f"threshold {node.name} (a number)"
    if isinstance(node, ast.Number):
        return f"the number {node.text}"
    return "a decision" if kind_of(node) == BOOL else "a number"


class _Checker:
    def __init__(
        self,
        residuals: Collection[str] | None,
        text: str,
        filename: str | None,
        lets: Collection[ast.LetDef] = (),
    ):
        self.residuals = None if residuals is None else tuple(residuals)
        self.known = None if residuals is None else set(residuals)
        self.text = text
        self.filename = filename
        self.lets: dict[str, ast.LetDef] = {}
        self.let_bodies: dict[str, ast.Node] = {}  # checked once, shared by every use
        self.let_stack: list[str] = []  # lets being checked, outermost first (recursion guard)
        for d in lets:
            self.let_name(d)
            if d.name in self.lets:
                first = self.lets[d.name].span
                raise self.error(
                    f"a second let for {d.name} (the first is at {first.line}:{first.column})",
                    d.span,
                )
            self.lets[d.name] = d

    def let_name(self, d: ast.LetDef) -> None:
        name = d.name
        if name in FUNCTIONS:
            raise self.error(f"let {name} shadows the function {FUNCTIONS[name].signature}", d.span)
        if name.startswith("T"):
            raise self.error(
                f"let {name}: a name starting with T is a threshold; name the let otherwise "
                f"(e.g. z{name[1:] or '1'})",
                d.span,
            )
        if self.known is not None and name in self.known:
            raise self.error(
                f"let {name} shadows the residual {name}; give the sub-expression another name",
                d.span,
            )

    def let_use(self, node: ast.Name) -> ast.Let:
        d = self.lets[node.id]
        where = f"defined at {d.span.line}:{d.span.column}"
        if node.id in self.let_stack:
            chain = " -> ".join([*self.let_stack[self.let_stack.index(node.id) :], node.id])
            raise self.error(
                f"let {node.id} refers to itself ({chain}; {where}); a let cannot be recursive",
                node.span,
            )
        body = self.let_bodies.get(node.id)
        if body is None:
            self.let_stack.append(node.id)
            outer = self.text, self.filename
            if d.source is not None:  # an inline let: its errors are located in its own text
                self.text, self.filename = d.source, d.filename
            try:
                body = self.visit(d.body, None)
            finally:
                self.let_stack.pop()
                self.text, self.filename = outer
            self.let_bodies[node.id] = body
        return ast.Let(node.span, node.id, body, d.span)

    def check_lets(self) -> None:
        """Check every let, used or not (an error in an unused definition is still an error)."""
        for name, d in self.lets.items():
            if name not in self.let_bodies:
                self.let_use(ast.Name(d.span, name))

    def residuals_of(self, node: ast.Node, seen: frozenset[str] = frozenset()) -> set[str]:
        """Residual names in a raw subtree, looking through lets (for a bare T)."""
        out: set[str] = set()
        for n in ast.walk(node):
            if not isinstance(n, ast.Name) or n.id == "T":
                continue
            if n.id in self.lets:
                if n.id not in seen:
                    out |= self.residuals_of(self.lets[n.id].body, seen | {n.id})
            elif self.is_residual(n.id):
                out.add(n.id)
        return out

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
        if name in self.lets:
            return self.let_use(node)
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
        names = sorted(self.residuals_of(compare))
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
    def param(self, node: ast.Node, prim, i: int) -> ast.Node:
        """A :data:`PARAM` argument: a literal number (a leading '-' allowed) or a threshold."""
        name = prim.params[i]
        bounds = dict(prim.ranges).get(name)
        allowed = f" ({range_text(name, bounds)})" if bounds else ""
        expected = (
            f"{prim.name}() argument {i + 1} ({name}) must be a constant: a number{allowed} or a "
            f"threshold name (e.g. T{name})"
        )
        value = node
        if isinstance(node, ast.Neg) and isinstance(node.operand, ast.Number):
            value = ast.Number(node.span, -node.operand.value, "-" + node.operand.text)
        if isinstance(value, ast.Number):
            if bounds and not in_range(value.value, bounds):
                raise self.error(
                    f"{prim.name}() argument {i + 1} ({name}) is {value.text}; expected "
                    f"{range_text(name, bounds)}",
                    node.span,
                )
            return value
        if isinstance(node, ast.Name):
            if node.id == "T":
                raise self.error(
                    f"{expected}; a bare T names the threshold of a comparison, so name this one",
                    node.span,
                )
            if (
                node.id.startswith("T")
                and node.id not in self.lets
                and not self.is_residual(node.id)
            ):
                return ast.Threshold(node.span, node.id)
        got = "a signal" if not isinstance(node, ast.Name) else f"{node.id!r}"
        raise self.error(f"{expected}, got {got}", node.span)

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
            if kind == PARAM:
                args.append(self.param(arg, prim, i))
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
    lets: Collection[ast.LetDef] = (),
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
    lets
        Named sub-expressions (``let`` lines of a ``.hyp`` file), raw; a use of a name becomes
        an :class:`~ehafdi.hypotheses.ast.Let` node holding the checked definition, shared by
        every use. A let may use earlier or later lets, never itself (directly or not).

    Raises
    ------
    HypothesisError
        The first problem found, located in ``text``.
    """
    checker = _Checker(residuals, text, filename, lets)
    tree = checker.visit(raw, None)
    checker.check_lets()
    if kind_of(tree) != BOOL:
        raise checker.error(
            "the expression must be a decision (a comparison such as Rx3 > T, or a combination "
            "of them with ~ & |), but it is a number",
            tree.span,
        )
    if not any(isinstance(n, ast.Residual) for n in ast.walk(tree)):
        raise checker.error("the expression involves no residual", tree.span)
    return tree
