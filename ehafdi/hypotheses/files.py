"""``.hyp`` files: a named hypothesis, the faults it targets, its expression, its threshold sweeps.

The format, one statement per line (``#`` starts a comment anywhere)::

    # DH1: LVDT bias (F1), the paper's Eq. 3 in trailing form
    hypothesis DH1 targets F1
      consec(Rx3 > Tx3, 2) & abs(mean(Rp1, 30)) < Tp1
        & abs(B1) < 200
    note the paper's Eq. 3 as printed
    sweep Tx3 = 0 .. 0.15 step 0.005
    sweep Tp1 = 1.2, 1.5, 1.8, 2.1, 2.4, 2.7, 3.0
    magnitudes F1 = 0.07, 0.09
    fas NF, F2 = 5

- ``hypothesis NAME targets F1[, F2 ...]`` opens the file; the expression is the indented lines
  under it (it may span several).
- ``sweep T = a .. b step s`` (inclusive of b, computed in decimal so 0.1 steps land exactly) or
  ``sweep T = v1, v2, ...`` (any order; stored ascending). Every threshold of the expression needs
  one ``sweep`` line (a single value fixes it).
- ``magnitudes F = m1, m2, ...`` (optional, one line per fault) and ``fas NF, F2 = 5, ...``
  (optional: the false-alarm set, fault codes F1..F5 and NF).
- ``note TEXT`` (optional): a label, e.g. why a variant departs from the paper.
- ``let NAME = expression`` (optional, any number, anywhere in the file, one line each): a named
  sub-expression the expression (or another let) uses by name, e.g. ``let z1 = Rx1 / 0.05``. A let
  may not shadow a residual or a function, start with ``T`` (thresholds), or use itself.

Errors name ``file:line:col`` and draw carets under the offending text.
"""

from __future__ import annotations

import re
from collections.abc import Collection
from dataclasses import dataclass, field
from decimal import Decimal, InvalidOperation
from pathlib import Path

from ehafdi.errors import HypothesisError, Span
from ehafdi.hypotheses import ast
from ehafdi.hypotheses.check import check
from ehafdi.hypotheses.compile import Hypothesis
from ehafdi.hypotheses.parser import parse
from ehafdi.paper import RESIDUALS
from ehafdi.scenario.spec import FAULTS, NF, FaultCase

__all__ = ["MAX_SWEEP_VALUES", "PAPER_RESIDUALS", "HypFile", "load_hyp", "parse_hyp"]

PAPER_RESIDUALS = RESIDUALS  # defined once, in ehafdi.paper
"""The residuals of the paper's three dual EKFs (E1 | E2 | E3), the default names for checks."""

MAX_SWEEP_VALUES = 100_000
MAX_NUMBER_CHARS = 40
"""Longest number literal accepted (a double has 17 significant digits; longer literals are typos
or attacks on the decimal and int conversions)."""
_KEYWORDS = ("hypothesis", "let", "sweep", "magnitudes", "fas", "note")
_LET = re.compile(r"let(?P<s1>\s+)(?P<name>[A-Za-z_][A-Za-z0-9_]*)(?P<s2>\s*)=(?P<body>.*)$")
_TOKEN = re.compile(
    r"(?P<space>[ \t]+)"
    r"|(?P<dots>\.\.)"
    r"|(?P<num>[+-]?(?:\d+(?:\.(?!\.)\d*)?|\.\d+)(?:[eE][+-]?\d+)?)"
    r"|(?P<word>[A-Za-z_][A-Za-z0-9_]*)"
    r"|(?P<punct>[=,])"
)


@dataclass(frozen=True)
class HypFile:
    """A parsed ``.hyp`` file (syntax checked; names are checked by :meth:`compile`)."""

    name: str
    targets: tuple[str, ...]
    expression: str
    sweeps: dict[str, tuple[float, ...]]
    magnitudes: dict[str, tuple[float, ...]] = field(default_factory=dict)
    fas: tuple[FaultCase, ...] | None = None
    note: str | None = None
    path: str | None = None
    source: str = ""
    expression_source: str = ""  # the file text with everything but the expression blanked
    sweep_spans: dict[str, Span] = field(default_factory=dict)
    expression_span: Span | None = None
    lets: tuple[ast.LetDef, ...] = ()
    let_texts: dict[str, str] = field(default_factory=dict)

    def compile(self, residuals: Collection[str] | None = PAPER_RESIDUALS) -> Hypothesis:
        """Check names against ``residuals`` and compile; also check the sweeps cover the thresholds.

        Raises
        ------
        HypothesisError
            Located in the file.
        """
        text = self.expression_source
        try:
            tree = check(parse(text, self.path), residuals, text, self.path, self.lets)
        except HypothesisError as err:
            raise HypothesisError(err.message, err.span, self.source, self.path) from None
        hyp = Hypothesis(text, tree, self.path)
        hyp.source = self.source
        for name, span in self.sweep_spans.items():
            if name not in hyp.thresholds:
                raise HypothesisError(
                    f"sweep for {name}, which is not a threshold of the expression "
                    f"(its thresholds: {', '.join(hyp.thresholds) or 'none'})",
                    span,
                    self.source,
                    self.path,
                )
        for node in ast.walk(tree):
            if isinstance(node, ast.Threshold) and node.name not in self.sweeps:
                raise HypothesisError(
                    f"threshold {node.name} has no sweep line (add e.g. 'sweep {node.name} = 0.1')",
                    node.span,
                    self.source,
                    self.path,
                )
        return hyp


