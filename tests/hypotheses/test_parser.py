"""The grammar and parser: strict build, precedence, located syntax errors, fuzzing."""

from __future__ import annotations

import random
import re
from pathlib import Path

import pytest

from ehafdi.errors import HypothesisError
from ehafdi.hypotheses import ast, compile_hypothesis, parse
from ehafdi.hypotheses.parser import MAX_DEPTH, build_parser

RES = ("Rx1", "Rp1", "K1", "B1", "Rx2", "Rp2", "K2", "B2", "Rx3", "K3")


def test_grammar_builds_strict():
    # lark's strict mode needs interegular, a declared test dependency (pyproject.toml): a missing
    # one must fail here, not skip the check
    parser = build_parser(strict=True)  # raises on any shift/reduce conflict or regex collision
    assert parser.parse("Rx3 > T") is not None


def _shape(node: ast.Node) -> str:
    """A fully parenthesised rendering of the raw tree: the precedence made visible."""
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, (ast.Number, ast.Duration)):
        return node.text
    if isinstance(node, ast.Neg):
        return f"(-{_shape(node.operand)})"
    if isinstance(node, ast.Not):
        return f"(~{_shape(node.operand)})"
    if isinstance(node, (ast.Arith, ast.Compare)):
        return f"({_shape(node.left)} {node.op} {_shape(node.right)})"
    if isinstance(node, (ast.And, ast.Or)):
        op = "&" if isinstance(node, ast.And) else "|"
        return f"({_shape(node.left)} {op} {_shape(node.right)})"
    assert isinstance(node, ast.Call)
    return f"{node.func}({', '.join(_shape(a) for a in node.args)})"


@pytest.mark.parametrize(
    ("text", "shape"),
    [
        ("a > 1 & b < 2 | c > 3", "(((a > 1) & (b < 2)) | (c > 3))"),
        ("a > 1 | b < 2 & c > 3", "((a > 1) | ((b < 2) & (c > 3)))"),
        ("~a > 1 & b > 2", "((~(a > 1)) & (b > 2))"),
        ("~~a > 1", "(~(~(a > 1)))"),
        ("a + b * c > d - e / f", "((a + (b * c)) > (d - (e / f)))"),
        ("a - b - c > 0", "(((a - b) - c) > 0)"),
        ("-a * b > 0", "(((-a) * b) > 0)"),
        ("- - a >= 1e-3", "((-(-a)) >= 1e-3)"),
        ("mean(a, 30ms) <= .5", "(mean(a, 30ms) <= .5)"),
        (
            "consec(a > T, 2) & abs(mean(b, 30)) < T",
            "(consec((a > T), 2) & (abs(mean(b, 30)) < T))",
        ),
        ("(a | b > 1) & c > 0", "((a | (b > 1)) & (c > 0))"),
    ],
)
def test_precedence(text, shape):
    assert _shape(parse(text)) == shape


def test_spans_are_source_slices():
    text = "consec(Rx3 > T, 2) & abs(mean(Rp1, 30)) < Tp1"
    tree = parse(text)
    slices = {text[n.span.start : n.span.end] for n in ast.walk(tree)}
    assert {"Rx3 > T", "consec(Rx3 > T, 2)", "mean(Rp1, 30)", "30", "Tp1"} <= slices
    for node in ast.walk(tree):  # line/column agree with the offset (one-line text)
        assert node.span.line == 1 and node.span.column == node.span.start + 1


@pytest.mark.parametrize(
    ("text", "col", "message"),
    [
        ("Rx3 > ", 7, "unexpected end of the expression"),
        ("Rx3 > > 1", 7, "unexpected '>'"),
        ("Rx3 > 1 < 2", 9, "unexpected '<'"),  # comparisons do not chain
        ("Rx3 $ 1", 5, "unexpected character '$'"),
        ("mean(Rx3, 3", 12, "unexpected end of the expression"),
        ("(Rx3 > 1))", 10, "unexpected ')'"),
        ("Rx3 > 2x", 8, "unexpected 'x'"),
        ("", 1, "unexpected end of the expression"),
        ("abs(B1) < 1e999", 11, "out of range"),
    ],
)
def test_syntax_errors_are_located(text, col, message):
    with pytest.raises(HypothesisError) as info:
        compile_hypothesis(text, RES, filename="dh.hyp")
    err = info.value
    assert err.span is not None and err.span.column == col, err.render()
    assert message in err.message
    rendered = err.render().splitlines()
    assert rendered[0].startswith(f"dh.hyp:1:{col}: ")
    assert rendered[1] == "    " + text
    assert rendered[2].index("^") == 4 + col - 1  # the caret sits under the column


