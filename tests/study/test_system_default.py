"""The issue's claims on the default scenario, printed (a `study` test, not in CI: 400 design runs, NF and every Table 1
magnitude on 400 held-out runs; set EHAFDI_TEST_CACHE to a bank directory to reuse the runs).

``pytest -m study -s tests/study/test_system_default.py`` prints the figures docs/system.md
records. The assertions are the issue's: F1, F3 and F5 detected and correctly isolated at their
largest Table 1 magnitude in ≥ 90 % of held-out runs (lower Wilson bound), with the system's NF
false-alarm rate per run within the budget (upper bound). Whatever the figures are, they are
printed first.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from ehafdi.session import Session
from ehafdi.study.design import DesignOptions, design_study, write_system
from ehafdi.study.evaluate import evaluate_study

HYP = Path(__file__).resolve().parents[2] / "hypotheses"
LARGEST = {"F1": "F1=+0.11", "F3": "F3=+1", "F5": "F5=-2000"}


def _print(label, study):
    ev = study.held_out
    nf = ev.nf.detected
    print(
        f"\n{label}: NF false alarm per run {float(nf.estimate):.4f} "
        f"[{float(nf.lo):.4f}, {float(nf.hi):.4f}]"
    )
    for m in ev.modes:
        if m.fault is not None:
            print(
                f"  {m.label:9s} P_D {float(m.detected.estimate):.3f} (lo "
                f"{float(m.detected.lo):.3f})  correct {float(m.correct.estimate):.3f} "
                f"(lo {float(m.correct.lo):.3f})  wrong {float(m.wrong.estimate):.3f}"
            )


@pytest.mark.study
def test_design_then_evaluate_on_held_out_runs(tmp_path):
    cache = os.environ.get("EHAFDI_TEST_CACHE") or tmp_path / "bank"
    with Session(cache_dir=cache) as s:
        budget = 0.05
        d = design_study(s, DesignOptions(budget=budget))
        out = write_system(d, tmp_path / "design.toml")
        st = evaluate_study(s, out)
        _print("ehafdi design (D-matrix logic)", st)
        paper = evaluate_study(s, HYP / "systems" / "paper.toml")
        _print("paper.toml", paper)
        ev = st.held_out
        assert float(ev.nf.detected.hi) <= budget
        for label in LARGEST.values():
            m = ev.mode(label)
            assert float(m.detected.lo) >= 0.9 and float(m.correct.lo) >= 0.9, label
