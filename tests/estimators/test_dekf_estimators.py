"""E1-E3 on the plant: residual names and signs, fault responses, NIS/NEES consistency, presets."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from ehafdi.errors import ConfigError
from ehafdi.estimators.dekf import E1, E2, E3, register
from ehafdi.plant import simulate
from ehafdi.scenario import NF, FaultCase, Scenario

SC = Scenario()
STEADY = slice(8000, 12000)  # t ∈ [8, 12) s at 1 kHz: the steady window
RUNS = 4


@pytest.fixture(scope="module")
def sims():
    cases = {
        "NF": NF,
        "F1": FaultCase("F1", 0.11),
        "F2": FaultCase("F2", 5.0),
        "F3": FaultCase("F3", 1.0),
        "F4": FaultCase("F4", 100.0),
        "F5": FaultCase("F5", -2000.0),
    }
    return {k: simulate(SC, c, runs=RUNS) for k, c in cases.items()}


def _mean(res, name):
    """Steady-window mean over runs."""
    return float(res[name][:, STEADY].mean())


_cache: dict = {}


def _run(cls, preset, sims, case):
    key = (cls.name, preset, case)
    if key not in _cache:
        _cache[key] = cls(SC, cls.Config.preset(preset)).run(sims[case].measurements)
    return _cache[key]


def test_register_adds_the_three_estimators():
    got = []

    class Reg:
        def add(self, cls):
            got.append(cls)

    register(Reg())
    assert [c.name for c in got] == ["E1", "E2", "E3"]
    assert E1.residuals == ("Rx1", "Rp1", "K1", "B1")
    assert E2.consumes == ("i_cm", "x_m", "P_mm") and E3.consumes == ("P_mm", "x_m")


def test_output_shape_names_and_time_base(sims):
    m = sims["NF"].measurements
    for cls in (E1, E2, E3):
        r = _run(cls, "default", sims, "NF")
        assert r.names == cls.residuals
        assert r.values.shape == (RUNS, len(cls.residuals), m.n_samples)
        assert r.dt == m.dt and np.all(np.isfinite(r.values))
    # decimation to 500 Hz keeps every second sample's time base
    r = E3(SC, E3.Config(rate=500.0)).run(m)
    assert r.dt == pytest.approx(2e-3) and r.n_samples == m.n_samples // 2
    with pytest.raises(ConfigError, match="must divide the measurement rate"):
        E3(SC, E3.Config(rate=300.0)).run(m)


@pytest.mark.parametrize("cls", [E1, E2, E3])
def test_fast_preset_tracks_f4_to_minus_100(cls, sims):
    k = cls.residuals[2 if cls is not E3 else 1]
    got = _mean(_run(cls, "fast", sims, "F4"), k) - _mean(_run(cls, "fast", sims, "NF"), k)
    assert got == pytest.approx(-100.0, rel=0.25)  # the issue's ±25 %


@pytest.mark.parametrize("cls", [E1, E2, E3])
def test_default_tuning_moves_k_by_at_least_a_third(cls, sims):
    k = cls.residuals[2 if cls is not E3 else 1]
    got = _mean(_run(cls, "default", sims, "F4"), k) - _mean(_run(cls, "default", sims, "NF"), k)
    assert got <= -100.0 / 3, got


@pytest.mark.parametrize("cls", [E1, E2])
def test_fast_preset_tracks_f5_and_nf_b_stays_small(cls, sims):
    b = cls.residuals[3]
    assert _mean(_run(cls, "fast", sims, "F5"), b) >= 1000.0
    for preset in ("default", "fast"):
        assert abs(_mean(_run(cls, preset, sims, "NF"), b)) < 200.0


@pytest.mark.parametrize("preset", ["default", "fast"])
def test_beta_estimate_stays_positive_under_every_fault(preset, sims):
    for case in sims:
        for cls in (E1, E2):
            B = _run(cls, preset, sims, case)[cls.residuals[3]]
            assert np.all(SC.plant.beta - B > 0), (cls.name, case)  # β̂ = β_nom − B


def test_f3_moves_only_estimator_2(sims):
    for cls in (E1, E3):
        nf, f3 = _run(cls, "default", sims, "NF"), _run(cls, "default", sims, "F3")
        assert np.array_equal(nf.values, f3.values)  # bit-identical: they never read i_cm
    nf, f3 = _run(E2, "default", sims, "NF"), _run(E2, "default", sims, "F3")
    # the +1 mA phantom current (≈ 83 cm³/s of flow) must show in every E2 residual during the
    # ramp or the steady window; sizes relative to the NF per-sample σ
    ramp = slice(6000, 8000)
    for name in E2.residuals:
        d = f3[name] - nf[name]
        sd = nf[name][:, 1000:].std()
        assert max(abs(d[:, ramp].mean()), abs(d[:, STEADY].mean())) > 0.3 * sd, name


def _touched(case):
    """The measurement channels a case changes."""
    return {"F1": ["x_m"], "F2": ["P_mm"], "F3": ["i_cm"]}.get(case, ["x_m", "P_mm", "i_cm"])


@pytest.mark.parametrize("cls", [E1, E2, E3])
def test_run_many_shares_the_pre_onset_prefix_and_keeps_every_bit(cls, sims, monkeypatch):
    """All six cases at once: one filter run up to the first sample where any case departs from
    NF (the fault onset, 6 s), then each case resumed; each result equals ``run`` bit for bit."""
    from ehafdi.estimators.dekf import engine

    order = list(sims)
    est = cls(SC)
    want = [_run(cls, "default", sims, c) for c in order]
    lengths = []
    real = engine.run_filter

    def spy(**kw):
        lengths.append((kw["y"].shape[1], kw.get("resume") is not None))
        return real(**kw)

    monkeypatch.setattr(engine, "run_filter", spy)
    got = est.run_many([sims[c].measurements for c in order])
    for c, w, g in zip(order, want, got, strict=True):
        assert w.values.tobytes() == g.values.tobytes(), c
    # the shared prefix ends where the first case's consumed signals first differ from NF's in
    # any bit: at the onset (6 s, sample 6000: t_k = 600000·1e-5 rounds just past 6 s, so a tiny
    # F3 ramp shows in i_cm) or the sample after it
    nf = sims["NF"].measurements.select(cls.consumes).values.view(np.uint64)
    first = min(
        int(np.flatnonzero(np.any(sims[c].measurements.select(cls.consumes).values.view(np.uint64)
                                  != nf, axis=(0, 1)))[0])
        for c in order[1:]
        if set(cls.consumes) & set(_touched(c))
    )  # fmt: skip
    assert first in (6000, 6001)
    assert lengths[0] == (first, False)
    assert all(n == 12000 and resumed for n, resumed in lengths[1:])


def test_signs_of_the_f4_signature(sims):
    """F4 raises the seal load: the pressure innovations go up, K goes negative, Rx3 < 0 (x > 0)."""
    r1, r3 = _run(E1, "default", sims, "F4"), _run(E3, "default", sims, "F4")
    assert _mean(r1, "Rp1") > 1.0 and _mean(r3, "Rx3") < -0.02


def test_presets_and_config_errors():
    assert E1.Config.fast().tau_K < E1.Config().tau_K
    assert E1.Config.preset("default") == E1.Config()
    with pytest.raises(ConfigError, match="unknown estimator preset 'slow'"):
        E1.Config.preset("slow")
    with pytest.raises(ConfigError, match="mode must be"):
        E2.Config(mode="ukf")
    with pytest.raises(ConfigError, match="tau_K must be > 0"):
        E3.Config(tau_K=0.0)
    with pytest.raises(ConfigError, match="q_c and p0 need 2 entries"):
        E3(SC, E3.Config(q_c=(1.0, 2.0, 3.0)))


# --- consistency --------------------------------------------------------------------------------


def _k_eff(stat):
    """Effective number of independent samples per run: K / (1 + 2 Σ ρ_j), ρ summed to its first
    non-positive value (the NEES is strongly autocorrelated, the NIS is not)."""
    z = stat - stat.mean(axis=1, keepdims=True)
    var = np.mean(z * z)
    tau = 1.0
    for j in range(1, stat.shape[1] // 4):
        rho = np.mean(z[:, :-j] * z[:, j:]) / var
        if rho <= 0:
            break
        tau += 2 * rho
    return stat.shape[1] / tau


def consistency(runs):
    """NIS/NEES checks on the default scenario, no fault, t ∈ [1, 12) s (after the start-up)."""
    sim = simulate(SC, NF, runs=runs)
    w = slice(1000, 12000)
    report = {}
    for cls in (E1, E2, E3):
        res = cls(SC).filter(sim.measurements, sim.states)
        n, m, p = cls.n_states, len(cls.meas_signals), cls.n_params
        nis, nees = res.nis[:, w], res.nees[:, w]
        K = nis.shape[1]
        row = {}
        # NIS: white, so a run's time average of K steps has K·ε̄ ~ χ²(K·m)
        lo, hi = chi2.ppf([0.025, 0.975], K * m) / K
        row["nis_runs_in"] = np.mean((nis.mean(1) > lo) & (nis.mean(1) < hi))
        lo, hi = chi2.ppf([0.025, 0.975], runs * m) / runs
        row["nis_share"] = np.mean((nis.mean(0) > lo) & (nis.mean(0) < hi))
        # NEES: ensemble band per step; per-run averages with the autocorrelation-corrected K_eff
        lo, hi = chi2.ppf([0.025, 0.975], runs * n) / runs
        row["nees_share"] = np.mean((nees.mean(0) > lo) & (nees.mean(0) < hi))
        ke = _k_eff(nees)
        lo, hi = chi2.ppf([0.025, 0.975], ke * n) / ke
        row["nees_runs_in"] = np.mean((nees.mean(1) > lo) & (nees.mean(1) < hi))
        row["nees_mean"] = nees.mean()
        row["nees_par_mean"] = np.nanmean(res.nees_par[:, w]) / p
        report[cls.name] = row
    return report


def _check(report, min_share):
    for name, row in report.items():
        # NIS: ≥ 80 % of per-run averages and ≥ 90 % of steps inside their 95 % bands
        assert row["nis_runs_in"] >= 0.8 and row["nis_share"] >= 0.9, (name, row)
        # NEES: per-run averages inside the K_eff band for ≥ 80 % of runs, and ≥ 85 % of steps
        # inside the ensemble band (E2, E3). Deliberate exception E1 (measured, docs/estimators.md):
        # its NEES is mean-consistent but bursty (smoothed vs hard dead zone, unmeasured loop
        # states x_n, d_a), so ask what that implies: a pooled mean within ±25 % of n, half of
        # the runs and min_share of the steps inside their bands.
        if name == "E1":
            assert 0.75 * 6 < row["nees_mean"] < 1.25 * 6, row
            assert row["nees_runs_in"] >= 0.5 and row["nees_share"] >= min_share, row
        else:
            assert row["nees_runs_in"] >= 0.8 and row["nees_share"] >= 0.85, (name, row)
        # parameters: a random walk on a constant parameter (forgetting) keeps P^w above the
        # error, so the parameter NEES per parameter is below 1 but not degenerate
        assert 0.2 < row["nees_par_mean"] < 1.0, (name, row)


def test_consistency_reduced():
    _check(consistency(10), min_share=0.4)


@pytest.mark.slow
def test_consistency_50_runs():
    _check(consistency(50), min_share=0.4)


def test_importing_and_building_estimators_does_not_load_numba():
    """`ehafdi --help` and `ehafdi estimators` stay fast: numba loads only when a filter runs."""
    import subprocess
    import sys

    code = (
        "import sys; import ehafdi.estimators.dekf as d; from ehafdi.scenario import Scenario; "
        "[c(Scenario()) for c in (d.E1, d.E2, d.E3)]; print('numba' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_the_beta_residual_is_libm_expm1_on_every_cpu():
    """B = β_nom·(−expm1(θ)) by the C library's expm1, element for element (Python's math.expm1
    is that libm): numpy's SIMD expm1 (SVML on AVX-512) differs in the last bit between CPUs."""
    import math

    from ehafdi.estimators.dekf._filter import neg_expm1_scaled

    rng = np.random.default_rng(7)
    theta = rng.normal(0.0, 0.3, size=(5, 997))
    theta[0, :4] = (0.0, -0.0, 1e-300, -1e-12)
    out = np.empty_like(theta)
    neg_expm1_scaled(theta, 12.5, out)
    want = np.array([[12.5 * -math.expm1(t) for t in row] for row in theta])
    assert np.array_equal(out.view(np.uint64), want.view(np.uint64))
