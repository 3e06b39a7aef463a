"""Figures against independent references: scipy's Wilson interval, ``ehafdi roc``'s per-run P_FA
(the sweep code path), hand-computed minimum magnitudes and alarms per hour."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import binomtest

from ehafdi.analysis.roc import per_run_rate
from ehafdi.hypotheses import compile_hypothesis
from ehafdi.system import (
    false_alarms_per_hour,
    min_magnitude,
    mode_outcomes,
    mode_result,
    system_from_toml,
)

RATE, N = 100.0, 1200  # 12 s at 100 Hz
W, STEADY = slice(600, 1200), slice(800, 1200)


def one_detector(threshold: float):
    text = f"""
name = "one"
[[detector]]
name = "D"
expression = "consec(Rx3 > Tx3, 2)"
group = "F1"
thresholds = {{ Tx3 = {threshold!r} }}
"""
    return system_from_toml(text, "one.toml")


@pytest.mark.parametrize("threshold", [1.5, 2.0, 2.5])
def test_nf_per_run_false_alarm_equals_the_roc_per_run_pfa(threshold):
    rng = np.random.default_rng(11)
    x = rng.standard_normal((80, N))
    sy = one_detector(threshold)
    o = mode_outcomes(sy, {"Rx3": x}, fault=None, window=W, steady=STEADY, rate=RATE)
    res = mode_result("NF", None, 0.0, o, sy.columns, 1 / RATE)
    # ehafdi roc's path: a one-pass sweep over a grid holding the threshold, per-run rate
    hyp = compile_hypothesis("consec(Rx3 > Tx3, 2)", ["Rx3"])
    grid = np.array([threshold - 0.5, threshold, threshold + 0.5])
    sw = hyp.sweep({"Rx3": x}, {"Tx3": grid}, window=W, rate=RATE)
    roc = per_run_rate(sw)
    assert float(res.detected.estimate) == float(roc.estimate[1])
    assert float(res.detected.lo) == float(roc.lo[1])
    assert float(res.detected.hi) == float(roc.hi[1])
    assert 0 < float(res.detected.estimate) < 1  # the test has teeth at these thresholds


def test_run_confusion_intervals_are_scipy_wilson():
    rng = np.random.default_rng(5)
    x = rng.standard_normal((50, N)) + 0.3
    sy = one_detector(2.5)
    o = mode_outcomes(sy, {"Rx3": x}, fault="F1", window=W, steady=STEADY, rate=RATE)
    res = mode_result("F1", "F1", 0.1, o, sy.columns, 1 / RATE)
    for i in range(len(sy.columns)):
        k = int(np.rint(res.run.estimate[i] * 50))
        ci = binomtest(k, 50).proportion_ci(method="wilson")
        assert (float(res.run.lo[i]), float(res.run.hi[i])) == (ci.low, ci.high)


def test_min_magnitude_on_lower_bounds():
    # F5-like negative magnitudes compare by size; the lower bound first reaches 0.9 at -1200
    m = min_magnitude("F5", [-400, -2000, -800, -1200], [0.1, 0.99, 0.5, 0.95])
    assert m.magnitude == -1200.0
    # linear between (-800, 0.5) and (-1200, 0.95): -800 + (0.4/0.45)·(-400)
    assert m.interpolated == pytest.approx(-800 - 400 * 0.4 / 0.45, abs=1e-9)
    none = min_magnitude("F1", [0.03, 0.05], [0.2, 0.89])
    assert none.magnitude is None and none.interpolated is None
    first = min_magnitude("F1", [0.03, 0.05], [0.91, 0.99])
    assert first.magnitude == 0.03 and first.interpolated is None


def test_false_alarms_per_hour_scales_the_run_rate():
    from ehafdi.analysis.intervals import binomial_interval

    iv = binomial_interval(10, 400)
    fah = false_alarms_per_hour(iv, 6.0)
    # 10/400 alarms per 6 s run → ×600 runs per hour
    assert fah["estimate"] == pytest.approx(0.025 * 600, abs=1e-12)
    assert fah["hi"] == pytest.approx(float(iv.hi) * 600, abs=1e-12)


def _system(expression: str, thresholds: str):
    text = f"""
name = "one"
[[detector]]
name = "D"
expression = "{expression}"
group = "F1"
thresholds = {{ {thresholds} }}
"""
    return system_from_toml(text, "one.toml")


def test_a_cusum_system_is_evaluated_from_each_runs_first_sample():
    # a CUSUM's decision at k depends on every earlier sample: the study must read and evaluate
    # the runs from sample 0 (as ehafdi roc does), while a windowed system reads from the
    # window's start less its lookback; the study's block path against mode_outcomes on the
    # whole runs
    from ehafdi.scenario import NF, Scenario
    from ehafdi.signals import SignalSet
    from ehafdi.study.evaluate import _outcomes_of_block, read_from

    sc = Scenario()
    rate = sc.timing.output_rate
    cusum = _system("cusum(Rx3, 0.5) > Tc", "Tc = 30.0")
    windowed = _system("consec(Rx3 > Tx3, 2)", "Tx3 = 2.5")
    assert cusum.lookback(rate) is None and read_from(cusum, sc) == 0
    assert windowed.lookback(rate) == windowed.warmup(rate) and read_from(windowed, sc) > 0

    n = round(sc.timing.t_end * rate)
    rng = np.random.default_rng(2)
    x = rng.standard_normal((16, n)) + 1.0  # the CUSUM climbs from the first sample on
    onset, t_end, steady0 = sc.faults.onset, sc.timing.t_end, sc.timing.steady_start
    sig = SignalSet(("Rx3",), x[:, None, :], 1 / rate, 0.0)
    parts = {"NF": []}
    _outcomes_of_block(cusum, [NF], [sig], parts, 1, onset, t_end, steady0, cut=0)
    got = parts["NF"][0]
    want = mode_outcomes(
        cusum, {"Rx3": x}, fault=None, window=sig.window(onset, t_end),
        steady=sig.window(steady0, t_end), rate=rate, persistence=1,
    )  # fmt: skip
    for field in ("decision", "t_d", "t_dp", "window_counts", "steady_counts"):
        np.testing.assert_array_equal(getattr(got, field), getattr(want, field), err_msg=field)
    # the runs alarm from the window's start on: a recursion started there would not yet
    assert (got.t_d == sig.window(onset, t_end).start).all()
