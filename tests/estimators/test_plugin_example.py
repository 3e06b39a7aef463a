"""The example third-party plugin ``plugins/ehafdi-observer``: found through its entry point (or
as a directory plugin), a correct fixed-gain Kalman observer, and its residual Rx3o produced
next to the built-ins with the fault responses its linear model predicts."""

from __future__ import annotations

import ast
import dataclasses
import sys
from importlib import metadata
from pathlib import Path

import numpy as np
import pytest
import scipy.signal
from scipy import stats

from ehafdi.errors import ConfigError
from ehafdi.estimators import load_registry
from ehafdi.scenario import NF, FaultCase, Scenario

PLUGIN = Path(__file__).resolve().parents[2] / "plugins" / "ehafdi-observer"
SRC = PLUGIN / "src"

try:
    import ehafdi_observer
except ImportError:  # not pip-installed: import it from the source tree (tests only)
    sys.path.insert(0, str(SRC))
    import ehafdi_observer

from ehafdi_observer.observer import innovations, observer_design  # noqa: E402

SC = Scenario()


def _installed() -> bool:
    try:
        metadata.distribution("ehafdi-observer")
    except metadata.PackageNotFoundError:
        return False
    return True


@pytest.mark.skipif(not _installed(), reason="pip install -e plugins/ehafdi-observer (CI does)")
def test_listed_next_to_the_builtins_through_its_entry_point():
    reg = load_registry(env=False)
    assert reg.errors == []
    info = reg.info("O3")
    assert (info.plugin, info.origin) == ("observer", "ehafdi-observer 0.1.0")
    assert reg.owner_of("Rx3o") == "O3"
    assert {"E1", "E2", "E3", "O3"} <= set(reg.names())


def test_loads_as_a_directory_plugin_too():
    reg = load_registry([SRC], entry_points=False, env=False)
    assert reg.errors == [] and reg.names() == ["O3"]
    assert reg.info("O3").origin == str(SRC / "ehafdi_observer" / "__init__.py")
    assert reg.get("O3").residuals == ("Rx3o",)


def test_uses_only_the_public_contract():
    allowed = {"ehafdi.errors", "ehafdi.estimators", "ehafdi.scenario", "ehafdi.signals"}
    for f in (SRC / "ehafdi_observer").glob("*.py"):
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                if node.module.split(".")[0] == "ehafdi":
                    assert node.module in allowed, f"{f.name} imports {node.module}"
            elif isinstance(node, ast.Import):
                assert all(a.name.split(".")[0] != "ehafdi" for a in node.names), f.name


