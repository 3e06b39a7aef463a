"""Model equations of E1-E3: analytic Jacobians and the discrete map's derivative vs central differences."""

from __future__ import annotations

import numpy as np
import pytest

from ehafdi.estimators.dekf import declarations, engine, models
from ehafdi.scenario import Scenario

SC = Scenario()


def _prm(eps_dz=0.02):
    return models.plant_vector(SC.plant, eps_dz=eps_dz)


def _states(model, rng, k=6):
    """Points around the equilibrium, spanning the dead zone and both flow directions."""
    prm = _prm()
    x0 = models.equilibrium(model, SC.plant, 2.0, prm)
    n = x0.shape[0]
    spread = np.array([0.3, 5.0, 15.0, 0.4, 50.0, 0.5])[:n]
    pts = [x0]
    for _ in range(k):
        pts.append(x0 + spread * rng.standard_normal(n))
    if n >= 4:  # straddle the dead-zone edge and its inside
        for d in (0.0, 0.05, 0.1, 0.101, -0.12):
            z = x0.copy()
            z[3] = d
            pts.append(z)
    return pts


def _f(model, x, u, th, prm):
    out = np.zeros(x.shape[0])
    models.model_f(model, x, u, th, prm, out)
    return out


@pytest.mark.parametrize("model", [declarations.E1, declarations.E2, declarations.E3])
def test_analytic_jacobians_match_central_differences(model):
    rng = np.random.default_rng(7)
    prm = _prm()
    n, p = declarations.MODEL_SIZES[model]
    for x in _states(model, rng):
        th = 0.05 * rng.standard_normal(p)
        u = 2.0 if model == declarations.E1 else (0.3 if model == declarations.E2 else 60.0)
        A, Fth, Fu = np.zeros((n, n)), np.zeros((n, p)), np.zeros(n)
        models.model_jac(model, x, u, th, prm, A, Fth, Fu)
        f0 = _f(model, x, u, th, prm)
        # step ∝ the variable's size; central differences are O(h²) accurate, so agreement to
        # 1e-6 of the largest entry of the row plus 1e-6 absolute is a fair bound
        for j in range(n):
            h = 1e-6 * max(1.0, abs(x[j]))
            e = np.zeros(n)
            e[j] = h
            col = (_f(model, x + e, u, th, prm) - _f(model, x - e, u, th, prm)) / (2 * h)
            np.testing.assert_allclose(A[:, j], col, rtol=1e-5, atol=1e-6 * (1 + np.abs(f0)).max())
        for j in range(p):
            h = 1e-7
            e = np.zeros(p)
            e[j] = h
            col = (_f(model, x, u, th + e, prm) - _f(model, x, u, th - e, prm)) / (2 * h)
            np.testing.assert_allclose(
                Fth[:, j], col, rtol=1e-5, atol=1e-6 * (1 + np.abs(f0)).max()
            )
        h = 1e-6 * max(1.0, abs(u))
        col = (_f(model, x, u + h, th, prm) - _f(model, x, u - h, th, prm)) / (2 * h)
        np.testing.assert_allclose(Fu, col, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize(
    ("model", "linear", "nsub"),
    [
        (declarations.E1, True, 2),
        (declarations.E2, True, 2),
        (declarations.E2, False, 1),
        (declarations.E3, False, 1),
    ],
)
def test_discrete_map_derivative_matches_central_differences(model, linear, nsub):
    """[Φ | G | Γ₀ | Γ₁] is the derivative of the RK4 map itself (the covariance uses it)."""
    rng = np.random.default_rng(3)
    prm = _prm()
    n, p = declarations.MODEL_SIZES[model]
    T = 1e-3
    u0, u1 = {
        declarations.E1: (2.0, 2.01),
        declarations.E2: (0.3, 0.25),
        declarations.E3: (60.0, 62.0),
    }[model]
    for x in _states(model, rng, k=3):
        th = 0.03 * rng.standard_normal(p)

        def step(x_, th_, a, b, x=x):
            return engine.discrete_step(model, prm, x_, a, b, th_, T, nsub, linear)[0]

        _, Z = engine.discrete_step(model, prm, x, u0, u1, th, T, nsub, linear)
        xn = step(x, th, u0, u1)
        scale = 1 + np.abs(xn)
        cols = []
        for j in range(n):
            h = 1e-6 * max(1.0, abs(x[j]))
            e = np.zeros(n)
            e[j] = h
            cols.append((step(x + e, th, u0, u1) - step(x - e, th, u0, u1)) / (2 * h))
        for j in range(p):
            e = np.zeros(p)
            e[j] = 1e-7
            cols.append((step(x, th + e, u0, u1) - step(x, th - e, u0, u1)) / 2e-7)
        h = 1e-6 * max(1.0, abs(u0))
        cols.append((step(x, th, u0 + h, u1) - step(x, th, u0 - h, u1)) / (2 * h))
        cols.append((step(x, th, u0, u1 + h) - step(x, th, u0, u1 - h)) / (2 * h))
        fd = np.stack(cols, axis=1)
        # O(h²) truncation plus rounding (ε·|x|/h ≈ 1e-10 relative): 1e-6 of each row's scale
        np.testing.assert_allclose(Z, fd, rtol=1e-5, atol=1e-6 * scale.max())
        if not linear:
            assert np.all(Z[:, -1] == 0.0)  # zero-order hold: u1 plays no part


def test_smoothed_dead_zone_shape():
    dz, eps = 0.1, 0.002
    # far outside: d ∓ dz up to the softplus tail eps·log(1 + e^{-(|d|-dz)/eps}) < 1e-12 at 30 eps
    for d in (0.2, 1.0, -0.3):
        assert models.sdz(d, dz, eps) == pytest.approx(d - np.sign(d) * dz, abs=1e-12)
    assert models.sdz(0.0, dz, eps) == 0.0  # odd function
    assert abs(models.sdz(0.05, dz, eps)) < 1e-10  # inside: e^{-25} smooth leakage
    d = np.linspace(-0.3, 0.3, 601)
    vals = np.array([models.sdz(v, dz, eps) for v in d])
    assert np.all(np.diff(vals) >= 0)  # monotone
    num = np.gradient(vals, d)
    ana = np.array([models.sdz_d(v, dz, eps) for v in d])
    np.testing.assert_allclose(ana[1:-1], num[1:-1], atol=0.05)  # grid 1e-3 vs width 2e-3


@pytest.mark.parametrize("model", [declarations.E1, declarations.E2, declarations.E3])
def test_equilibrium_is_a_steady_state(model):
    prm = _prm(0.002)
    x0 = models.equilibrium(model, SC.plant, 2.0, prm)
    n, p = declarations.MODEL_SIZES[model]
    if model == declarations.E1:
        u = 2.0  # x_c = x0
    elif model == declarations.E2:
        u = x0[3] / SC.plant.rks  # the valve at rest: i_c = d_a / (r·k_s)
    else:
        u = 5730.0 * SC.plant.K_SD / SC.plant.l_T**2 * 2.0 / SC.plant.a  # P_m holding x = 2
    f = _f(model, x0, u, np.zeros(p), prm)
    np.testing.assert_allclose(f, 0.0, atol=1e-8)
    # and it agrees with the plant's own equilibrium where the models overlap (hard vs smooth
    # dead zone: d_a differs by < 1 % of the dead-zone width)
    from ehafdi.plant import equilibrium

    eq = equilibrium(SC).vector()[:n]
    np.testing.assert_allclose(x0[:3], eq[:3], rtol=1e-9, atol=1e-12)
    if n > 3:
        assert abs(x0[3] - eq[3]) < 1e-3
