"""The dual EKF engine: van Loan, the exact-KF special case, dual vs joint, determinism, validation."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from ehafdi.errors import ConfigError
from ehafdi.estimators.dekf import E1, E2, E3, declarations, engine, models
from ehafdi.plant import simulate
from ehafdi.scenario import FaultCase, Scenario
from tests import naive

SC = Scenario()


# --- van Loan -----------------------------------------------------------------------------------


def test_van_loan_matches_quadrature_on_a_stiff_system():
    # the notes' stiff 3-state check (λ = −1e4, −10, −0.5; T = 1 ms), rotated to be non-normal
    rng = np.random.default_rng(0)
    V = rng.standard_normal((3, 3))
    A = V @ np.diag([-1e4, -10.0, -0.5]) @ np.linalg.inv(V)
    Qc = np.diag([1.0, 0.1, 0.01])
    T = 1e-3
    ref = naive.van_loan_quadrature(A, Qc, T)
    got = engine.van_loan(A, Qc, T)
    # degree-8 Taylor after scaling to norm ≤ 1/2: truncation ≤ 5e-9 relative (kernel docstring)
    np.testing.assert_allclose(got, ref, rtol=1e-7, atol=1e-9 * np.abs(ref).max())
    # diagonal A: closed form q/(2|λ|)·(1 − e^{−2|λ|T}); the shortcut Qc·T is 20× too large there
    lam = np.array([-1e4, -10.0, -0.5])
    closed = np.diag(np.diag(Qc) / (-2 * lam) * (1 - np.exp(2 * lam * T)))
    np.testing.assert_allclose(engine.van_loan(np.diag(lam), Qc, T), closed, rtol=1e-7, atol=0)
    assert Qc[0, 0] * T / closed[0, 0] > 19


@pytest.mark.parametrize("model", [declarations.E1, declarations.E2])
def test_van_loan_matches_quadrature_on_the_eha_models(model):
    prm = models.plant_vector(SC.plant)
    x0 = models.equilibrium(model, SC.plant, 2.0, prm)
    n, p = declarations.MODEL_SIZES[model]
    A = np.zeros((n, n))
    models.model_jac(model, x0, 2.0, np.zeros(p), prm, A, np.zeros((n, p)), np.zeros(n))
    Qc = np.diag([1e-8, 1e-4, 0.1, 1e-6, 1e-2, 1e-8][:n])
    ref = naive.van_loan_quadrature(A, Qc, 1e-3)
    got = engine.van_loan(A, Qc, 1e-3)
    np.testing.assert_allclose(got, ref, rtol=1e-7, atol=1e-9 * np.abs(ref).max())


# --- a linear-Gaussian model: the engine is the exact Kalman filter -----------------------------


def _linear_problem(runs=1, N=400, seed=1):
    A = np.array([[0.0, 1.0, 0.0], [-400.0, -8.0, 30.0], [0.0, 0.0, -50.0]])
    b = np.array([0.0, 0.0, 50.0])
    H = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    R = np.diag([0.01**2, 0.05**2])
    Qc = np.diag([0.0, 4.0, 1.0])
    Ru = 0.2**2
    T, nsub = 1e-3, 2
    Phi, Gam = naive.rk4_linear_map(A, b, T / nsub, nsub)
    Qd = naive.van_loan_quadrature(A, Qc, T)
    rng = np.random.default_rng(seed)
    u = np.sin(np.arange(N) * 0.01)[None, :] + 0.3 * rng.standard_normal((runs, N))
    x = np.zeros((runs, N, 3))
    P0 = np.diag([1e-4, 1e-2, 1e-3])
    Lq = np.linalg.cholesky(Qd + 1e-30 * np.eye(3))
    for r in range(runs):
        x[r, 0] = np.linalg.cholesky(P0) @ rng.standard_normal(3)
        for k in range(1, N):
            noise_u = np.sqrt(Ru) * rng.standard_normal()
            x[r, k] = (
                Phi @ x[r, k - 1] + Gam * (u[r, k - 1] + noise_u) + Lq @ rng.standard_normal(3)
            )
    y = x @ H.T + rng.standard_normal((runs, N, 2)) * np.sqrt(np.diag(R))
    prm = np.concatenate([A.ravel(), b])
    kw = dict(
        model=models.LINEAR, prm=prm, H=H, R=R, Qc=Qc, Ru=Ru, x0=np.zeros(3), P0=P0,
        theta0=np.zeros(0), Pw0=np.zeros((0, 0)), Qw=np.zeros((0, 0)), y=y, u=u, T=T,
        substeps=nsub, linear_input=False,
    )  # fmt: skip
    return kw, (Phi, Gam, Qd), x


def test_engine_equals_exact_kalman_filter_on_a_linear_gaussian_model():
    kw, (Phi, Gam, Qd), _ = _linear_problem()
    res = engine.run_filter(**kw, store_x=True)
    innov, nis, xs, Ps = naive.kalman_filter(
        Phi, Gam, kw["H"], kw["R"], Qd, kw["Ru"], kw["x0"], kw["P0"], kw["y"][0], kw["u"][0]
    )
    # same equations, different arithmetic order and van Loan vs quadrature (≤ 1e-7 relative):
    np.testing.assert_allclose(res.innov[0], innov, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(res.nis[0], nis, rtol=1e-5, atol=1e-9)
    np.testing.assert_allclose(res.x[0], xs, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(
        res.x_sigma[0], np.sqrt(np.diagonal(Ps, axis1=1, axis2=2)), rtol=1e-6
    )


def test_nees_and_nis_in_their_chi2_bands_on_the_linear_model():
    M, N = 50, 400
    kw, _, x = _linear_problem(runs=M, N=N, seed=5)
    res = engine.run_filter(**kw, truth_x=x)
    n, m = 3, 2
    # ensemble means over M runs: M·ε̄_k ~ χ²(M·dim); ~95 % of steps inside the 95 % band
    for stat, dim in ((res.nees, n), (res.nis, m)):
        lo, hi = chi2.ppf([0.025, 0.975], M * dim) / M
        ens = stat.mean(axis=0)
        share = np.mean((ens > lo) & (ens < hi))
        assert share > 0.90, share  # 0.95 expected; 400 correlated steps: binomial slack
        # pooled over everything (the NIS is white, so the pooled band is exact for it)
        pooled_lo, pooled_hi = chi2.ppf([0.001, 0.999], M * N * dim) / (M * N)
        if stat is res.nis:
            assert pooled_lo < stat.mean() < pooled_hi


# --- dual vs joint, static, known parameters ----------------------------------------------------


@pytest.fixture(scope="module")
def f4_sim():
    return simulate(SC, FaultCase("F4", 100.0), runs=3)


def test_dual_equals_plain_ekf_when_the_parameters_are_known(f4_sim):
    """P^w = 0, Q_w = 0: dual, static and joint all reduce to the state EKF."""
    outs = []
    for mode in ("dual", "static", "joint"):
        cfg = E3.Config(mode=mode, sigma0_K=1e-300, tau_K=1e300)
        outs.append(E3(SC, cfg).run(f4_sim.measurements).values)
    np.testing.assert_allclose(outs[1], outs[0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(outs[2], outs[0], rtol=0, atol=1e-12)


def test_dual_recurrent_agrees_with_joint_ekf(f4_sim):
    """Tolerances fixed in advance: the factorised covariance P_xx ≈ P + ΨP^wΨᵀ is approximate
    (estimation-and-semantics.md §A.5), so ask for window means of K3 within 5 % of the F4 effect
    and innovations within 2 % of the LVDT σ (rms of the difference) — far below any detection
    threshold (Tx3 ≈ 0.06 V)."""
    d = E3(SC, E3.Config.fast()).run(f4_sim.measurements)
    j = E3(SC, E3.Config(mode="joint", tau_K=10.0, tau_beta=1.0)).run(f4_sim.measurements)
    w = slice(8000, 12000)
    kd, kj = d["K3"][:, w].mean(), j["K3"][:, w].mean()
    assert abs(kd - kj) < 0.05 * 100.0, (kd, kj)
    rms = np.sqrt(np.mean((d["Rx3"] - j["Rx3"]) ** 2))
    assert rms < 0.02 * SC.sensors.sigma_x_m, rms


def test_static_sensitivity_also_tracks_f4(f4_sim):
    """The static (one-step) parameter Jacobian still moves K3 the right way (≥ half of the
    recurrent response; the one-step sensitivity sees less of the x-proportional signature)."""
    w = slice(8000, 12000)
    rec = E3(SC, E3.Config.fast()).run(f4_sim.measurements)["K3"][:, w].mean()
    sta = E3(SC, E3.Config(mode="static", tau_K=10.0)).run(f4_sim.measurements)["K3"][:, w].mean()
    assert rec < -50 and sta < 0.5 * rec, (rec, sta)


# --- determinism and validation -----------------------------------------------------------------


def test_batching_and_threads_do_not_change_a_bit(f4_sim):
    est = E3(SC)
    batched = est.filter(f4_sim.measurements, threads=2)
    single = [est.filter(f4_sim.measurements.run(r), threads=1) for r in range(3)]
    for r in range(3):
        assert np.array_equal(batched.innov[r], single[r].innov[0])
        assert np.array_equal(batched.theta[r], single[r].theta[0])


@pytest.mark.parametrize("mode", ["dual", "static", "joint"])
@pytest.mark.parametrize("cls", [E1, E2])
def test_a_resumed_filter_gives_the_bits_of_an_uninterrupted_one(f4_sim, cls, mode):
    """Filter 0..K−1 and save the state, resume at K: every output equals one run over 0..N−1.

    E1 has a noise-free interpolated input, E2 a noisy held one (Γ columns in Q); K = 6001 is not
    a multiple of ``qd_every`` = 10, so the resumed step reuses the saved van Loan Q_d, and the F4
    data depart from NF at 6 s (the prefix the bank shares across fault cases).
    """
    est = cls(SC, cls.Config(mode=mode))
    y, u, dec = est._inputs(f4_sim.measurements)
    truth = np.moveaxis(f4_sim.states.values[:, : est.n_states, ::dec], 1, 2)
    kw = dict(est._arrays(f4_sim.measurements.dt * dec), store_x=True)
    full = engine.run_filter(**kw, y=y, u=u, truth_x=truth)
    K = 6001
    pre = engine.run_filter(**kw, y=y[:, :K], u=u[:, :K], truth_x=truth[:, :K], save_state=True)
    res = engine.run_filter(**kw, y=y, u=u, truth_x=truth, resume=pre)
    for field in ("innov", "nis", "theta", "sigma_theta", "x", "x_sigma", "nees", "nees_par"):
        a, b = getattr(full, field), getattr(res, field)
        assert a.shape == b.shape and a.tobytes() == b.tobytes(), field
    with pytest.raises(ConfigError, match="resume needs a saved state"):
        engine.run_filter(**kw, y=y, u=u, resume=full)


def test_engine_rejects_bad_arrays():
    kw, _, _ = _linear_problem(N=20)
    bad = dict(kw, H=np.zeros((3, 3)))
    with pytest.raises(ConfigError, match="H must have shape"):
        engine.run_filter(**bad)
    y = kw["y"].copy()
    y[0, 3, 0] = np.nan
    with pytest.raises(ConfigError, match="y contains NaN"):
        engine.run_filter(**dict(kw, y=y))
    with pytest.raises(ConfigError, match="mode must be one of"):
        engine.run_filter(**dict(kw, mode="ukf"))
    with pytest.raises(ConfigError, match="substeps"):
        engine.run_filter(**dict(kw, substeps=0))