class _Lines:
    """Statement tokenizer with file positions."""

    def __init__(self, source: str, path: str | None):
        self.source = source
        self.path = path

    def error(self, message: str, span: Span) -> HypothesisError:
        return HypothesisError(message, span, self.source, self.path)

    @staticmethod
    def span(offset: int, length: int, line: int, col: int) -> Span:
        return Span(offset, offset + max(1, length), line, col)

    def tokens(self, text: str, offset: int, line: int) -> list[tuple[str, str, Span]]:
        out = []
        pos = 0
        while pos < len(text):
            m = _TOKEN.match(text, pos)
            if m is None:
                raise self.error(
                    f"unexpected character {text[pos]!r}", self.span(offset + pos, 1, line, pos + 1)
                )
            kind = m.lastgroup
            if kind != "space":
                out.append((kind, m.group(), self.span(offset + pos, m.end() - pos, line, pos + 1)))
            pos = m.end()
        return out


def _decimal(tok: tuple[str, str, Span], lines: _Lines) -> Decimal:
    kind, text, span = tok
    if kind != "num":
        raise lines.error(f"expected a number, got {_short(text)!r}", span)
    if len(text) > MAX_NUMBER_CHARS:
        raise lines.error(
            f"number {_short(text)} has {len(text)} characters (at most {MAX_NUMBER_CHARS})", span
        )
    try:
        value = Decimal(text)
    except InvalidOperation:  # the token regex only admits decimal literals; kept for clarity
        raise lines.error(f"bad number {text!r}", span) from None
    if not value.is_finite() or abs(value) > Decimal("1e300") or 0 < abs(value) < Decimal("1e-300"):
        raise lines.error(f"number {text} is out of range (expected 1e-300 <= |x| <= 1e300)", span)
    return value


def _number_list(toks, lines: _Lines, what: str) -> tuple[float, ...]:
    """``v1, v2, ...``: numbers separated by commas."""
    values = []
    expect_number = True
    for tok in toks:
        if expect_number:
            values.append(float(_decimal(tok, lines)))
        elif tok[1] != ",":
            raise lines.error(f"expected ',' between the {what}, got {tok[1]!r}", tok[2])
        expect_number = not expect_number
    if expect_number:
        span = toks[-1][2] if toks else None
        raise lines.error(f"expected a number after the last ',' in the {what}", span)
    return tuple(values)


def _sweep_values(toks, lines: _Lines, name: str, eol: Span) -> tuple[float, ...]:
    if not toks:
        raise lines.error(f"sweep {name} = needs values (a .. b step s, or v1, v2, ...)", eol)
    if len(toks) >= 2 and toks[1][0] == "dots":
        if len(toks) != 5 or toks[3][1] != "step":
            raise lines.error(
                f"a range is written 'sweep {name} = a .. b step s'", toks[min(len(toks) - 1, 3)][2]
            )
        a, b, s = _decimal(toks[0], lines), _decimal(toks[2], lines), _decimal(toks[4], lines)
        if s <= 0:
            raise lines.error(f"the step must be positive, got {toks[4][1]}", toks[4][2])
        if b < a:
            raise lines.error(
                f"the range end {toks[2][1]} is below its start {toks[0][1]}", toks[2][2]
            )
        # decimal arithmetic: 0 .. 0.15 step 0.005 has 31 values; |a|, |b|, s in [1e-300, 1e300]
        # keep the quotient below 1e601, inside the decimal context's exponent range
        quotient = (b - a) / s
        if quotient >= MAX_SWEEP_VALUES:
            raise lines.error(
                f"the range has more than {MAX_SWEEP_VALUES} values (at most {MAX_SWEEP_VALUES})",
                toks[4][2],
            )
        count = int(quotient) + 1
        return tuple(float(a + i * s) for i in range(count))
    values = _number_list(toks, lines, "sweep values")
    if len(set(values)) != len(values):
        raise lines.error(f"sweep {name} lists a value twice", toks[0][2])
    return tuple(sorted(values))