def test_multiline_error_position():
    text = "consec(Rx3 > T, 2)\n  & abs(B1) < < 200"
    with pytest.raises(HypothesisError) as info:
        compile_hypothesis(text, RES)
    assert (info.value.span.line, info.value.span.column) == (2, 15)
    assert info.value.render().splitlines()[1] == "      & abs(B1) < < 200"


def test_expected_tokens_are_named():
    with pytest.raises(HypothesisError, match=r"expected one of .*a name.*a number"):
        compile_hypothesis("Rx3 > ", RES)


@pytest.mark.parametrize(
    "text",
    [
        "~" * (MAX_DEPTH + 5) + "(Rx3 > 1)",
        "abs(" * (MAX_DEPTH + 5) + "Rx3" + ")" * (MAX_DEPTH + 5) + " > 1",
    ],
)
def test_too_deep_is_located(text):
    with pytest.raises(HypothesisError, match="nested too deeply") as info:
        compile_hypothesis(text, RES)
    assert info.value.span is not None


def test_deep_but_allowed_evaluates():
    # parentheses do not nest the tree; MAX_DEPTH - 10 unary levels still compile and run
    import numpy as np

    h = compile_hypothesis("-" * (MAX_DEPTH - 10) + "Rx3 > " + "(" * 500 + "0" + ")" * 500, RES)
    assert h.evaluate({"Rx3": np.array([1.0, -1.0])}, {}).tolist() == [True, False]


def test_no_catch_all_except_in_the_package():
    # a catch-all would turn a bug into a user error; only named exceptions are caught
    pkg = Path(__file__).resolve().parents[2] / "ehafdi" / "hypotheses"
    for path in pkg.glob("*.py"):
        src = path.read_text()
        assert not re.search(r"except\s*:", src), path
        assert not re.search(r"except\s+\(?\s*(Base)?Exception\b", src), path


# --- fuzzing ----------------------------------------------------------------------------------

_VALID = [
    "consec(Rx3 > Tx3, 2) & abs(mean(Rp1, 30)) < Tp1 & abs(B1) < 200",
    "consec(Rx3 > T, 2) & consec(Rp1 > T, 2)",
    "count(abs(Rx2) >= T, 10ms) >= 3 | ~(K3 < -1e-3)",
    "max(Rx1 - 2 * Rx2, 5) / 2 > min(Rp2, 0.5s) + 1",
]
_ALPHABET = [*list("RTxpBK0123456789.,()&|~<>=+-*/ ems"), "Rx3", "mean(", "consec(", "T", "30ms"]


def _mutate(rng: random.Random, text: str) -> str:
    chars = list(text)
    for _ in range(rng.randint(1, 4)):
        op = rng.random()
        pos = rng.randint(0, len(chars))
        if op < 0.4 and chars:
            del chars[min(pos, len(chars) - 1)]
        elif op < 0.8:
            chars.insert(pos, rng.choice(_ALPHABET))
        elif chars:
            chars[min(pos, len(chars) - 1)] = rng.choice(_ALPHABET)
    return "".join(chars)


def test_fuzz_only_located_hypothesis_errors():
    rng = random.Random(20240613)  # fixed seed: the same 12 000 texts every run
    texts = []
    for i in range(12_000):
        if i % 3 == 0:
            texts.append("".join(rng.choice(_ALPHABET) for _ in range(rng.randint(0, 30))))
        else:
            texts.append(_mutate(rng, rng.choice(_VALID)))
    ok = failed = 0
    for text in texts:
        try:
            compile_hypothesis(text, RES, filename="fuzz.hyp")
        except HypothesisError as err:  # anything else propagates and fails the test
            failed += 1
            assert err.span is not None, (text, err)
            assert 0 <= err.span.start <= len(text) and err.span.end > err.span.start, text
            assert err.render().startswith(f"fuzz.hyp:{err.span.line}:{err.span.column}: ")
        else:
            ok += 1
    assert ok > 100 and failed > 5000  # both outcomes were exercised
