"""The function table is data: the checker, the evaluators and the docs page all follow it."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from ehafdi.hypotheses import FUNCTIONS, compile_hypothesis
from ehafdi.hypotheses.primitives import BOOL, NUM, PARAM, WINDOW, function_table_markdown

DOC = Path(__file__).resolve().parents[2] / "docs" / "hypotheses.md"


def test_docs_page_holds_the_generated_table():
    assert function_table_markdown() in DOC.read_text(encoding="utf-8")


def test_grammar_and_docs_mention_every_function():
    text = DOC.read_text(encoding="utf-8")
    for name, prim in FUNCTIONS.items():
        assert f"`{prim.signature}`" in text
        assert prim.name == name and len(prim.params) == len(prim.kinds)
        assert prim.result in (NUM, BOOL)
        assert all(k in (NUM, BOOL, WINDOW, PARAM) for k in prim.kinds)
        assert WINDOW not in prim.kinds[:-1]  # a window is always the last argument


@pytest.mark.parametrize("name", sorted(FUNCTIONS))
def test_every_example_compiles_and_runs(name):
    prim = FUNCTIONS[name]
    h = compile_hypothesis(prim.example)
    sig = {r: np.linspace(-1.0, 1.0, 40) for r in h.residuals}
    out = h.evaluate(sig, dict.fromkeys(h.thresholds, 0.1), rate=1000.0)
    assert out.shape == (40,)
    s = h.stream(dict.fromkeys(h.thresholds, 0.1), rate=1000.0)
    assert [s.push({r: v[i] for r, v in sig.items()}) for i in range(40)] == out.tolist()


def test_docs_expressions_compile():
    # every inline expression of the shipped-hypotheses table in the docs is valid
    text = DOC.read_text(encoding="utf-8")
    rows = re.findall(r"^\| `\w+\.hyp` \| [^|]+ \| `([^`]+)` \|", text, flags=re.M)
    assert len(rows) == 9
    for expr in rows:
        compile_hypothesis(expr, ("Rx1", "Rp1", "K1", "B1", "Rx2", "Rp2", "K2", "B2", "Rx3", "K3"))
