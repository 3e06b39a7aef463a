"""Slow Monte Carlo checks over 100 runs per case (``pytest -m slow``)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from ehafdi.plant import simulate
from ehafdi.scenario import FAULTS, FaultCase, Scenario

pytestmark = pytest.mark.slow

SC = Scenario()


@pytest.fixture(scope="module")
def nominal():
    return simulate(SC, runs=100)


def test_f4_shift_is_proportional_to_magnitude_and_position(nominal):
    w = nominal.states.window(8.0, 12.0)
    x_mean = nominal.states["x"][:, w].mean()
    for mag in FAULTS["F4"].magnitudes:
        f4 = simulate(SC, FaultCase("F4", mag), runs=100)
        dp = (f4.states["P_m"][:, w] - nominal.states["P_m"][:, w]).mean()
        # steady seal force: ΔP = 5730·ΔK_SD·x̄/(l_T²·a); x is held by the integrator, and the
        # dynamic part averages out over 100 runs × 4 s: 2 % of the shift
        expect = 5730.0 * mag * x_mean / (60.0**2 * 40.0)
        assert dp == pytest.approx(expect, rel=0.02)


def test_f5_transient_effect_grows_with_magnitude(nominal):
    w = nominal.states.window(8.0, 12.0)
    rms = []
    for mag in FAULTS["F5"].magnitudes:
        f5 = simulate(SC, FaultCase("F5", mag), runs=100)
        d = f5.states["P_m"][:, w] - nominal.states["P_m"][:, w]
        rms.append(float(np.sqrt(np.mean(d**2))))
        # β does not enter the steady state: the mean shift is a small fraction of the rms
        assert abs(d.mean()) < 0.05 * rms[-1]
    assert all(a < b for a, b in itertools.pairwise(rms))
