"""The streaming evaluator: the same three-valued decisions as the naive interpreter and the
batch evaluator, sample by sample, with buffers bounded by the windows."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests/ for naive.py
import hyp_strategies as hs
import naive

from ehafdi.errors import HypothesisError
from ehafdi.hypotheses import compile_hypothesis


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    text=hs.expressions(),
    sig=hs.signals(runs=1),
    ta=st.sampled_from(hs.TIE_VALUES),
    tb=st.sampled_from(hs.TIE_VALUES),
)
def test_stream_equals_naive_and_batch(text, sig, ta, tb):
    try:
        h = compile_hypothesis(text, hs.RESIDUALS)
    except HypothesisError as err:
        assume("involves no residual" not in err.message)
        raise
    thresholds = {t: {"Ta": ta, "Tb": tb}[t] for t in h.thresholds}
    run = {k: v[0] for k, v in sig.items()}
    ref = naive.hyp_naive_values(h.tree, run, thresholds)
    s = h.stream(thresholds)
    got = [s.value({k: run[k][i] for k in run}) for i in range(len(ref))]
    assert got == ref, text
    s.reset()
    pushed = [s.push({k: run[k][i] for k in run}) for i in range(len(ref))]
    assert pushed == h.evaluate(run, thresholds).tolist()


def test_dh1_stream_bit_identical_on_long_noise():
    rng = np.random.default_rng(11)
    n = 3000
    sig = {
        "Rx3": rng.normal(0.0, 0.05, n),
        "Rp1": rng.normal(0.0, 2.0, n),
        "B1": rng.normal(0.0, 150.0, n),
    }
    h = compile_hypothesis("consec(Rx3 > T, 2) & abs(mean(Rp1, 30)) < Tp1 & abs(B1) < 200")
    th = {"Tx3": 0.03, "Tp1": 0.5}
    batch = h.evaluate(sig, th)
    s = h.stream(th)
    stream = np.array([s.push({k: v[i] for k, v in sig.items()}) for i in range(n)])
    assert batch.any() and np.array_equal(stream, batch)


def test_memory_is_bounded_by_the_windows():
    h = compile_hypothesis("consec(Rx3 > 0, 2) & mean(Rp1, 30ms) < 1 & count(B1 > 0, 7) >= 2")
    s = h.stream({}, rate=1000.0)
    for i in range(500):
        s.push({"Rx3": 1.0, "Rp1": 0.0, "B1": float(i % 3)})
    assert sorted(b.maxlen for b in s._buffers.values()) == [2, 7, 30]
    assert all(len(b) == b.maxlen for b in s._buffers.values())


def test_stream_errors():
    h = compile_hypothesis("Rx3 > T")
    s = h.stream({"Tx3": 0.0})
    with pytest.raises(HypothesisError, match="missing residual 'Rx3'"):
        s.push({"Rp1": 1.0})
    assert s.push({"Rx3": float("inf")}) is True  # inf is a value; nan compares false
    assert s.push({"Rx3": float("nan")}) is False
    with pytest.raises(HypothesisError, match="missing threshold"):
        h.stream({})
