"""The paper report's residual memo: what it serves equals what the bank would return."""

from __future__ import annotations

import numpy as np

from ehafdi.bank import Request
from ehafdi.scenario import NF, FaultCase, Scenario
from ehafdi.signals import SignalSet
from ehafdi.study.paper_report import _ResidualMemo


class FakeEstimator:
    """Two estimators' worth of residual names, fingerprinted by name."""

    def __init__(self, name, residuals):
        self.name, self.residuals = name, tuple(residuals)

    def fingerprint(self):
        return {"name": self.name}


def fake_bank_values(req):
    """A deterministic value per (case, residual, run, sample), as a bank would store it."""
    runs = list(range(req.runs)) if isinstance(req.runs, int) else list(req.runs)
    names = [
        r
        for e in req.estimators
        for r in e.residuals
        if req.residuals is None or r in req.residuals
    ]
    mag = 0.0 if req.case.is_nominal else req.case.magnitude
    vals = np.array(
        [
            [[100 * run + 10 * hash(n) % 7 + mag + k for k in range(5)] for n in names]
            for run in runs
        ]
    )
    return SignalSet(tuple(names), vals, 0.001, 0.0)


class FakeBank:
    last_runs_computed = 7


def test_memo_serves_subsets_in_the_bank_order_and_reads_only_what_it_lacks():
    sc = Scenario()
    e1, e3 = FakeEstimator("E1", ("Rx1", "Rp1", "B1")), FakeEstimator("E3", ("Rx3", "K3"))
    calls = []

    def compute(reqs):
        calls.append(len(reqs))
        return [fake_bank_values(r) for r in reqs]

    bank = FakeBank()
    memo = _ResidualMemo(compute, bank)
    f1 = FaultCase("F1", 0.07)
    first = [
        Request(sc, NF, 6, [e1, e3], residuals=["Rx1", "B1", "Rx3"]),
        Request(sc, f1, 6, [e1, e3], residuals=["Rx3", "Rx1"]),
    ]
    memo.compute(first)
    assert calls == [2] and memo.reads == 5
    # a later stage: a subset of runs, another residual order asked, one case and residual new
    later = [
        Request(sc, NF, range(2, 5), [e3, e1], residuals=["Rx3", "Rx1"]),
        Request(sc, f1, 6, [e1], residuals=["Rx1"]),
        Request(sc, f1, 3, [e1, e3], residuals=["Rp1", "Rx3"]),  # Rp1 under F1 was not read
    ]
    got = memo.compute(later)
    assert calls == [2, 1] and memo.hits == 3  # two served (2 + 1 rows), one read
    for g, r in zip(got, later, strict=True):
        want = fake_bank_values(r)
        assert g.names == want.names and np.array_equal(g.values, want.values)
        assert g.dt == want.dt and g.t0 == want.t0
    # all served from memory: the bank computed nothing in that call
    assert bank.last_runs_computed == 7
    memo.compute([Request(sc, NF, 2, [e1], residuals=["B1"])])
    assert bank.last_runs_computed == 0 and calls == [2, 1]
    # not kept: asked again, read again
    memo.compute([Request(sc, FaultCase("F1", 0.09), 2, [e1])], keep=[False])
    memo.compute([Request(sc, FaultCase("F1", 0.09), 2, [e1])])
    assert calls == [2, 1, 1, 1]
    # another scenario (seed) never shares an entry
    import dataclasses

    other = dataclasses.replace(sc, monte_carlo=dataclasses.replace(sc.monte_carlo, seed=99))
    memo.compute([Request(other, NF, 2, [e1], residuals=["B1"])])
    assert calls == [2, 1, 1, 1, 1]
