"""The semantic pass: names, bare T, argument kinds, windows — each error located with carets."""

from __future__ import annotations

import pytest

from ehafdi.errors import HypothesisError
from ehafdi.hypotheses import FUNCTIONS, compile_hypothesis, threshold_for

RES = ("Rx1", "Rp1", "K1", "B1", "Rx2", "Rp2", "K2", "B2", "Rx3", "K3")

# (text, the text under the carets, a piece of the message)
ERRORS = [
    ("Rx9 > T", "Rx9", "unknown residual 'Rx9' (did you mean 'Rx3'?)"),
    ("abs(Qq) > 1", "Qq", "unknown residual 'Qq'; known residuals: B1, B2, K1"),
    ("maen(Rx3, 30) > T", "maen", "unknown function 'maen' (did you mean 'mean'?)"),
    (
        "foo(Rx3) > T",
        "foo",
        "unknown function 'foo'; known functions: abs, consec, count, cusum, ewma, glr, latch, max, mean, min, once, rise, std",
    ),
    ("consec(Rx3, 2)", "Rx3", "consec() argument 1 (b) must be a decision"),
    ("mean(Rx3 > T, 3) > 0", "Rx3 > T", "mean() argument 1 (x) must be a number, got a decision"),
    ("count(Rx3, 3) > 1", "Rx3", "count() argument 1 (b) must be a decision"),
    ("mean(Rx3, 0) > T", "0", "bad window 0 in mean()"),
    ("mean(Rx3, 2.5) > T", "2.5", "bad window 2.5 in mean()"),
    ("mean(Rx3, 3.0) > T", "3.0", "bad window 3.0 in mean()"),
    ("mean(Rx3, -3) > T", "-3", "bad window in mean(): it is negative"),
    ("mean(Rx3, Tn) > T", "Tn", "bad window in mean(): it must be a literal"),
    ("consec(Rx3 > T, 0ms)", "0ms", "bad window 0ms in consec()"),
    ("mean(Rx3) > T", "mean(Rx3)", "mean() takes 2 arguments mean(x, n), got 1"),
    ("abs(Rx3, 2) > T", "abs(Rx3, 2)", "abs() takes 1 argument abs(x), got 2"),
    ("Rx3 - Rp1 > T", "T", "ambiguous bare T: its comparison involves Rp1, Rx3"),
    ("2 > T", "T", "ambiguous bare T: its comparison involves no residual"),
    ("Rx3 > 30ms", "30ms", "a duration (30ms) is only allowed as a window argument"),
    ("Rx3 & Rp1 > 0", "Rx3", "'&' needs decisions as operands, got residual Rx3"),
    ("~Rx3", "Rx3", "'~' needs decisions as operands"),
    ("(Rx3 > 0) + 1 > 0", "Rx3 > 0", "'+' needs numbers as operands, got a decision"),
    ("abs(Rx3 - 1)", "abs(Rx3 - 1)", "the expression must be a decision"),
    ("Tx3 > 1", "Tx3 > 1", "the expression involves no residual"),
    ("mean > 1", "mean", "mean is a function: call it as mean(x, n)"),
]


@pytest.mark.parametrize(("text", "under", "message"), ERRORS)
def test_error_is_located(text, under, message):
    with pytest.raises(HypothesisError) as info:
        compile_hypothesis(text, RES, filename="h.hyp")
    err = info.value
    assert message in err.message, err.message
    span = err.span
    assert text[span.start : span.end] == under
    head, line, carets = err.render().splitlines()
    assert head == f"h.hyp:1:{span.column}: {err.message}"
    assert line == "    " + text
    assert carets == "    " + " " * (span.column - 1) + "^" * len(under)


@pytest.mark.parametrize(
    ("text", "thresholds"),
    [
        ("Rx3 > T", ("Tx3",)),
        ("abs(B1) < T", ("TB1",)),
        ("T < abs(mean(Rp1, 30))", ("Tp1",)),
        ("K3 > T", ("TK3",)),
        ("Rx3 - Rx3 > T", ("Tx3",)),  # one residual, twice
        ("count(Rx3 > T, 10) >= 3", ("Tx3",)),
        ("consec(Rx3 > T, 2) & abs(B1) < T & Rp1 > Tp1_hi", ("Tx3", "TB1", "Tp1_hi")),
    ],
)
def test_threshold_names(text, thresholds):
    assert compile_hypothesis(text, RES).thresholds == thresholds


def test_threshold_for_rule():
    assert threshold_for("Rx3") == "Tx3"
    assert threshold_for("B1") == "TB1"
    assert threshold_for("R") == "TR"


def test_residuals_none_accepts_any_non_T_name():
    h = compile_hypothesis("Foo > T & Bar < Tq", residuals=None)
    assert h.residuals == ("Foo", "Bar") and h.thresholds == ("TFoo", "Tq")


def test_function_table_kinds_drive_the_checker():
    # every window function rejects a non-literal window, every decision parameter a number,
    # every constant parameter a signal
    for prim in FUNCTIONS.values():
        args = [{"decision": "Rx3 > 0", "parameter": "0.5"}.get(k, "Rx3") for k in prim.kinds]
        if prim.window:
            args[-1] = "3"
        text = f"{prim.name}({', '.join(args)})"
        text = text if prim.result == "decision" else text + " > 0"
        compile_hypothesis(text, RES)  # the well-typed call compiles
        for i, kind in enumerate(prim.kinds):
            bad = list(args)
            bad[i] = {"decision": "Rx3", "number": "Rx3 > 0", "window": "Rx3", "parameter": "Rx3"}[
                kind
            ]
            text = f"{prim.name}({', '.join(bad)})"
            text = text if prim.result == "decision" else text + " > 0"
            with pytest.raises(HypothesisError):
                compile_hypothesis(text, RES)