def test_discretisation_is_scipy_zoh():
    d = observer_design(SC, ehafdi_observer.ObserverConfig(), 1000.0)
    p = SC.plant
    c1, c2, c3 = 981 * 5730 * p.K_SD / (p.m * p.l_T**2), 981 * p.b_eq / p.m, 981 * p.a / p.m
    A, B, *_ = scipy.signal.cont2discrete(
        (np.array([[0, 1], [-c1, -c2]]), np.array([[0], [c3]]), np.eye(2), np.zeros((2, 1))),
        1e-3,
        method="zoh",
    )
    # both are expm-based; 1e-12 relative is rounding
    np.testing.assert_allclose(d.A, A, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(d.B, B[:, 0], rtol=1e-12)
    np.testing.assert_allclose(d.Q, SC.sensors.sigma_P_mm**2 * np.outer(B, B), rtol=1e-12)


def test_gain_is_the_limit_of_the_riccati_recursion():
    d = observer_design(SC, ehafdi_observer.ObserverConfig(q_accel=50.0), 1000.0)
    # the time-varying Kalman filter, iterated from a large prior, converges to the fixed gain
    P = np.eye(2) * 10.0
    for _ in range(20000):
        S = d.C @ P @ d.C + d.R
        K = P @ d.C / S
        P = d.A @ (P - np.outer(K, d.C @ P)) @ d.A.T + d.Q
    np.testing.assert_allclose(P, d.P, rtol=1e-8)  # 20000 steps at |λ| ≈ 0.94: converged
    np.testing.assert_allclose(d.L, d.A @ P @ d.C / (d.C @ P @ d.C + d.R), rtol=1e-8)
    assert np.all(np.abs(np.linalg.eigvals(d.A - np.outer(d.L, d.C))) < 1)


def naive_innovations(d, y, u):
    """The observer as a plain loop: x̂⁻[k+1] = A x̂⁻[k] + B u[k] + L (y[k] − C x̂⁻[k])."""
    out = np.empty_like(y)
    for r in range(y.shape[0]):
        x = np.array([y[r, 0] / d.C[0], 0.0])
        for k in range(y.shape[1]):
            e = y[r, k] - d.C @ x
            out[r, k] = e
            x = d.A @ x + d.B * u[r, k] + d.L * e
    return out


def test_vectorised_innovations_equal_the_plain_loop():
    d = observer_design(SC, ehafdi_observer.ObserverConfig(), 1000.0)
    rng = np.random.default_rng(7)
    y = 2.0 + 0.3 * np.cumsum(rng.normal(size=(3, 3000)), axis=1) / 50
    u = 63.0 + 2.0 * rng.normal(size=(3, 3000))
    # 1e-9 V = 2e-8 σ: transfer-function vs state-space rounding through a stable 2nd-order filter
    np.testing.assert_allclose(innovations(d, y, u), naive_innovations(d, y, u), atol=1e-9)


@pytest.fixture(scope="module")
def sims():
    """2 runs of the 12 s scenario under NF and faults (sensor faults leave the plant as NF)."""
    from ehafdi.plant import simulate

    cases = [NF, FaultCase("F1", 0.09), FaultCase("F2", 5.0), FaultCase("F4", 100.0)]
    cases += [FaultCase("F5", -2000.0), FaultCase("F3", 1.0)]
    return {c.label: simulate(SC, c, 2) for c in cases}


def test_innovations_are_consistent_on_nominal_data(sims):
    est = ehafdi_observer.FixedGainObserver(SC)
    r = est.run(sims["NF"].measurements)["Rx3o"][:, 500:]  # skip 0.5 s of start-up
    nis = r**2 / est.design.S
    n = nis.shape[1]
    # Time-averaged NIS per run: χ²(n)/n under a consistent filter; 99 % two-sided band.
    lo, hi = stats.chi2.ppf([0.005, 0.995], n) / n
    for run_mean in nis.mean(axis=1):
        assert lo < run_mean < hi, (lo, run_mean, hi)


def _shift(sims, label, est):
    f = est.run(sims[label].measurements)["Rx3o"][:, 8000:]
    n = est.run(sims["NF"].measurements)["Rx3o"][:, 8000:]
    return float(np.mean(f - n))


def test_sensor_bias_shifts_match_the_observer_dc_gain(sims):
    est = ehafdi_observer.FixedGainObserver(SC)
    d = est.design
    M = np.linalg.inv(np.eye(2) - d.A + np.outer(d.L, d.C))  # steady state of the observer
    # F1 adds a constant to y and F2 to u while the plant stays as under NF (common noise), so
    # the steady innovation shift is the observer's DC gain times the bias. 2 %: what is left of
    # the ramp transient (settling ~0.05 s) averaged over the 4 s window.
    assert _shift(sims, "F1=+0.09", est) == pytest.approx(0.09 * (1 - d.C @ M @ d.L), rel=0.02)
    assert _shift(sims, "F2=+5", est) == pytest.approx(-5.0 * (d.C @ M @ d.B), rel=0.02)


def test_parameter_faults_move_rx3o_as_the_model_predicts(sims):
    est = ehafdi_observer.FixedGainObserver(SC)
    sigma = float(np.std(est.run(sims["NF"].measurements)["Rx3o"][:, 8000:]))
    # F4: a stiffer seal needs more pressure for the same position, so the nominal model predicts
    # too large an x from the measured P_mm: measured − predicted goes negative, by > 2 σ.
    assert _shift(sims, "F4=+100", est) < -2 * sigma
    # F5: β does not enter the x–P_mm relation this model uses: no shift beyond 1 % of σ.
    assert abs(_shift(sims, "F5=-2000", est)) < 0.01 * sigma
    # F3: a current-sensor bias touches neither the plant nor x_m, P_mm: bit-identical.
    f3 = est.run(sims["F3=+1"].measurements).values
    np.testing.assert_array_equal(f3, est.run(sims["NF"].measurements).values)


def test_residuals_are_produced_next_to_the_builtins():
    from ehafdi.session import Session

    reg = load_registry(env=False)
    if "O3" not in reg:
        reg = load_registry([SRC], env=False)
    t = dataclasses.replace(SC.timing, t_end=3.0, steady_start=2.0)
    sc = dataclasses.replace(SC, timing=t, faults=dataclasses.replace(SC.faults, onset=1, full=2))
    study = Session(sc, registry=reg, jobs=1).residuals("F1=0.09", estimators=["E3", "O3"])
    assert study.fault.names == ("Rx3", "K3", "Rx3o")
    assert study.origins["O3"] != study.origins["E3"]
    assert study.stat("Rx3o").estimator == "O3" and study.stat("Rx3o").shift > 0


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"q_scale": 0.0}, "q_scale"), ({"r_scale": -1.0}, "r_scale"), ({"q_accel": -1}, "q_accel")],
)
def test_bad_config(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        ehafdi_observer.FixedGainObserver(SC, ehafdi_observer.ObserverConfig(**kwargs))