def _fault_code(tok, lines: _Lines, allow_nf: bool) -> str:
    kind, text, span = tok
    if kind == "word" and (text in FAULTS or (allow_nf and text == "NF")):
        return text
    known = ", ".join([*FAULTS, *(["NF"] if allow_nf else [])])
    raise lines.error(f"unknown fault {text!r}; expected one of {known}", span)


def parse_hyp(source: str, path: str | None = None) -> HypFile:
    """Parse the text of a ``.hyp`` file (the expression is parsed too, names are not checked).

    Raises
    ------
    HypothesisError
        With ``file:line:col``.
    """
    lines = _Lines(source, path)
    name: str | None = None
    targets: tuple[str, ...] = ()
    head_span: Span | None = None
    note: str | None = None
    sweeps: dict[str, tuple[float, ...]] = {}
    sweep_spans: dict[str, Span] = {}
    magnitudes: dict[str, tuple[float, ...]] = {}
    fas: tuple[FaultCase, ...] | None = None
    expr_lines: list[tuple[int, int]] = []  # (start offset of content, end offset) per line
    let_lines: list[tuple[str, Span, int, int]] = []  # name, its span, body start and end
    let_texts: dict[str, str] = {}
    in_expression = False

    offset = 0
    for lineno, raw in enumerate(source.split("\n"), start=1):
        line_offset = offset
        offset += len(raw) + 1
        text = raw.split("#", 1)[0].rstrip()
        if not text.strip():
            continue
        indent = len(text) - len(text.lstrip())
        if indent:
            if not in_expression:
                raise lines.error(
                    "unexpected indented line: only the expression, under the 'hypothesis' line, "
                    "is indented",
                    lines.span(line_offset + indent, len(text) - indent, lineno, indent + 1),
                )
            expr_lines.append((line_offset + indent, line_offset + len(text)))
            continue
        in_expression = False
        first = re.match(r"\S+", text)
        word = first.group().split("=")[0] if first else ""
        if word not in _KEYWORDS:  # checked before tokenizing, so the message names the word
            raise lines.error(
                f"unknown statement {word or text.split()[0]!r}; expected one of "
                f"{', '.join(_KEYWORDS)}",
                lines.span(line_offset, len(word) or 1, lineno, 1),
            )
        if word == "let":  # NAME = expression, the expression parsed like the hypothesis's
            m = _LET.match(text)
            if m is None:
                raise lines.error(
                    "expected 'let NAME = expression'",
                    lines.span(line_offset, len(text), lineno, 1),
                )
            name_col = m.start("name")
            lname = m.group("name")
            lspan = lines.span(line_offset + name_col, len(lname), lineno, name_col + 1)
            if lname in let_texts:
                raise lines.error(f"a second let for {lname}", lspan)
            body_start = line_offset + m.start("body")
            body_end = line_offset + len(text)
            if not m.group("body").strip():
                raise lines.error(f"let {lname} = needs an expression", lspan)
            let_lines.append((lname, lspan, body_start, body_end))
            let_texts[lname] = " ".join(m.group("body").split())
            continue
        if word == "note":  # free text: not tokenized
            if name is None:
                raise lines.error(
                    "the file must start with 'hypothesis NAME targets F...'",
                    lines.span(line_offset, 4, lineno, 1),
                )
            note = text[len("note") :].strip() or None
            continue
        toks = lines.tokens(text, line_offset, lineno)
        eol = lines.span(line_offset + len(text), 1, lineno, len(text) + 1)
        keyword = toks[0]
        if keyword[0] != "word" or keyword[1] not in _KEYWORDS:
            raise lines.error(
                f"unknown statement {keyword[1]!r}; expected one of {', '.join(_KEYWORDS)}",
                keyword[2],
            )
        if keyword[1] != "hypothesis" and name is None:
            raise lines.error("the file must start with 'hypothesis NAME targets F...'", keyword[2])
        if keyword[1] == "hypothesis":
            if name is not None:
                raise lines.error("a .hyp file holds one hypothesis", keyword[2])
            if len(toks) < 4 or toks[1][0] != "word" or toks[2][1] != "targets":
                raise lines.error(
                    "expected 'hypothesis NAME targets F1[, F2 ...]'",
                    toks[min(len(toks) - 1, 2)][2] if len(toks) > 1 else eol,
                )
            name, head_span = toks[1][1], toks[1][2]
            codes = []
            for i, tok in enumerate(toks[3:]):
                if i % 2:
                    if tok[1] != ",":
                        raise lines.error(
                            f"expected ',' between fault codes, got {tok[1]!r}", tok[2]
                        )
                else:
                    codes.append(_fault_code(tok, lines, allow_nf=False))
            if len(toks[3:]) % 2 == 0:
                raise lines.error("expected a fault code after ','", toks[-1][2])
            targets = tuple(codes)
            in_expression = True
        elif keyword[1] == "sweep":
            if len(toks) < 3 or toks[1][0] != "word" or toks[2][1] != "=":
                raise lines.error("expected 'sweep NAME = values'", toks[min(len(toks) - 1, 2)][2])
            tname = toks[1][1]
            if tname in sweeps:
                raise lines.error(f"a second sweep line for {tname}", toks[1][2])
            sweeps[tname] = _sweep_values(toks[3:], lines, tname, eol)
            sweep_spans[tname] = toks[1][2]
        elif keyword[1] == "magnitudes":
            if len(toks) < 4 or toks[2][1] != "=":
                raise lines.error(
                    "expected 'magnitudes F = m1, m2, ...'", toks[min(len(toks) - 1, 2)][2]
                )
            code = _fault_code(toks[1], lines, allow_nf=False)
            if code in magnitudes:
                raise lines.error(f"a second magnitudes line for {code}", toks[1][2])
            magnitudes[code] = _number_list(toks[3:], lines, "magnitudes")
        else:  # fas
            if fas is not None:
                raise lines.error("a second 'fas' line", keyword[2])
            items = _split_commas(toks[1:], lines, eol)
            cases = []
            for item in items:
                code = _fault_code(item[0], lines, allow_nf=True)
                if code == "NF":
                    if len(item) != 1:
                        raise lines.error("NF takes no magnitude", item[1][2])
                    cases.append(NF)
                    continue
                if len(item) != 3 or item[1][1] != "=":
                    raise lines.error(f"expected '{code} = magnitude'", item[-1][2])
                cases.append(FaultCase(code, float(_decimal(item[2], lines))))
            fas = tuple(cases)

    if name is None:
        raise lines.error(
            "no 'hypothesis NAME targets F...' line",
            Span(0, 1, 1, 1),
        )
    if not expr_lines:
        raise lines.error(
            f"hypothesis {name} has no expression (write it indented under the hypothesis line)",
            head_span,
        )
    # the expression source: the file with everything but the expression lines blanked, so every
    # lark position is a file position
    blank = [c if c == "\n" else " " for c in source]
    chars = list(blank)
    for start, end in expr_lines:
        chars[start:end] = source[start:end]
    expression_source = "".join(chars)
    lets = []
    try:
        parse(expression_source, path)
        for lname, lspan, start, end in let_lines:
            chars = list(blank)
            chars[start:end] = source[start:end]
            # cut after the body, so an unexpected end is placed at the end of the let line
            lets.append(ast.LetDef(lname, lspan, parse("".join(chars[:end]), path)))
    except HypothesisError as err:
        raise HypothesisError(err.message, err.span, source, path) from None
    expression = " ".join(" ".join(source[s:e].split()) for s, e in expr_lines)
    return HypFile(
        name=name,
        targets=targets,
        expression=expression,
        sweeps=sweeps,
        magnitudes=magnitudes,
        fas=fas,
        note=note,
        path=path,
        source=source,
        expression_source=expression_source,
        sweep_spans=sweep_spans,
        expression_span=head_span,
        lets=tuple(lets),
        let_texts=let_texts,
    )


def _short(text: str) -> str:
    """``text`` cut to 24 characters for a message (a 5000-digit literal is not echoed)."""
    return text if len(text) <= 24 else text[:21] + "..."


def _split_commas(toks, lines: _Lines, eol: Span) -> list[list]:
    if not toks:
        raise lines.error("expected at least one fault case (NF, or F2 = 5)", eol)
    items: list[list] = [[]]
    for tok in toks:
        if tok[1] == ",":
            if not items[-1]:
                raise lines.error("empty item before ','", tok[2])
            items.append([])
        else:
            items[-1].append(tok)
    if not items[-1]:
        raise lines.error("expected a fault case after the last ','", toks[-1][2])
    return items


def load_hyp(path: str | Path) -> HypFile:
    """Read and parse a ``.hyp`` file.

    Raises
    ------
    HypothesisError
        When the file cannot be read or is malformed (with ``file:line:col``).
    """
    p = Path(path)
    try:
        source = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise HypothesisError(f"cannot read hypothesis file: {exc}", filename=str(p)) from None
    return parse_hyp(source, str(p))
