"""The numba plant kernel against independent references: the equilibrium, scipy Radau, a plain
Python RK4 loop (tests/naive.py), step halving, process noise."""

from __future__ import annotations

import math
from dataclasses import replace

import naive  # tests/naive.py, on pytest's pythonpath (pyproject.toml)
import numpy as np
import pytest
from plant_helpers import DEFAULT, QUIET, short
from scipy.integrate import solve_ivp

from ehafdi.plant import equilibrium, reference_draws, simulate
from ehafdi.scenario import Scenario
from ehafdi.scenario.spec import ReferenceSpec

# ---- equilibrium --------------------------------------------------------------------------


def test_equilibrium_is_a_fixed_point_of_the_equations():
    eq = equilibrium(DEFAULT)
    d = naive.plant_rhs(list(eq.vector()), DEFAULT.reference.x0, DEFAULT.plant)
    # every derivative is zero up to rounding of terms of size ~1e5 (ω_v² d_a): 1e-9 relative
    scale = [1.0, 981.0 / 400 * 1273 * 2, 4 * 7000 / 600 * 64, 1.0, 628.3**2 * 0.2, 6.0]
    for di, s in zip(d, scale, strict=True):
        assert abs(di) <= 1e-9 * s
    # the note's derived values (eha-model.md §2): P_m0 = 63.67, d_a0 = 0.161, x_n0 = -4.784
    assert eq.P_m == pytest.approx(63.67, abs=0.01)
    assert eq.d_a == pytest.approx(0.161, abs=0.001)
    assert eq.x_n == pytest.approx(-4.784, abs=0.001)


def test_constant_reference_keeps_the_state_put():
    sc = replace(
        short(2.0), reference=ReferenceSpec(variance=0.0), sensors=QUIET
    )  # u = mean = 2 = x0
    sim = simulate(sc)
    eq = equilibrium(sc)
    st = sim.states
    # 2e5 RK4 steps of rounding on states of O(1..100): drift bound 1e-9 (cm, ksc, mA, V)
    for name, value in (
        ("x", eq.x),
        ("v", 0.0),
        ("P_m", eq.P_m),
        ("d_a", eq.d_a),
        ("x_n", eq.x_n),
        ("i_c", eq.i_c),
    ):
        assert np.max(np.abs(st[name] - value)) < 1e-9 * max(1.0, abs(value)), name


# ---- accuracy -----------------------------------------------------------------------------


def _radau_reference(sc: Scenario, draws: np.ndarray, t_out: np.ndarray) -> np.ndarray:
    """Radau (rtol 1e-10) on the naive equations, restarted at every reference hold boundary
    (the held input is discontinuous there); x_c is the exact filter solution inside."""
    ref = sc.reference
    pp = sc.plant
    y = list(equilibrium(sc).vector())
    out = np.empty((len(t_out), 6))
    n_hold = round(sc.timing.t_end / ref.hold)
    tau = 1.0 / (2.0 * math.pi * ref.cutoff_hz)
    for k in range(n_hold):
        t0, t1 = k * ref.hold, (k + 1) * ref.hold
        sel = (t_out >= t0 - 1e-12) & (t_out < t1 - 1e-12)
        z0 = naive.reference_loop(draws, t0, ref.hold, ref.cutoff_hz, ref.x0)

        def f(t, yy, u=draws[k], z0=z0, t0=t0):
            xc = u + (z0 - u) * math.exp(-(t - t0) / tau)  # the filter's closed form in a hold
            return naive.plant_rhs(list(yy), xc, pp)

        te = np.append(np.clip(t_out[sel], t0, t1), t1)  # also the end, to restart from
        # the reference: Radau, rtol 1e-10 (scipy's default atol 1e-6 on states of O(1..100))
        sol = solve_ivp(f, (t0, t1), y, method="Radau", rtol=1e-10, t_eval=te)
        assert sol.success
        out[sel] = sol.y[:, :-1].T
        y = list(sol.y[:, -1])
    return out


def test_rk4_10us_agrees_with_scipy_radau_over_2s():
    sc = replace(short(2.0), sensors=QUIET)
    sim = simulate(sc, runs=[0])
    draws = reference_draws(sc, 0, 21)
    t = sim.states.time[::10]  # every 10 ms keeps the reference solve cheap
    ref = _radau_reference(sc, draws, t)
    x = sim.states["x"][0, ::10]
    P = sim.states["P_m"][0, ::10]
    # the acceptance bounds
    assert np.max(np.abs(x - ref[:, 0])) < 1e-4
    assert np.max(np.abs(P - ref[:, 2])) < 0.05


def test_kernel_matches_a_python_rk4_loop_step_for_step():
    sc = replace(short(0.02), sensors=QUIET)
    sim = simulate(sc, runs=[3])
    ref = sc.reference
    draws = reference_draws(sc, 3, 1)
    h = sc.timing.dt
    y = list(equilibrium(sc).vector())

    def xc(t):
        return naive.reference_loop(draws, t, ref.hold, ref.cutoff_hz, ref.x0)

    for k in range(19):
        for i in range(100):
            y = naive.rk4_step(y, (k * 100 + i) * h, h, xc, sc.plant)
        got = sim.states.values[0, :6, k + 1]
        # same operations in a different order: rounding only, 1e-10 relative over 2000 steps
        np.testing.assert_allclose(got, y, rtol=1e-10, atol=1e-10)
        assert sim.measurements["x_c"][0, k + 1] == pytest.approx(xc((k + 1) * 1e-3), abs=1e-13)


def test_halving_the_step_converges():
    base = replace(short(2.0), sensors=QUIET)
    a = simulate(base).states
    b = simulate(replace(base, timing=replace(base.timing, dt=5e-6))).states
    # RK4 error at 10 µs is ~1e-5 ksc (eha-model.md §5.3 scales 3.7e-4 at 100 µs as h^2..h^4)
    assert np.max(np.abs(a["P_m"] - b["P_m"])) < 1e-3
    assert np.max(np.abs(a["x"] - b["x"])) < 1e-6
    # Euler is first order: its error against RK4 halves with the step (ratio 2 within ±25 %)
    e10 = simulate(replace(base, timing=replace(base.timing, integrator="euler"))).states
    e5 = simulate(replace(base, timing=replace(base.timing, integrator="euler", dt=5e-6))).states
    r = np.max(np.abs(e10["P_m"] - b["P_m"])) / np.max(np.abs(e5["P_m"] - b["P_m"]))
    assert 1.5 < r < 2.5
