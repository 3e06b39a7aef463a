"""Text → lark parse tree → raw AST, with every lark exception translated at this boundary.

The grammar lives in ``grammar.lark`` (LALR, ``propagate_positions=True``) and is built once. The
AST is built *after* parsing by a :class:`lark.Transformer` that receives ``meta`` (positions do not
reach a transformer passed into ``Lark(...)``). Only :class:`lark.exceptions.UnexpectedInput` (a
syntax error) is caught here; anything else escaping is a bug in ehafdi and keeps its traceback.
"""

from __future__ import annotations

import functools
import math
from importlib import resources

from ehafdi.errors import HypothesisError, Span
from ehafdi.hypotheses import ast

__all__ = ["MAX_DEPTH", "MAX_NUMBER_CHARS", "build_parser", "parse", "parse_tree"]

MAX_NUMBER_CHARS = 40
"""Longest number or duration literal accepted (a double has 17 significant digits; longer ones
are typos, and would reach Python's 4300-digit limit on int conversion)."""

MAX_DEPTH = 200
"""Deepest nesting accepted; deeper texts are rejected with a position (they would overflow the
recursive passes, and no real hypothesis comes near it)."""

# Readable names of the grammar's terminals, for "expected ..." messages.
_TERMINAL_NAMES = {
    "NAME": "a name",
    "NUMBER": "a number",
    "DURATION": "a duration",
    "CMP": "a comparison (> >= < <=)",
    "PLUS": "'+'",
    "MINUS": "'-'",
    "STAR": "'*'",
    "SLASH": "'/'",
    "LPAR": "'('",
    "RPAR": "')'",
    "COMMA": "','",
    "AMPERSAND": "'&'",
    "VBAR": "'|'",
    "TILDE": "'~'",
    "$END": "the end of the expression",
}


def _grammar_text() -> str:
    return resources.files("ehafdi.hypotheses").joinpath("grammar.lark").read_text("utf-8")


def build_parser(strict: bool = False):  # -> lark.Lark
    """Build the LALR parser from ``grammar.lark``; ``strict=True`` fails on any conflict."""
    import lark

    return lark.Lark(
        _grammar_text(),
        parser="lalr",
        propagate_positions=True,
        maybe_placeholders=True,
        strict=strict,
    )


@functools.cache
def _parser():  # built once per process
    return build_parser()


def _span_of_meta(meta) -> Span:
    return Span(meta.start_pos, meta.end_pos, meta.line, meta.column)


def _span_of_token(tok) -> Span:
    return Span(tok.start_pos, tok.end_pos, tok.line, tok.column)


def end_span(text: str) -> Span:
    """A one-character span just past the end of ``text`` (where an unexpected end is reported)."""
    lines = text.split("\n")
    return Span(len(text), len(text) + 1, len(lines), len(lines[-1]) + 1)


def _describe(expected) -> str:
    names = sorted({_TERMINAL_NAMES.get(t, repr(t)) for t in expected})
    if not names:
        return ""
    if len(names) == 1:
        return f"; expected {names[0]}"
    return "; expected one of " + ", ".join(names)


def _check_length(tok, what: str) -> None:
    if len(tok) > MAX_NUMBER_CHARS:
        short = str(tok)[:21] + "..."
        raise HypothesisError(
            f"{what} {short} has {len(tok)} characters (at most {MAX_NUMBER_CHARS})",
            _span_of_token(tok),
        )


