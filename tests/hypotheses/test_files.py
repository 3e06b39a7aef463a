"""``.hyp`` files: every shipped file parses and checks; format errors are located."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ehafdi.errors import HypothesisError
from ehafdi.hypotheses import PAPER_RESIDUALS, load_hyp, parse_hyp
from ehafdi.scenario import NF, FaultCase

SHIPPED = sorted((Path(__file__).resolve().parents[2] / "hypotheses").glob("*.hyp"))


def test_the_shipped_set():
    assert {p.stem for p in SHIPPED} >= {"dh1", "dh1_mean", "dh2", "dh2_abs", "f3", "f5"}


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_every_shipped_file_parses_and_checks(path):
    f = load_hyp(path)
    h = f.compile(PAPER_RESIDUALS)
    assert set(f.sweeps) == set(h.thresholds)
    assert all(t in f.targets or t for t in f.targets)
    # every shipped sweep runs in one pass (no direct fallback)
    assert all(reason is None for reason in h.sweep_plan(tuple(f.sweeps)).values())
    for values in f.sweeps.values():
        assert list(values) == sorted(set(values))
    assert f.fas is None or all(isinstance(c, FaultCase) for c in f.fas)


def test_paper_forms_exactly():
    dh1 = load_hyp(next(p for p in SHIPPED if p.stem == "dh1"))
    assert dh1.expression == "consec(Rx3 > Tx3, 2) & abs(mean(Rp1, 30)) < Tp1 & abs(B1) < 200"
    assert dh1.targets == ("F1",) and dh1.fas == (NF,)
    assert dh1.magnitudes == {"F1": (0.07, 0.09)}
    assert max(dh1.sweeps["Tx3"]) >= 0.15  # wide enough for per-run use
    assert {0.05, 0.055, 0.06, 0.065} <= set(dh1.sweeps["Tx3"])  # Tables 4-6
    assert {1.2, 1.5, 1.8, 2.1, 2.4, 2.7, 3.0} <= set(dh1.sweeps["Tp1"])
    dh2 = load_hyp(next(p for p in SHIPPED if p.stem == "dh2"))
    assert dh2.expression == "consec(Rx3 > Tx3, 2) & consec(Rp1 > Tp1, 2)"
    assert dh2.targets == ("F2", "F4")
    variants = {p.stem: load_hyp(p) for p in SHIPPED if p.stem in ("dh1_mean", "dh2_abs")}
    assert "mean(Rx3, 30) > Tx3" in variants["dh1_mean"].expression
    assert "abs(Rx3) > Tx3" in variants["dh2_abs"].expression
    assert all("not the paper's form" in v.note for v in variants.values())


GOOD = """\
# a comment
hypothesis H targets F2, F4   # trailing comment
  consec(Rx3 > T, 2)   # comment inside the expression
    & Rp1 > Tp1
