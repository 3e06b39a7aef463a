"""``design_study`` and ``evaluate_study`` on the real bank (16 runs, one magnitude per fault).

Checks against things the studies do not compute themselves: the §5 rule re-applied by brute
force to ``Session.roc``'s grids, the union bound on the design runs (a system false alarm needs a
detector false alarm, run by run), and ``Session.roc``'s per-run rates for each detector.
"""

from __future__ import annotations

import itertools
import os
from pathlib import Path

import numpy as np
import pytest

from ehafdi.scenario import NF, FaultCase
from ehafdi.session import Session
from ehafdi.study.design import DesignOptions, design_study, write_system
from ehafdi.study.evaluate import EvaluateOptions, evaluate_study
from ehafdi.system import load_system

HYP = Path(__file__).resolve().parents[2] / "hypotheses"
PAPER = [HYP / "dh1.hyp", HYP / "dh2.hyp", HYP / "f3.hyp", HYP / "f5.hyp"]
MAGS = {"F1": [0.11], "F2": [5.0], "F3": [1.0], "F4": [100.0], "F5": [-2000.0]}
RUNS = 16
BUDGET = 0.9  # 16 runs: a Wilson upper bound of 0/16 is 0.19, so shares of 0.225 admit points


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    cache = os.environ.get("EHAFDI_TEST_CACHE") or tmp_path_factory.mktemp("bank")
    with Session(cache_dir=cache, jobs=1) as s:
        yield s


@pytest.fixture(scope="module")
def designed(session):
    opts = DesignOptions(budget=BUDGET, magnitudes=MAGS, hyps=PAPER, runs=RUNS, name="t")
    return design_study(session, opts)


def test_design_follows_the_rule_by_brute_force(session, designed):
    share = BUDGET / 4
    assert [d.name for d in designed.detectors] == ["DH1", "DH2", "F3", "F5"]
    for d in designed.detectors:
        cases = tuple(FaultCase(f, m) for f in d.group for m in MAGS[f])
        roc = session.roc(str(d.hyp_path), faults=cases, fas=(NF,), runs=RUNS)
        pfa_run = roc.grids[0].pfa("run")
        pfa_sample = roc.grids[0].pfa("sample")
        pds = [g.pd("run").estimate for g in roc.grids]
        best, key = None, None
        for idx in itertools.product(*(range(len(v)) for v in roc.grids[0].values)):
            if pfa_run.hi[idx] > share:
                continue
            # one magnitude per fault: the largest of the smallest P_D over the group's faults,
            # then smaller P_FA per run, then per sample, then grid order
            k = (-min(p[idx] for p in pds), pfa_run.estimate[idx], pfa_sample.estimate[idx])
            if key is None or k < key:
                best, key = idx, k
        assert d.choice.index == best, d.name
        assert d.choice.pfa_hi <= share
        g0 = roc.grids[0]
        assert d.choice.thresholds == {
            a: float(v[i]) for a, v, i in zip(g0.axes, g0.values, best, strict=True)
        }


def test_written_system_reads_back(designed, tmp_path):
    out = write_system(designed, tmp_path / "sys.toml")
    sy = load_system(out)
    assert [dict(d.thresholds) for d in sy.detectors] == [
        dict(d.choice.thresholds) for d in designed.detectors
    ]
    assert sy.design.runs_from == 0 and sy.design.runs == RUNS
    assert sy.scenario == designed.scenario_fingerprint
    assert not list(tmp_path.glob(".sys.toml.*"))  # no temporary file left


def test_evaluate_in_sample_obeys_the_union_bound(session, designed):
    sy = designed.system
    faults = tuple(FaultCase(f, m) for f, ms in MAGS.items() for m in ms)
    st = evaluate_study(session, sy, EvaluateOptions(faults=faults, runs=RUNS, also_in_sample=True))
    ins, held = st.in_sample, st.held_out
    assert ins.in_sample and not held.in_sample
    assert held.runs == (10_000, RUNS) and ins.runs == (0, RUNS)
    # on the design runs, each detector's false alarms are its ROC P_FA; the system's cannot
    # exceed their sum, run by run
    detector_fa = sum(d.choice.pfa for d in designed.detectors)
    assert float(ins.nf.detected.estimate) <= detector_fa + 1e-12
    for m in held.modes:
        assert m.run.estimate.sum() == pytest.approx(1.0, abs=1e-12)
    # F5 at its largest magnitude with the paper's B1 > T: detected in every in-sample run
    f5 = ins.mode("F5=-2000")
    assert float(f5.detected.estimate) == 1.0