def _make_transformer():
    import lark
    from lark import v_args

    @v_args(meta=True)
    class _ToAst(lark.Transformer):
        def number(self, meta, items):
            tok = items[0]
            _check_length(tok, "number")
            value = float(tok)
            if not math.isfinite(value):
                raise HypothesisError(
                    f"number {tok!s} is out of range (largest is about 1.8e308)",
                    _span_of_token(tok),
                )
            return ast.Number(_span_of_token(tok), value, str(tok))

        def duration(self, meta, items):
            tok = items[0]
            _check_length(tok, "duration")
            text = str(tok)
            # the unit is the trailing letters: "ms" (milliseconds) or "s" (seconds)
            scale, digits = (1e-3, text[:-2]) if text.endswith("ms") else (1.0, text[:-1])
            seconds = float(digits) * scale
            if not math.isfinite(seconds):
                raise HypothesisError(f"duration {text} is out of range", _span_of_token(tok))
            return ast.Duration(_span_of_token(tok), seconds, text)

        def name(self, meta, items):
            tok = items[0]
            return ast.Name(_span_of_token(tok), str(tok))

        def call(self, meta, items):
            tok, args = items
            return ast.Call(
                _span_of_meta(meta), str(tok), tuple(args or ()), name_span=_span_of_token(tok)
            )

        def arguments(self, meta, items):
            return list(items)

        def neg(self, meta, items):
            return ast.Neg(_span_of_meta(meta), items[1])

        def arith(self, meta, items):
            left, op, right = items
            return ast.Arith(_span_of_meta(meta), str(op), left, right)

        def compare(self, meta, items):
            left, op, right = items
            return ast.Compare(_span_of_meta(meta), str(op), left, right)

        def not_(self, meta, items):
            return ast.Not(_span_of_meta(meta), items[0])

        def and_(self, meta, items):
            return ast.And(_span_of_meta(meta), items[0], items[1])

        def or_(self, meta, items):
            return ast.Or(_span_of_meta(meta), items[0], items[1])

    return _ToAst()


def parse_tree(text: str, filename: str | None = None):  # -> lark.Tree | lark.Token
    """Stage 1: the lark parse tree of ``text`` (syntax errors as :class:`HypothesisError`)."""
    import lark.exceptions as lx

    try:
        return _parser().parse(text)
    except lx.UnexpectedEOF as exc:  # carries no position: place it at the end of the text
        raise HypothesisError(
            "unexpected end of the expression" + _describe(exc.expected),
            end_span(text),
            text,
            filename,
        ) from None
    except lx.UnexpectedCharacters as exc:
        pos = exc.pos_in_stream
        char = text[pos] if pos < len(text) else ""
        raise HypothesisError(
            f"unexpected character {char!r}" + _describe(exc.allowed or ()),
            Span(pos, pos + 1, exc.line, exc.column),
            text,
            filename,
        ) from None
    except lx.UnexpectedToken as exc:
        tok = exc.token
        if tok.type == "$END":
            message, span = "unexpected end of the expression", end_span(text)
        else:
            message, span = f"unexpected {str(tok)!r}", _span_of_token(tok)
        raise HypothesisError(message + _describe(exc.expected), span, text, filename) from None


def _check_depth(tree, text: str, filename: str | None) -> None:
    import lark

    stack = [(tree, 1)]
    while stack:
        node, depth = stack.pop()
        if not isinstance(node, lark.Tree):
            continue
        if depth > MAX_DEPTH:
            meta = node.meta
            span = _span_of_meta(meta) if not meta.empty else end_span(text)
            raise HypothesisError(
                f"expression nested too deeply (more than {MAX_DEPTH} levels)",
                span,
                text,
                filename,
            )
        stack.extend((child, depth + 1) for child in node.children)


def parse(text: str, filename: str | None = None) -> ast.Node:
    """Stage 2: the raw AST of ``text`` (names unresolved, windows unchecked).

    Raises
    ------
    HypothesisError
        On a syntax error, with ``file:line:col`` and the source line.
    """
    import lark.exceptions as lx

    tree = parse_tree(text, filename)
    _check_depth(tree, text, filename)
    try:
        return _make_transformer().transform(tree)
    except lx.VisitError as exc:  # only our own located errors are unwrapped; others are bugs
        if isinstance(exc.orig_exc, HypothesisError):
            err = exc.orig_exc
            raise HypothesisError(err.message, err.span, text, filename) from None
        raise