note any text: even 'quotes' & symbols
sweep Tx3 = 0 .. 0.3 step 0.1
sweep Tp1 = 3, 1, 2
magnitudes F2 = 2, 5
fas NF, F2 = 5, F3 = 0.4
"""


def test_format_features():
    f = parse_hyp(GOOD, "g.hyp")
    assert f.name == "H" and f.targets == ("F2", "F4")
    assert f.expression == "consec(Rx3 > T, 2) & Rp1 > Tp1"
    assert f.sweeps == {"Tx3": (0.0, 0.1, 0.2, 0.3), "Tp1": (1.0, 2.0, 3.0)}  # decimal steps
    assert f.fas == (NF, FaultCase("F2", 5.0), FaultCase("F3", 0.4))
    assert f.note == "any text: even 'quotes' & symbols"
    h = f.compile()
    assert h.thresholds == ("Tx3", "Tp1")
    d = h.evaluate(
        {"Rx3": np.array([1.0, 1, 1]), "Rp1": np.array([9.0, 9, 0])}, {"Tx3": 0, "Tp1": 1}
    )
    assert d.tolist() == [False, True, False]


def _replace(old: str, new: str) -> str:
    assert old in GOOD
    return GOOD.replace(old, new, 1)


# (file text, line, the text under the carets, a piece of the message)
FILE_ERRORS = [
    (_replace("& Rp1 > Tp1", "& Rp1 > > Tp1"), 4, ">", "unexpected '>'"),
    (_replace("& Rp1 > Tp1", "& Rq1 > Tp1"), 4, "Rq1", "unknown residual 'Rq1' (did you mean"),
    (_replace("consec(Rx3 > T, 2)", "consec(Rx3 > T, 2.5)"), 3, "2.5", "bad window 2.5"),
    (_replace("sweep Tp1", "sweep Tq1"), 7, "Tq1", "sweep for Tq1, which is not a threshold"),
    (_replace("sweep Tp1 = 3, 1, 2\n", ""), 4, "Tp1", "threshold Tp1 has no sweep line"),
    (_replace("step 0.1", "step 0"), 6, "0", "the step must be positive"),
    (_replace("0 .. 0.3", "0.3 .. 0"), 6, "0", "below its start"),
    (_replace("0 .. 0.3 step 0.1", "0 .. 0.3 by 0.1"), 6, "by", "a range is written"),
    (_replace("3, 1, 2", "3, 1, 3"), 7, "3", "lists a value twice"),
    (_replace("3, 1, 2", "3, 1,"), 7, ",", "expected a number after the last ','"),
    (_replace("3, 1, 2", "3 1"), 7, "1", "expected ',' between"),
    (_replace("targets F2, F4", "targets F2, F9"), 2, "F9", "unknown fault 'F9'"),
    (_replace("magnitudes F2", "magnitudes NF"), 8, "NF", "unknown fault 'NF'"),
    (_replace("F3 = 0.4", "F3 0.4"), 9, "0.4", "expected 'F3 = magnitude'"),
    (_replace("fas NF", "fas NF = 1"), 9, "=", "NF takes no magnitude"),
    (_replace("note any", "nite any"), 5, "nite", "unknown statement 'nite'"),
    (
        _replace("sweep Tx3", "  sweep Tx3").replace(
            "note any text: even 'quotes' & symbols\n", "note x\n"
        ),
        6,
        "sweep Tx3 = 0 .. 0.3 step 0.1",
        "unexpected indented line",
    ),
    (
        _replace("magnitudes F2 = 2, 5", "magnitudes F2 = 2, 5\nhypothesis H2 targets F1"),
        9,
        "hypothesis",
        "one hypothesis",
    ),
    (
        _replace("sweep Tp1 = 3, 1, 2", "sweep Tp1 = 3, 1, 2\nsweep Tp1 = 1"),
        8,
        "Tp1",
        "a second sweep line",
    ),
    (_replace("sweep Tp1 = 3, 1, 2", "sweep Tp1 = 3, 1, $"), 7, "$", "unexpected character '$'"),
]


@pytest.mark.parametrize(("text", "line", "under", "message"), FILE_ERRORS)
def test_format_errors_are_located(text, line, under, message):
    with pytest.raises(HypothesisError) as info:
        parse_hyp(text, "bad.hyp").compile()
    err = info.value
    assert message in err.message, err.message
    assert err.span.line == line, err.render()
    assert text[err.span.start : err.span.end] == under
    head, src, carets = err.render().splitlines()
    assert head.startswith(f"bad.hyp:{line}:{err.span.column}: ")
    assert src == "    " + text.split("\n")[line - 1]
    assert carets.index("^") == 4 + err.span.column - 1


def test_file_level_errors(tmp_path):
    with pytest.raises(HypothesisError, match=r"no 'hypothesis NAME targets F\.\.\.' line"):
        parse_hyp("# only a comment\n", "e.hyp")
    with pytest.raises(HypothesisError, match="has no expression"):
        parse_hyp("hypothesis H targets F1\nsweep Tx3 = 1\n", "e.hyp")
    with pytest.raises(HypothesisError, match="must start with 'hypothesis"):
        parse_hyp("sweep Tx3 = 1\n", "e.hyp")
    with pytest.raises(HypothesisError, match="cannot read hypothesis file"):
        load_hyp(tmp_path / "missing.hyp")
    with pytest.raises(HypothesisError, match="unexpected end of the expression") as info:
        parse_hyp("hypothesis H targets F1\n  Rx3 >\n", "e.hyp")
    assert info.value.span.line >= 2
