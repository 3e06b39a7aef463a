"""simulate_branches: the pre-onset prefix once, every case with the bits of its own simulate()."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from plant_helpers import bits, short

from ehafdi.plant import branch_sample, simulate, simulate_branches
from ehafdi.scenario import NF, FaultCase
from ehafdi.scenario.spec import ProcessNoise


def _scenario(onset: float = 0.2, full: float = 0.3, **timing):
    sc = short(0.5, **timing)
    return replace(sc, faults=replace(sc.faults, onset=onset, full=full))


CASES = [NF, FaultCase("F4", 100.0), FaultCase("F5", -2000.0), FaultCase("F4", 20.0)]


def _same(a, b) -> None:
    assert np.array_equal(bits(a.measurements.values), bits(b.measurements.values))
    assert np.array_equal(bits(a.states.values), bits(b.states.values))
    assert np.array_equal(a.counts, b.counts)
    assert a.runs == b.runs and a.fault == b.fault


@pytest.mark.parametrize(
    "runs, block",
    [
        (list(range(16)), 16),  # one full vector block (two 8-lane groups)
        ([5], 16),  # the scalar path
        ([9, 2, 14], 3),  # a part-filled vector block, runs out of order
        (list(range(3, 24)), 8),  # a full block of 8 and part-filled ones
    ],
)
def test_branches_have_the_bits_of_separate_simulations(runs, block):
    # process noise on: the held noise rows and all three random streams cross the branch point
    sc = replace(_scenario(), process_noise=ProcessNoise(q=(1e-6, 1e-3, 1.0, 1e-4, 1.0, 1e-6)))
    cases = [*CASES, FaultCase("F1", 0.11), FaultCase("F2", -5.0)]  # sensor biases: from 0
    got = simulate_branches(sc, cases, runs=runs, block=block)
    assert [g.fault for g in got] == cases
    for case, g in zip(cases, got, strict=True):
        _same(g, simulate(sc, case, runs=runs, block=block))
    # the faults did change the runs after the onset (else the test could not fail)
    assert not np.array_equal(got[0].measurements.values, got[1].measurements.values)
    k_b = branch_sample(sc)
    assert np.array_equal(
        got[0].states.values[..., :k_b], got[2].states.values[..., :k_b]
    ) and not np.array_equal(got[0].states.values[..., k_b:], got[2].states.values[..., k_b:])


@pytest.mark.parametrize("integrator", ["rk4", "euler"])
def test_branches_on_a_batch_split_and_the_default_noise(integrator):
    sc = _scenario(integrator=integrator)
    whole = simulate_branches(sc, CASES, runs=range(12))
    for part in ([0, 1, 2, 3, 4], [11], [7, 6, 8, 10, 9, 5]):
        for case, got in zip(CASES, simulate_branches(sc, CASES, runs=part), strict=True):
            ref = whole[CASES.index(case)]
            for j, r in enumerate(part):
                assert np.array_equal(
                    bits(got.measurements.values[j]), bits(ref.measurements.values[r])
                )
                assert np.array_equal(got.counts[j], ref.counts[r])
    _same(whole[1], simulate(sc, CASES[1], runs=range(12)))


def test_branch_sample_is_the_last_sample_before_the_ramp():
    sc = _scenario(onset=0.2)
    n_out = round(sc.timing.t_end * sc.timing.output_rate)
    decim = round(1.0 / (sc.timing.output_rate * sc.timing.dt))
    k = branch_sample(sc)
    h = sc.timing.dt
    # every step before output sample k ends at or before the onset; the next one does not
    assert (k * decim - 1) * h + h <= 0.2 < ((k + 1) * decim - 1) * h + h
    assert 0 < k < n_out
    assert branch_sample(_scenario(onset=0.0, full=0.1)) == 0
    # a fault from t = 0: nothing is shared and the results are still each case's own
    sc0 = _scenario(onset=0.0, full=0.1)
    for case, got in zip(CASES, simulate_branches(sc0, CASES, runs=[0, 1]), strict=True):
        _same(got, simulate(sc0, case, runs=[0, 1]))
