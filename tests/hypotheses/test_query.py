"""ehafdi.hypotheses.query: the questions study/roc.py asks, answered from the checked AST."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from ehafdi.hypotheses import compile_hypothesis, load_hyp
from ehafdi.hypotheses import query as q
from ehafdi.paper import RESIDUALS

HYP = Path(__file__).resolve().parents[2] / "hypotheses"


def _regex_consec_n(expression: str, residual: str, threshold: str) -> int | None:
    """What study/roc.py computed before the query module, by regex on the text (the reference
    the AST answers are compared with on the shipped files)."""
    r, t = re.escape(residual), re.escape(threshold)
    m = re.search(rf"consec\(\s*{r}\s*>\s*(?:{t}|T)\s*,\s*(\d+)\s*\)", expression)
    if m:
        return int(m.group(1))
    for m in re.finditer(rf"\b{r}\s*>\s*(?:{t}|T)\b", expression):
        before = expression[: m.start()].rstrip()
        if before.endswith(",") or re.search(r"\w\s*\($", before):
            continue
        return 1
    return None


def h(text: str):
    return compile_hypothesis(text, RESIDUALS)


@pytest.mark.parametrize("path", sorted(HYP.glob("*.hyp")), ids=lambda p: p.name)
def test_shipped_files_get_the_old_answer_where_the_old_naming_applied(path):
    f = load_hyp(path)
    c = f.compile(RESIDUALS)
    first = next(iter(f.sweeps))
    res = q.residual_of(c, first)
    got = None if res is None else q.consec_length(c, res, first, 1000.0)
    old_res = "R" + first[1:]  # the old string rule: Tx3 → Rx3
    if old_res in c.residuals:
        assert got == _regex_consec_n(f.expression, old_res, first)
        if got is not None:
            assert res == old_res
    elif path.name == "f5.hyp":
        # F5's "B1 > T": the old rule looked for a residual "RB1" and found none; the tree
        # knows TB1 is compared with B1, a bare single-sample test
        assert (res, got) == ("B1", 1)
    else:
        # the sequential hypotheses (issue 13) compare their thresholds with a statistic
        # (cusum(...) > Tc), never with a residual: no residual, no consec length
        assert path.name in ("cusum_f1.hyp", "cusum_f24.hyp", "glr_f1.hyp")
        assert (res, got) == (None, None)


def test_consec_length_reads_the_window_and_resolves_durations():
    assert q.consec_length(h("consec(Rx3 > Tx3, 2) & abs(B1) < 200"), "Rx3", "Tx3") == 2
    assert q.consec_length(h("consec(Rx3 > T, 5)"), "Rx3", "Tx3") == 5  # bare T → Tx3
    assert q.consec_length(h("consec(Rx3 > Tx3, 3ms)"), "Rx3", "Tx3", rate=1000.0) == 3
    assert q.consec_length(h("Tx3 < Rx3 & Rp1 > Tp1"), "Rx3", "Tx3") == 1  # mirrored
    assert q.consec_length(h("Rx3 > Tx3"), "Rx3", "Tp1") is None  # another threshold


@pytest.mark.parametrize(
    "text",
    [
        "mean(Rx3, 30) > Tx3",  # a computed signal, not the raw residual
        "consec(abs(Rx3) > Tx3, 2)",
        "Rx3 > Tx3 | Rp1 > Tp1",  # not a gate every alarm passes
        "~(Rx3 > Tx3) & Rp1 > Tp1",
        "consec(Rx3 > Tx3 | Rp1 > Tp1, 2)",
        "Rx3 < Tx3",  # below, not above
    ],
)
def test_no_ceiling_for_tests_it_does_not_bound(text):
    assert q.consec_length(h(text), "Rx3", "Tx3") is None


def test_residual_of_and_names():
    c = h("abs(mean(Rp1, 30)) < Tp1 & Rx3 > T & abs(B1) < TB1")
    assert q.residual_of(c, "Tx3") == "Rx3"
    assert q.residual_of(c, "Tp1") is None and q.residual_of(c, "TB1") is None
    assert q.thresholds_of(c) == ("Tp1", "Tx3", "TB1") == c.thresholds
    assert q.residuals_of(c) == ("Rp1", "Rx3", "B1") == c.residuals
    assert len(q.conjuncts(c)) == 3
    assert q.threshold_name("Rx3") == "Tx3" and q.threshold_name("B1") == "TB1"


def test_windows():
    c = h("consec(Rx3 > Tx3, 2) & abs(mean(Rp1, 30)) < Tp1 & mean(K1, 50ms) > 0")
    assert [w.text for w in q.windows_of(c)] == ["2", "30", "50ms"]
    assert q.max_window(c, rate=1000.0) == 50
    assert q.max_window(h("Rx3 > Tx3")) == 0
