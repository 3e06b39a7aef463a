"""D-matrix statistics on synthetic residual blocks with known shifts and spreads."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import norm

from ehafdi.analysis.dmatrix import (
    PAPER_RESIDUALS,
    PAPER_TABLE2,
    DMatrixRule,
    agreement,
    compute_dmatrix,
    per_sample_auc,
    window_means,
)
from ehafdi.errors import ConfigError

RES = ("A", "B", "C", "D")
WIN = slice(100, 500)


def blocks(seed=0, runs=40, n=500, rr_sd=0.05):
    """NF: unit white noise plus a per-run offset (sd rr_sd); ref NF with another seed."""
    rng = np.random.default_rng(seed)
    nf = rng.normal(size=(runs, 4, n)) + rr_sd * rng.normal(size=(runs, 4, 1))
    ref = rng.normal(size=(runs, 4, n)) + rr_sd * rng.normal(size=(runs, 4, 1))
    return nf, ref


def test_effects_against_the_definitions():
    nf, ref = blocks()
    shift = np.array([0.0, 0.1, 0.5, -2.0])  # in per-sample σ ≈ 1
    fault = nf.copy()
    fault[:, :, 300:] += shift[None, :, None]  # a step inside the window (half of it shifted)
    dm = compute_dmatrix(["Fx"], [fault], nf, ref, RES, WIN, window_s=(0.1, 0.5))
    # Δ is exactly the mean shift over the window (paired by run: noise cancels bit for bit)
    np.testing.assert_allclose(dm.delta[0], shift * 200 / 400, rtol=0, atol=1e-12)
    m = nf[:, :, WIN].mean(axis=-1)
    np.testing.assert_allclose(dm.sd_rr, m.std(axis=0, ddof=1), rtol=1e-12)
    sig = np.array([nf[:, j, WIN].std(ddof=1) for j in range(4)])
    np.testing.assert_allclose(dm.sigma_s, sig, rtol=1e-12)
    np.testing.assert_allclose(dm.z_rr[0], dm.delta[0] / dm.sd_rr, rtol=1e-12)
    np.testing.assert_allclose(dm.z_ps[0], dm.delta[0] / dm.sigma_s, rtol=1e-12)
    # sd_rr ≈ sqrt(1/400 + 0.05²) = 0.0707: A shift 0 → 0; B 0.05 σ (z_rr 0.7) → 0;
    # C 0.25 σ (z_rr 3.5, z_ps 0.25) → 1; D −1 σ → 1; NF row 0
    assert dm.matrix.tolist() == [[0, 0, 1, 1], [0, 0, 0, 0]]
    assert dm.faults == ("Fx", "NF") and dm.non_isolable == []


def test_rule_needs_both_conditions():
    nf, ref = blocks(rr_sd=0.0)  # sd_rr = 1/sqrt(400) = 0.05: 0.18 σ is z_rr 3.6 but z_ps 0.18
    fault = nf + np.array([0.18, 0.25, 0.0, 0.0])[None, :, None]
    dm = compute_dmatrix(["F"], [fault], nf, ref, RES, WIN)
    assert dm.matrix[0].tolist() == [0, 1, 0, 0]
    assert abs(dm.z_rr[0, 0]) > 2.5  # significant, but under the practical floor
    loose = compute_dmatrix(["F"], [fault], nf, ref, RES, WIN, rule=DMatrixRule(z_ps_min=0.1))
    assert loose.matrix[0].tolist() == [1, 1, 0, 0]


def test_detection_probability_matches_gaussian_closed_form():
    # many runs so the binomial estimate is tight; window means Gaussian with sd s = 0.05
    runs, win = 2000, slice(20, 120)
    nf, ref = blocks(seed=3, runs=runs, n=120, rr_sd=0.0)
    s = 1 / np.sqrt(100)
    d = np.array([0.0, 1.0, 2.0, 3.0]) * s
    # an independent fault noise (not CRN) so that per-run detection is the textbook one
    rng = np.random.default_rng(11)
    fault = rng.normal(size=nf.shape) + d[None, :, None]
    dm = compute_dmatrix(["F"], [fault], nf, ref, RES, win, rule=DMatrixRule(alpha=0.05))
    z = norm.isf(0.025)
    expected = norm.sf(z - d / s) + norm.cdf(-z - d / s)
    # tolerance: 4 binomial standard errors over 2000 runs, plus sd_rr estimation error (~2 %)
    tol = 4 * np.sqrt(expected * (1 - expected) / runs) + 0.02
    assert np.all(np.abs(dm.p_detect[0] - expected) < tol), (dm.p_detect[0], expected)
    # the NF row's value is the measured false-alarm rate of the independent block
    assert np.all(np.abs(dm.p_detect[1] - 0.05) < 4 * np.sqrt(0.05 * 0.95 / runs) + 0.01)
    assert np.all(dm.p_lo <= dm.p_detect) and np.all(dm.p_detect <= dm.p_hi)


def test_auc_against_brute_force_and_closed_form():
    rng = np.random.default_rng(5)
    x = np.round(rng.normal(size=300), 1)  # rounded: ties exercise the ½ term
    y = np.round(rng.normal(size=200), 1)
    brute = np.mean([(xi > yj) + 0.5 * (xi == yj) for xi in x for yj in y])
    assert per_sample_auc(x, y) == pytest.approx(brute, abs=1e-12)
    # X ~ N(d, 1), Y ~ N(0, 1): AUC = Φ(d/√2); tolerance 5 standard errors (n = 20000 each)
    d = 0.5
    big_x, big_y = rng.normal(d, 1, 20000), rng.normal(0, 1, 20000)
    assert per_sample_auc(big_x, big_y) == pytest.approx(norm.cdf(d / np.sqrt(2)), abs=5 * 0.003)


def test_identical_rows_form_groups_and_agreement():
    nf, ref = blocks(seed=1)
    f1 = nf + np.array([0, 0, 1.0, 0])[None, :, None]
    f2 = nf + np.array([0, 0, 2.0, 0])[None, :, None]
    f3 = nf + np.array([1.0, 0, 0, 0])[None, :, None]
    dm = compute_dmatrix(["F1", "F2", "F3"], [f1, f2, f3], nf, ref, RES, WIN)
    assert dm.non_isolable == [["F1", "F2"]]
    js = dm.to_json()
    assert {"faults", "residuals", "matrix", "effect", "non_isolable"} <= set(js)
    assert js["matrix"][-1] == [0, 0, 0, 0]
    ref_m = {"F1": (0, 0, 1, 0), "F3": (0, 0, 0, 0), "NF": (0, 0, 0, 0)}
    agree, total, diff = agreement(dm, ref_m, RES)
    assert (agree, total) == (11, 12) and diff == [("F3", "A", 1, 0)]


def test_paper_table2_constants():
    assert len(PAPER_RESIDUALS) == 10 and all(len(r) == 10 for r in PAPER_TABLE2.values())
    assert PAPER_TABLE2["F2"] == PAPER_TABLE2["F4"]


def test_bad_blocks():
    nf, ref = blocks()
    with pytest.raises(ConfigError, match="shape"):
        compute_dmatrix(["F"], [nf[:, :2]], nf, ref, RES, WIN)
    with pytest.raises(ConfigError, match="no samples"):
        window_means(nf, slice(600, 700))
    with pytest.raises(ConfigError, match="NF"):
        compute_dmatrix(["NF"], [nf], nf, ref, RES, WIN)
    with pytest.raises(ConfigError, match="alpha"):
        DMatrixRule(alpha=1.5)
