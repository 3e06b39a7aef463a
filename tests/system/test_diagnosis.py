"""A hand-built system over synthetic residual arrays whose figures are known in closed form.

Time base: 10 samples/s, 120 samples (12 s), onset at sample 60 (6 s), W = [60, 120), steady window
[80, 120). Each residual is 1 on the samples listed and 0 elsewhere; every detector is
``R > 0.5``, so a detector fires exactly on its residual's listed samples. Exact figures below are
counted by hand from those lists (the comments show the counting).
"""

from __future__ import annotations

import numpy as np
import pytest

from ehafdi.system import (
    AMBIGUOUS,
    diagnose,
    first_permanent,
    mode_outcomes,
    mode_result,
    persistent_first,
    system_from_toml,
)

RATE, N, ONSET = 10.0, 120, 60
W, STEADY = slice(60, 120), slice(80, 120)
DT = 1.0 / RATE

SYSTEM = """
name = "toy"

[[detector]]
name = "A"
expression = "Ra > Ta"
group = "F1"
thresholds = { Ta = 0.5 }

[[detector]]
name = "B"
expression = "Rb > Tb"
group = "F2+F4"
thresholds = { Tb = 0.5 }

[[detector]]
name = "C"
expression = "Rc > Tc"
group = "F2+F4"
thresholds = { Tc = 0.5 }

[[detector]]
name = "N"
expression = "Rn > Tn"
group = "F5"
thresholds = { Tn = 0.5 }
"""
NAMES = ("Ra", "Rb", "Rc", "Rn")


def system(persistence: int = 1):
    return system_from_toml(f"persistence = {persistence}\n" + SYSTEM, "toy.toml", NAMES)


def signals(spec: list[dict[str, list[tuple[int, int]]]]) -> dict[str, np.ndarray]:
    """Runs given as {residual: [(start, stop), ...]} → arrays (runs, N), 1 on those samples."""
    out = {k: np.zeros((len(spec), N)) for k in NAMES}
    for r, run in enumerate(spec):
        for name, spans in run.items():
            for a, b in spans:
                out[name][r, a:b] = 1.0
    return out


# The F1 mode: four runs.
F1_RUNS = [
    {"Ra": [(60, 120)]},  # run 0: F1 from the onset on
    {"Ra": [(65, 120)], "Rb": [(65, 67)]},  # run 1: ambiguous at 65, 66, then F1
    {"Rb": [(62, 64)], "Ra": [(90, 100)]},  # run 2: wrong group first, F1 only for a while
    {"Ra": [(10, 20)]},  # run 3: an alarm before the onset only: NF in W
]


def outcomes(runs, fault, persistence=1):
    sy = system(persistence)
    return sy, mode_outcomes(sy, signals(runs), fault=fault, window=W, steady=STEADY, rate=RATE)


def test_columns_and_groups():
    sy = system()
    # two detectors declare F2+F4: one column; NF first, ambiguous last
    assert sy.columns == ("NF", "F1", "F2+F4", "F5", AMBIGUOUS)
    assert sy.group_index() == (1, 2, 2, 3)


def test_f1_mode_per_run_outcomes_in_closed_form():
    sy, o = outcomes(F1_RUNS, "F1")
    amb = len(sy.groups) + 1
    assert o.decision.tolist() == [1, amb, 2, 0]
    assert o.t_d.tolist() == [60, 65, 62, -1]
    # first permanent correct isolation: run 1 after the ambiguous samples; run 2 never
    assert o.t_i.tolist() == [60, 67, -1, -1]
    # first permanent detection: run 2 is NF again from sample 100
    assert o.t_dp.tolist() == [60, 65, -1, -1]


def test_f1_mode_figures_in_closed_form():
    sy, o = outcomes(F1_RUNS, "F1")
    res = mode_result("F1=+0.1", "F1", 0.1, o, sy.columns, DT)
    # run confusion: one run each for NF, F1, F2+F4, ambiguous
    assert res.run.estimate.tolist() == [0.25, 0.25, 0.25, 0.0, 0.25]
    assert float(res.detected.estimate) == 0.75
    assert float(res.correct.estimate) == 0.25
    assert float(res.wrong.estimate) == 0.5  # F2+F4 and ambiguous
    # sample confusion over [80, 120) (40 samples): runs 0, 1 all F1; run 2 F1 on 90..99; run 3 NF
    np.testing.assert_allclose(
        res.sample.estimate, [(0 + 0 + 30 + 40) / 160, (40 + 40 + 10 + 0) / 160, 0, 0, 0], atol=0
    )
    # delays from the onset over detected runs: 0, 0.5, 0.2 s; p90 by linear interpolation
    # between order statistics: position 0.9·(3−1) = 1.8 → 0.2 + 0.8·(0.5 − 0.2)
    assert float(res.delay.median) == pytest.approx(0.2, abs=1e-12)
    assert float(res.delay.p90) == pytest.approx(0.2 + 0.8 * 0.3, abs=1e-12)
    assert int(res.delay.n_detected) == 3
    # t_it: runs 0, 1 → 0 and 0.7 s; t_dt: 0 and 0.5 s; each exists in 2 of 4 runs
    assert float(res.t_it.median) == pytest.approx(0.35, abs=1e-12)
    assert int(res.t_it.n_detected) == 2
    assert float(res.t_dt.median) == pytest.approx(0.25, abs=1e-12)
    assert int(res.t_dt.n_detected) == 2
    # DAMADICS shares of W's 60 samples: detection 60, 55, 12, 0; correct 60, 53, 10, 0;
    # wrong or ambiguous 0, 2, 2, 0
    assert float(res.r_d.estimate) == pytest.approx((60 + 55 + 12) / 240, abs=1e-12)
    assert float(res.r_ti.estimate) == pytest.approx((60 + 53 + 10) / 240, abs=1e-12)
    assert float(res.r_fi.estimate) == pytest.approx((0 + 2 + 2) / 240, abs=1e-12)


