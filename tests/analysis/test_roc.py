"""ROC analysis from sweep counts: rates, delays, acceptance, recommendation, Pareto, AUC, ceiling.

The sweep counts here come from a plain direct evaluation of a DH1-shaped decision at every grid
point on synthetic residuals (so these tests do not depend on the hypothesis compiler); the
comparison of the compiler's one-pass sweep with direct evaluation is in tests/cli/test_roc.py.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.stats import mannwhitneyu, norm

from ehafdi.analysis.intervals import binomial_interval
from ehafdi.analysis.roc import (
    Acceptance,
    GridRoc,
    auc,
    case_rates,
    consec_gaussian_roc,
    max_rate,
    monotonicity,
    pareto_front,
    per_run_rate,
    per_sample_rate,
    recommend,
    shift_and_sigma,
    sweep_counts,
)
from ehafdi.errors import ConfigError

DT = 1e-3


def _dh1_like(r: np.ndarray, g: np.ndarray, tx: float, tg: float) -> np.ndarray:
    """consec(r > tx, 2) & (g < tg), trailing, sample 0 undefined (= no alarm). Plain loops."""
    runs, n = r.shape
    out = np.zeros((runs, n), bool)
    for i in range(runs):
        for k in range(1, n):
            out[i, k] = r[i, k - 1] > tx and r[i, k] > tx and g[i, k] < tg
    return out


def _direct_counts(r, g, tx_values, tg_values, window):
    """Sweep-shaped counts by evaluating the decision at every grid point."""
    runs = r.shape[0]
    alarms = np.zeros((runs, len(tx_values), len(tg_values)), np.int64)
    first = np.full_like(alarms, -1)
    for a, tx in enumerate(tx_values):
        for b, tg in enumerate(tg_values):
            d = _dh1_like(r, g, tx, tg)[:, window]
            alarms[:, a, b] = d.sum(axis=1)
            for i in range(runs):
                hits = np.flatnonzero(d[i])
                first[i, a, b] = window.start + hits[0] if hits.size else -1
    return sweep_counts(
        axes=("Tx", "Tg"),
        values=(np.asarray(tx_values, float), np.asarray(tg_values, float)),
        alarms=alarms,
        first=first,
        window=window,
        dt=DT,
    )


@pytest.fixture(scope="module")
def synthetic():
    """CRN synthetic residuals: 60 runs × 1200 samples, a +1.5σ shift from sample 600 under 'F'."""
    rng = np.random.default_rng(2019)
    runs, n, onset = 60, 1200, 600
    noise = rng.standard_normal((runs, n))
    gate = np.abs(rng.standard_normal((runs, n)))  # a gate the fault does not move
    shift = np.zeros(n)
    shift[onset:] = 1.5
    return {"nf": noise, "f": noise + shift, "gate": gate, "onset": onset, "n": n}


TX = [0.0, 0.5, 1.0, 1.5, 2.0, 2.5]
TG = [1.0, 1.5, 2.0, 3.0]


def test_per_sample_and_per_run_rates_match_loops(synthetic):
    s = synthetic
    win = slice(800, 1200)
    c = _direct_counts(s["f"], s["gate"], TX, TG, win)
    ps = per_sample_rate(c)
    for a, b in itertools.product(range(len(TX)), range(len(TG))):
        d = _dh1_like(s["f"], s["gate"], TX[a], TG[b])[:, win]
        assert ps.estimate[a, b] == pytest.approx(d.mean(axis=1).mean(), abs=1e-15)
    run_c = _direct_counts(s["f"], s["gate"], TX, TG, slice(s["onset"], s["n"]))
    pr = per_run_rate(run_c, 700)
    for a, b in itertools.product(range(len(TX)), range(len(TG))):
        d = _dh1_like(s["f"], s["gate"], TX[a], TG[b])[:, s["onset"] : 700]
        k = int(d.any(axis=1).sum())
        assert pr.estimate[a, b] == k / 60
        ref = binomial_interval(np.array(k), 60)
        assert pr.lo[a, b] == ref.lo and pr.hi[a, b] == ref.hi


def test_delays_match_a_loop(synthetic):
    s = synthetic
    run_c = _direct_counts(s["f"], s["gate"], TX, TG, slice(s["onset"], s["n"]))
    cr = case_rates("F", run_c, run_c, onset_index=s["onset"], run_stop=1000)
    for a, b in itertools.product(range(len(TX)), range(len(TG))):
        d = _dh1_like(s["f"], s["gate"], TX[a], TG[b])
        delays = []
        for i in range(60):
            hits = np.flatnonzero(d[i, s["onset"] : 1000])
            if hits.size:
                delays.append(hits[0] * DT)
        assert cr.delays.n_detected[a, b] == len(delays)
        if delays:
            assert cr.delays.median[a, b] == pytest.approx(np.median(delays), abs=1e-12)
            assert cr.delays.p90[a, b] == pytest.approx(np.percentile(delays, 90), abs=1e-12)
        else:
            assert np.isnan(cr.delays.median[a, b])


def test_rates_are_monotone_in_each_threshold_under_crn(synthetic):
    s = synthetic
    c = _direct_counts(s["f"], s["gate"], TX, TG, slice(800, 1200))
    # r > Tx: non-increasing in Tx; g < Tg: non-decreasing in Tg
    assert monotonicity(per_sample_rate(c).estimate) == ["decreasing", "increasing"]
    assert monotonicity(per_run_rate(c).estimate)[0] in ("decreasing", "constant")


def test_per_run_false_alarm_grows_with_window_length(synthetic):
    s = synthetic
    c = _direct_counts(s["nf"], s["gate"], TX, TG, slice(s["onset"], s["n"]))
    stops = [610, 650, 700, 800, 1000, 1200]
    rates = np.stack([per_run_rate(c, stop).estimate for stop in stops])
    assert (np.diff(rates, axis=0) >= 0).all()
    # and strictly, somewhere: at Tx = 1.5 a 10-sample window rarely alarms, a 600-sample one does
    assert rates[-1, 3, 3] > rates[0, 3, 3]


def test_acceptance_recommendation_and_pareto_against_brute_force():
    rng = np.random.default_rng(5)
    for _ in range(50):
        shape = (rng.integers(1, 6), rng.integers(1, 6))
        # coarse values so that ties occur
        pd_k = rng.integers(80, 101, size=shape)
        fa_k = rng.integers(0, 20, size=shape)
        pd = binomial_interval(pd_k, 100)
        fa = binomial_interval(fa_k, 100)
        values = (np.arange(shape[0]) * 0.1, np.arange(shape[1]) * 1.0)
        for on in ("estimate", "bounds"):
            acc = Acceptance(on=on)
            ok = acc.mask(pd, fa)
            cells = list(itertools.product(range(shape[0]), range(shape[1])))
            for c in cells:
                if on == "estimate":
                    assert ok[c] == (pd.estimate[c] > 0.9 and fa.estimate[c] < 0.1)
                else:
                    assert ok[c] == (pd.lo[c] > 0.9 and fa.hi[c] < 0.1)
            rec = recommend(("A", "B"), values, pd, fa, acc)
            good = [c for c in cells if ok[c]]
            if not good:
                assert rec is None
            else:
                best = min(good, key=lambda c: (-pd.estimate[c], fa.estimate[c], c))
                assert rec.index == best
                assert rec.thresholds == {"A": values[0][best[0]], "B": values[1][best[1]]}
        front = pareto_front(pd.estimate, fa.estimate)
        cells = list(itertools.product(range(shape[0]), range(shape[1])))

        def dominated(c, pd=pd, fa=fa, cells=cells):
            return any(
                pd.estimate[o] >= pd.estimate[c]
                and fa.estimate[o] <= fa.estimate[c]
                and (pd.estimate[o] > pd.estimate[c] or fa.estimate[o] < fa.estimate[c])
                for o in cells
            )

        expected_points = {(pd.estimate[c], fa.estimate[c]) for c in cells if not dominated(c)}
        got_points = [(pd.estimate[c], fa.estimate[c]) for c in front]
        assert len(got_points) == len(set(got_points))
        assert set(got_points) == expected_points


def test_max_over_fas_cases():
    a = binomial_interval(np.array([[1, 9], [3, 4]]), 50)
    b = binomial_interval(np.array([[2, 1], [3, 8]]), 50)
    m = max_rate([a, b])
    np.testing.assert_array_equal(m.estimate, np.array([[2, 9], [3, 8]]) / 50)
    np.testing.assert_array_equal(m.hi, np.maximum(a.hi, b.hi))
    assert max_rate([a]) is a
    with pytest.raises(ConfigError):
        max_rate([])


def test_grid_roc_uses_worst_fas_case(synthetic):
    s = synthetic
    win = slice(800, 1200)
    f = _direct_counts(s["f"], s["gate"], TX, TG, win)
    nf = _direct_counts(s["nf"], s["gate"], TX, TG, win)
    worse = _direct_counts(s["nf"] + 0.5, s["gate"], TX, TG, win)  # a FAS case nearer the fault
    det = case_rates("F", f, f, onset_index=600)
    fas = {"NF": case_rates("NF", nf, nf), "G": case_rates("G", worse, worse)}
    roc = GridRoc("F", ("Tx", "Tg"), f.values, det, fas, {"sample": (0.8, 1.2), "run": (0.8, 1.2)})
    np.testing.assert_array_equal(
        roc.pfa("sample").estimate,
        np.maximum(fas["NF"].sample.estimate, fas["G"].sample.estimate),
    )
    rec = roc.recommend("sample", Acceptance(pd_min=0.3, pfa_max=0.2))
    assert rec is not None and rec.pd > 0.3 and rec.pfa < 0.2
    label = rec.paper_label()
    assert label.startswith("(") and label.count(",") == 3


def test_auc_matches_mann_whitney_and_closed_form():
    rng = np.random.default_rng(1)
    delta = 1.0
    nf = rng.standard_normal(20000)
    f = rng.standard_normal(20000) + delta
    grid = np.quantile(np.concatenate([nf, f]), np.linspace(0, 1, 801))
    pfa = (nf[None, :] > grid[:, None]).mean(axis=1)
    pd = (f[None, :] > grid[:, None]).mean(axis=1)
    area = auc(pfa, pd)
    u = mannwhitneyu(f, nf).statistic / (f.size * nf.size)
    # an 801-point quantile grid resolves the empirical ROC to ~1e-3 in area
    assert area == pytest.approx(u, abs=2e-3)
    # closed form Φ(δ/√2) = 0.760; sampling SE of the AUC at 20 000 per class ≈ 0.003
    assert area == pytest.approx(norm.cdf(delta / np.sqrt(2)), abs=0.012)
    assert auc(np.array([0.0, 1.0]), np.array([0.0, 1.0])) == pytest.approx(0.5)


def test_pair_test_ceiling_against_simulation():
    rng = np.random.default_rng(3)
    sigma, shift, n = 0.05, 0.09, 400_000
    x = rng.standard_normal(n) * sigma
    for t in (0.0, 0.05, 0.1):
        fa = float(((x[:-1] > t) & (x[1:] > t)).mean())
        d = float(((x[:-1] + shift > t) & (x[1:] + shift > t)).mean())
        # 400 000 pair indicators (lag-1 correlated): SE below 1e-3; accept 5e-3
        assert consec_gaussian_roc(fa, shift, sigma, 2) == pytest.approx(d, abs=5e-3)
    # a shift that varies over time: the mean over its values of the constant-shift curve
    pf = np.array([0.01, 0.1])
    mixed = consec_gaussian_roc(pf, np.array([0.04, 0.14]), sigma, 2)
    halves = (consec_gaussian_roc(pf, 0.04, sigma, 2) + consec_gaussian_roc(pf, 0.14, sigma, 2)) / 2
    np.testing.assert_allclose(mixed, halves, rtol=1e-12)
    # the notes' numbers: a 1.8σ shift reaches only 0.82 at P_FA = 0.1, 2.11σ reaches 0.9
    assert float(consec_gaussian_roc(0.1, 1.8, 1.0, 2)) == pytest.approx(0.822, abs=1e-3)
    assert float(consec_gaussian_roc(0.1, 2.11, 1.0, 2)) == pytest.approx(0.90, abs=2e-3)


def test_gated_pair_test_stays_below_its_ceiling(synthetic):
    s = synthetic
    win = slice(800, 1200)
    f = _direct_counts(s["f"], s["gate"], TX, TG, win)
    nf = _direct_counts(s["nf"], s["gate"], TX, TG, win)
    shifts, sigma = shift_and_sigma(s["f"][:, win], s["nf"][:, win])
    np.testing.assert_allclose(shifts, 1.5, atol=1e-12)  # CRN: the shift is exact
    shift = shifts
    pd, fa = per_sample_rate(f), per_sample_rate(nf)
    ceiling = consec_gaussian_roc(fa.hi, shift, sigma, 2)
    assert (pd.lo <= ceiling).all()


def test_sweep_counts_validate_shapes():
    with pytest.raises(ConfigError, match="shape"):
        sweep_counts(("T",), (np.arange(3.0),), np.zeros((4, 2)), np.zeros((4, 3)), slice(0, 5), DT)
    with pytest.raises(ConfigError, match="window"):
        sweep_counts(("T",), (np.arange(3.0),), np.zeros((4, 3)), np.zeros((4, 3)), slice(5, 5), DT)
    c = sweep_counts(("T",), (np.arange(3.0),), np.zeros((4, 3)), -np.ones((4, 3)), slice(0, 5), DT)
    with pytest.raises(ConfigError, match="window end"):
        per_run_rate(c, 9)
    with pytest.raises(ConfigError):
        Acceptance(on="median")


@pytest.mark.parametrize("n", [1, 2, 3, 10, 401, 9999])
def test_sorted_quantiles_are_numpys_quantile_bit_for_bit(n):
    # the single-residual ROC takes its threshold grid from sorted_quantiles of one sort; it
    # must be np.quantile's grid exactly (ties, a constant run, n = 1, both ends of [0, 1])
    from ehafdi.analysis.roc import sorted_quantiles

    rng = np.random.default_rng(n)
    for x in (
        rng.standard_normal(n),
        np.round(rng.standard_normal(n), 1),  # ties
        np.full(n, 0.25),
        rng.exponential(size=n) * 1e-3,
    ):
        for q in (np.linspace(0.0, 1.0, 200), np.array([0.0, 0.1, 0.5, 0.9, 0.999, 1.0])):
            np.testing.assert_array_equal(sorted_quantiles(np.sort(x), q), np.quantile(x, q))
    with_nan = rng.standard_normal(n)
    with_nan[0] = np.nan
    q = np.linspace(0, 1, 5)
    np.testing.assert_array_equal(sorted_quantiles(np.sort(with_nan), q), np.quantile(with_nan, q))
