"""Intervals: formulas against closed forms, and coverage on synthetic Bernoulli cases."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import beta, binom, norm

from ehafdi.analysis.intervals import binomial_interval, run_mean_interval
from ehafdi.errors import ConfigError


def _wilson_closed_form(k: np.ndarray, n: int, level: float) -> tuple[np.ndarray, np.ndarray]:
    # notes §B.4: centre (p + z²/2n)/(1 + z²/n), half-width z·√(p(1−p)/n + z²/4n²)/(1 + z²/n)
    z = norm.isf((1 - level) / 2)
    p = k / n
    centre = (p + z**2 / (2 * n)) / (1 + z**2 / n)
    half = z * np.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / (1 + z**2 / n)
    return centre - half, centre + half


def test_wilson_matches_closed_form():
    k = np.array([[0, 1, 7], [32, 364, 400]])
    iv = binomial_interval(k, 400, level=0.95, method="wilson")
    lo, hi = _wilson_closed_form(k, 400, 0.95)
    assert iv.lo.shape == k.shape
    # the closed form is algebraically the same interval: agreement to rounding
    np.testing.assert_allclose(iv.lo, lo, atol=1e-12)
    np.testing.assert_allclose(iv.hi, hi, atol=1e-12)
    np.testing.assert_array_equal(iv.estimate, k / 400)
    # notes §B.4 quote: 364/400 → Wilson [0.878, 0.934], 32/400 → [0.057, 0.111]
    assert (round(float(iv.lo[1, 1]), 3), round(float(iv.hi[1, 1]), 3)) == (0.878, 0.934)
    assert (round(float(iv.lo[1, 0]), 3), round(float(iv.hi[1, 0]), 3)) == (0.057, 0.111)


@pytest.mark.parametrize("n", [1, 2, 20, 199, 400])
@pytest.mark.parametrize("level", [0.9, 0.95, 0.99])
def test_wilson_is_scipys_proportion_ci_bit_for_bit(n, level):
    # binomial_interval computes Wilson bounds on arrays; every count must give exactly the
    # bounds scipy's binomtest(k, n).proportion_ci(method="wilson") gives, so that no printed
    # interval moves with the vectorisation
    from scipy.stats import binomtest

    k = np.arange(n + 1)
    iv = binomial_interval(k, n, level=level, method="wilson")
    for kk in k:
        ci = binomtest(int(kk), n).proportion_ci(confidence_level=level, method="wilson")
        assert (iv.lo[kk], iv.hi[kk]) == (ci.low, ci.high), (kk, n, level)


def test_clopper_pearson_matches_beta_quantiles():
    k = np.arange(0, 51)
    n = 50
    iv = binomial_interval(k, n, level=0.9, method="exact")
    a = 0.1
    lo = np.where(k == 0, 0.0, beta.ppf(a / 2, k, n - k + 1))
    hi = np.where(k == n, 1.0, beta.ppf(1 - a / 2, k + 1, n - k))
    # same Beta quantiles, computed by scipy two ways: agreement to root-finding precision
    np.testing.assert_allclose(iv.lo, lo, atol=1e-9)
    np.testing.assert_allclose(iv.hi, hi, atol=1e-9)


def _exact_coverage(p: float, n: int, method: str) -> float:
    k = np.arange(n + 1)
    iv = binomial_interval(k, n, method=method)
    covers = (iv.lo <= p) & (p <= iv.hi)
    return float(binom.pmf(k, n, p)[covers].sum())


@pytest.mark.parametrize("p", [0.05, 0.1, 0.5, 0.9, 0.93])
def test_binomial_coverage_on_synthetic_bernoulli(p):
    n, reps = 100, 4000
    rng = np.random.default_rng(12345)
    trials = rng.random((reps, n)) < p  # 4000 repetitions of 100 independent Bernoulli trials
    k = trials.sum(axis=1)
    for method in ("wilson", "exact"):
        iv = binomial_interval(k, n, method=method)
        simulated = float(((iv.lo <= p) & (p <= iv.hi)).mean())
        exact = _exact_coverage(p, n, method)
        # simulated vs exact coverage: 4 binomial standard errors of a 4000-rep proportion
        se = np.sqrt(exact * (1 - exact) / reps)
        assert abs(simulated - exact) < 4 * se + 1e-12, (method, simulated, exact)
        if method == "exact":
            # Clopper–Pearson never covers less than nominal (its defining property)
            assert exact >= 0.95
        else:
            # Wilson oscillates around nominal; Brown, Cai & DasGupta (2001, Fig. 4) show it
            # stays within ±0.03 of 0.95 for n = 100 at these p
            assert 0.92 <= exact <= 0.98


def _markov_indicators(rng, shape, n_samples, p, rho):
    """Two-state Markov chains, stationary P(1) = p, lag-1 correlation rho (started stationary)."""
    p11 = p + rho * (1 - p)  # P(1 → 1)
    p01 = p * (1 - rho)  # P(0 → 1)
    x = rng.random(shape) < p
    total = x.astype(np.int64)
    for _ in range(n_samples - 1):
        u = rng.random(shape)
        x = np.where(x, u < p11, u < p01)
        total += x
    return total


def test_run_level_interval_coverage_with_correlated_samples():
    reps, runs, n_samples, p, rho = 1000, 100, 400, 0.1, 0.9
    rng = np.random.default_rng(7)
    counts = _markov_indicators(rng, (reps, runs), n_samples, p, rho)
    fractions = counts / n_samples  # (reps, runs)
    iv = run_mean_interval(fractions.T, method="t")  # runs axis first, reps as the "grid"
    cover = float(((iv.lo <= p) & (p <= iv.hi)).mean())
    # nominal 0.95; 1000 reps give a standard error of 0.007, and the t approximation on 100 runs
    # of a skewed fraction costs about another 0.01: accept [0.92, 0.975]
    assert 0.92 <= cover <= 0.975, cover
    # treating the 40 000 correlated samples as independent trials badly under-covers
    naive = binomial_interval(counts.sum(axis=1), runs * n_samples, method="wilson")
    naive_cover = float(((naive.lo <= p) & (p <= naive.hi)).mean())
    assert naive_cover < 0.6, naive_cover


def test_bootstrap_interval_coverage_and_reproducibility():
    reps, runs, n_samples, p, rho = 300, 100, 200, 0.1, 0.8
    rng = np.random.default_rng(11)
    fractions = _markov_indicators(rng, (reps, runs), n_samples, p, rho) / n_samples
    iv = run_mean_interval(fractions.T, method="bootstrap", n_boot=1000, seed=3)
    cover = float(((iv.lo <= p) & (p <= iv.hi)).mean())
    # nominal 0.95, 300 reps (SE 0.013), percentile bootstrap slightly liberal: accept [0.90, 0.98]
    assert 0.90 <= cover <= 0.98, cover
    again = run_mean_interval(fractions.T, method="bootstrap", n_boot=1000, seed=3)
    np.testing.assert_array_equal(iv.lo, again.lo)


def test_t_interval_matches_scipy():
    from scipy import stats

    rng = np.random.default_rng(0)
    f = rng.random((40, 3)) * 0.3 + 0.35
    iv = run_mean_interval(f, level=0.9)
    for j in range(3):
        lo, hi = stats.t.interval(0.9, 39, loc=f[:, j].mean(), scale=stats.sem(f[:, j]))
        assert iv.lo[j] == pytest.approx(lo, abs=1e-12)
        assert iv.hi[j] == pytest.approx(hi, abs=1e-12)


@pytest.mark.parametrize(
    "call",
    [
        lambda: binomial_interval(np.array([3]), 0),
        lambda: binomial_interval(np.array([5]), 4),
        lambda: binomial_interval(np.array([1]), 4, method="wald"),
        lambda: binomial_interval(np.array([1]), 4, level=1.5),
        lambda: run_mean_interval(np.array([0.5])),
        lambda: run_mean_interval(np.ones((3, 2)), method="z"),
    ],
)
def test_bad_arguments_raise_config_error(call):
    with pytest.raises(ConfigError):
        call()


def test_t_interval_never_collapses_when_all_runs_agree():
    iv = run_mean_interval(np.zeros((60, 2)))
    _, hi = _wilson_closed_form(np.zeros(2), 60, 0.95)
    np.testing.assert_allclose(iv.hi, hi, atol=1e-12)
    assert (iv.hi > 0.05).all() and (iv.lo == 0).all()


def test_delay_p90_is_numpys_nanpercentile_bit_for_bit():
    # delay_stats computes the 90th percentile on the whole grid at once; it must equal
    # np.nanpercentile(…, 90, axis=0) exactly, for every count of detecting runs (none, one,
    # all), with ties, on delays that are multiples of the sample period
    import warnings

    from ehafdi.analysis.delays import delay_stats

    rng = np.random.default_rng(3)
    n_runs = 41
    first = rng.integers(5990, 7000, size=(n_runs, 60))
    for j in range(60):  # column j: a random number of detecting runs, some never
        first[rng.permutation(n_runs)[: rng.integers(0, n_runs + 1)], j] = -1
    first[:, 0] = -1
    first[1:, 1] = -1
    first[:, 2] = 6500  # all tied
    d = delay_stats(first, 6000, 6900, 1e-3)
    detected = (first >= 6000) & (first < 6900)
    delay = np.where(detected, (first - 6000) * 1e-3, np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        want = np.nanpercentile(delay, 90.0, axis=0)
    np.testing.assert_array_equal(d.p90, want)
    assert np.isnan(d.p90[0]) and d.n_detected[0] == 0