def test_persistence_skips_short_stretches():
    # p = 3: run 1's two ambiguous samples and run 2's two F2+F4 samples do not persist
    _, o = outcomes(F1_RUNS, "F1", persistence=3)
    assert o.decision.tolist() == [1, 1, 1, 0]
    assert o.t_d.tolist() == [60, 67, 90, -1]
    # t_i and t_dp do not depend on the persistence
    assert o.t_i.tolist() == [60, 67, -1, -1]


def test_two_detectors_of_one_group_are_not_ambiguous():
    runs = [{"Rb": [(70, 120)], "Rc": [(60, 80)]}, {"Rc": [(100, 120)]}]
    sy, o = outcomes(runs, "F2")
    assert o.decision.tolist() == [2, 2]
    assert o.t_d.tolist() == [60, 100]
    assert o.t_i.tolist() == [60, 100]
    res = mode_result("F2=+1", "F2", 1.0, o, sy.columns, DT)
    assert float(res.correct.estimate) == 1.0


def test_never_firing_detector_gives_an_all_nf_row():
    runs = [{}, {"Ra": [(0, 30)]}, {}]  # only a pre-onset alarm of another detector
    sy, o = outcomes(runs, "F5")
    res = mode_result("F5=-400", "F5", -400.0, o, sy.columns, DT)
    assert res.run.estimate.tolist() == [1.0, 0.0, 0.0, 0.0, 0.0]
    assert res.sample.estimate.tolist() == [1.0, 0.0, 0.0, 0.0, 0.0]
    assert float(res.detected.estimate) == 0.0  # missed-detection rate 1
    assert float(res.correct.estimate) == 0.0
    assert int(res.delay.n_detected) == 0 and np.isnan(res.delay.median)
    assert int(res.t_it.n_detected) == 0


def test_two_groups_at_one_sample_are_ambiguous():
    dec = np.zeros((2, 1, 5), dtype=bool)
    dec[0, 0, 1:3] = True  # group 1 at samples 1, 2
    dec[1, 0, 2:4] = True  # group 2 at samples 2, 3
    assert diagnose(dec, [1, 2], 2)[0].tolist() == [0, 1, 3, 2, 0]


def test_rows_sum_to_one_on_random_decisions():
    rng = np.random.default_rng(7)
    sy = system()
    for fault in (None, "F1", "F2", "F3"):
        sig = {k: (rng.random((30, N)) < 0.02).astype(float) for k in NAMES}
        o = mode_outcomes(sy, sig, fault=fault, window=W, steady=STEADY, rate=RATE)
        res = mode_result("m", fault, 1.0, o, sy.columns, DT)
        # counts of a partition divided by the same n: 1 up to float rounding
        assert res.run.estimate.sum() == pytest.approx(1.0, abs=1e-12)
        assert res.sample.estimate.sum() == pytest.approx(1.0, abs=1e-12)


def test_nf_mode_false_alarm_is_any_alarm_in_w():
    runs = [{}, {"Ra": [(119, 120)]}, {"Rb": [(30, 59)]}, {}]  # run 2 alarms before W only
    sy, o = outcomes(runs, None)
    res = mode_result("NF", None, 0.0, o, sy.columns, DT)
    assert float(res.detected.estimate) == 0.25
    assert res.correct is None and res.t_it is None
    assert float(res.r_d.estimate) == pytest.approx(1 / 240, abs=1e-15)


# --- the per-run primitives against plain loops --------------------------------------------------


def _naive_persistent(d, w0, w1, p):
    out = []
    for row in d:
        hit = -1
        for k in range(w0, w1 - p + 1):
            if row[k] != 0 and all(row[k + j] == row[k] for j in range(p)):
                hit = k
                break
        out.append(hit)
    return out


def _naive_permanent(h, w0, w1):
    out = []
    for row in h:
        hit = -1
        for k in range(w0, w1):
            if all(row[k:w1]):
                hit = k
                break
        out.append(hit)
    return out


@pytest.mark.parametrize("p", [1, 2, 3, 7])
def test_persistent_first_matches_a_loop(p):
    rng = np.random.default_rng(p)
    # sticky random codes: stretches of various lengths
    d = np.zeros((40, 90), dtype=np.int8)
    for r in range(40):
        c = 0
        for k in range(90):
            if rng.random() < 0.3:
                c = int(rng.integers(0, 4))
            d[r, k] = c
    assert persistent_first(d, slice(20, 80), p).tolist() == _naive_persistent(d, 20, 80, p)


def test_first_permanent_matches_a_loop():
    rng = np.random.default_rng(3)
    h = np.cumsum(rng.random((60, 50)) < 0.05, axis=1) % 2 == 1
    assert first_permanent(h, slice(10, 45)).tolist() == _naive_permanent(h, 10, 45)


def test_offset_gives_the_same_outcomes():
    sy = system()
    full = signals(F1_RUNS)
    a = mode_outcomes(sy, full, fault="F1", window=W, steady=STEADY, rate=RATE)
    part = {k: v[:, 50:] for k, v in full.items()}
    b = mode_outcomes(sy, part, fault="F1", window=W, steady=STEADY, rate=RATE, offset=50)
    for name in ("decision", "t_d", "t_i", "t_dp", "window_counts", "steady_counts"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