def test_single_detector_system_matches_its_roc(session, designed, tmp_path):
    """P_D of a one-detector system in-sample equals the detector's per-run ROC P_D when no run
    is taken by another decision (the decision is its group or NF)."""
    d = designed.detectors[3]  # F5: B1 > TB1
    text = (
        f'name = "one"\n[[detector]]\nname = "F5"\nexpression = "B1 > TB1"\ngroup = "F5"\n'
        f"thresholds = {{ TB1 = {d.choice.thresholds['TB1']!r} }}\n"
    )
    p = tmp_path / "one.toml"
    p.write_text(text)
    st = evaluate_study(
        session,
        load_system(p),
        EvaluateOptions(faults=(FaultCase("F5", -2000.0),), runs=RUNS, runs_from=0),
    )
    e, lo, hi = d.choice.pd["F5=-2000"]
    m = st.held_out.mode("F5=-2000")
    assert (float(m.detected.estimate), float(m.detected.lo), float(m.detected.hi)) == (e, lo, hi)
    assert float(st.held_out.nf.detected.estimate) == d.choice.pfa
    assert np.isclose(float(m.correct.estimate), e)


def test_rank_starts_at_the_smallest_reachable_magnitude():
    """Keys start at the smallest magnitude where some admissible point has P_D lo >= 0.9, go
    up, then down from below it; a group ranks by the smaller P_D of its faults."""
    from ehafdi.analysis.intervals import binomial_interval
    from ehafdi.study.design import _rank_arrays

    n = 100
    cases = [
        FaultCase("F2", 1.0),
        FaultCase("F2", 2.0),
        FaultCase("F4", 20.0),
        FaultCase("F4", 40.0),
    ]
    # two grid points; point 1 is not admissible
    counts = {"F2=+1": [10, 99], "F2=+2": [99, 100], "F4=+20": [5, 100], "F4=+40": [98, 100]}
    pd = {k: binomial_interval(np.array(v), n) for k, v in counts.items()}
    admissible = np.array([True, False])
    keys, focus = _rank_arrays(cases, pd, ("F2", "F4"), admissible)
    assert focus == "F2=+2/F4=+40"  # rank 0 is reached only by the inadmissible point
    assert [k.tolist() for k in keys] == [[0.98, 1.0], [0.05, 0.99]]
    keys, focus = _rank_arrays(cases, pd, ("F2", "F4"), np.array([False, False]))
    assert focus == "F2=+2/F4=+40"  # nothing reachable: the largest rank


def test_blocks_of_runs_do_not_change_the_figures(session, designed, monkeypatch):
    # evaluate_study reads (and computes) the runs block by block over all cases; a split into
    # blocks of one 8-run chunk, starting off a chunk boundary, gives the figures of one block
    import ehafdi.study.evaluate as ev

    sy = designed.system
    faults = (FaultCase("F1", 0.11), FaultCase("F4", 100.0))
    opts = EvaluateOptions(faults=faults, runs=RUNS, runs_from=10_003)
    whole = evaluate_study(session, sy, opts).held_out.as_dict()
    assert len(ev._run_blocks(range(10_003, 10_003 + RUNS), 8, 3)) == 1
    monkeypatch.setattr(ev, "_BLOCK_CASE_RUNS", 1)
    blocks = ev._run_blocks(range(10_003, 10_003 + RUNS), 8, 3)
    # the first block runs to the second chunk boundary (no chunk is split between blocks)
    assert [(b.start, b.stop) for b in blocks] == [(10_003, 10_016), (10_016, 10_019)]
    assert evaluate_study(session, sy, opts).held_out.as_dict() == whole


def test_an_error_in_a_block_read_ahead_reaches_the_caller(session, designed, monkeypatch):
    # the next block is read in a thread while one is evaluated: its error must come out of
    # evaluate_study as it is (and nothing hangs on the reader)
    import ehafdi.study.evaluate as ev

    calls = []
    real = ev._compute

    def failing(session_, requests, pool):
        calls.append(requests[0].runs)
        if len(calls) == 2:
            raise ev.ConfigError("block two failed")
        return real(session_, requests, pool)

    monkeypatch.setattr(ev, "_BLOCK_CASE_RUNS", 1)
    monkeypatch.setattr(ev, "_compute", failing)
    opts = EvaluateOptions(faults=(FaultCase("F1", 0.11),), runs=RUNS, runs_from=10_000)
    with pytest.raises(ev.ConfigError, match="block two failed"):
        evaluate_study(session, designed.system, opts)
    assert calls == [range(10_000, 10_008), range(10_008, 10_016)]
