"""F1-F5 in the plant and on the channels, ranges of 20 default runs, the saturation and dead-zone
counters, argument errors."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from plant_helpers import DEFAULT, QUIET, bits, short

from ehafdi.errors import ConfigError
from ehafdi.plant import simulate
from ehafdi.scenario import FaultCase
from ehafdi.scenario.spec import ReferenceSpec

# ---- faults -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("code", "mag", "channel"),
    [
        ("F1", 0.11, "x_m"),
        ("F2", 5.0, "P_mm"),
        ("F3", 1.0, "i_cm"),
    ],
)
def test_sensor_biases_leave_the_plant_bit_identical(code, mag, channel):
    sc = short(9.0)
    nf = simulate(sc, runs=2)
    f = simulate(sc, FaultCase(code, mag), runs=2)
    assert np.array_equal(bits(f.states.values), bits(nf.states.values))
    t = nf.measurements.time
    for name in nf.measurements.names:
        d = f.measurements[name] - nf.measurements[name]
        if name != channel:
            assert np.array_equal(bits(f.measurements[name]), bits(nf.measurements[name]))
            continue
        expect = mag * np.clip((t - 6.0) / 2.0, 0.0, 1.0)
        # one rounding of a sum of O(100) values: 1e-12 absolute
        np.testing.assert_allclose(d, np.broadcast_to(expect, d.shape), atol=1e-12)
        assert np.all(d[:, t >= 8.0] == pytest.approx(mag, abs=1e-12))


@pytest.fixture(scope="module")
def nominal20():
    return simulate(DEFAULT, runs=20)


def test_f4_raises_steady_pressure_by_about_8_ksc(nominal20):
    f4 = simulate(DEFAULT, FaultCase("F4", 100.0), runs=20)
    w = nominal20.states.window(8.0, 12.0)
    dp = (f4.states["P_m"][:, w] - nominal20.states["P_m"][:, w]).mean()
    # ΔK_SD·5730/l_T²·x̄/a = 7.96 ksc at x̄ = 2 (eha-model.md §5.4); the issue's ±10 %
    assert dp == pytest.approx(8.0, rel=0.10)
    # same reference (common random numbers)
    assert np.array_equal(f4.measurements["x_c"], nominal20.measurements["x_c"])


def test_f5_leaves_the_steady_state_and_changes_pressure_transients():
    const = replace(short(10.0), reference=ReferenceSpec(variance=0.0), sensors=QUIET)
    nf = simulate(const).states
    f5 = simulate(const, FaultCase("F5", -2000.0)).states
    # β does not enter the equilibrium: with a constant reference the state does not move
    assert np.max(np.abs(f5["P_m"] - nf["P_m"])) < 1e-9 * 64
    noisy = replace(short(10.0), sensors=QUIET)
    nf = simulate(noisy, runs=4).states
    f5 = simulate(noisy, FaultCase("F5", -2000.0), runs=4).states
    w = nf.window(8.0, 10.0)
    d = f5["P_m"][:, w] - nf["P_m"][:, w]
    rms = np.sqrt(np.mean(d**2))
    # eha-model.md §5.4: ΔP rms 0.51 ksc, peaks ~3 ksc at velocity reversals; mean shift 0
    assert rms > 0.2
    assert abs(d.mean()) < 0.1 * rms
    before = nf.window(0.0, 6.0)
    assert np.array_equal(f5["P_m"][:, before], nf["P_m"][:, before])


def test_twenty_default_runs_stay_in_the_sensor_ranges(nominal20):
    m, s = nominal20.measurements, nominal20.states
    assert 0.0 <= m["x_m"].min() and m["x_m"].max() <= 5.0
    assert 0.0 <= s["P_m"].min() and s["P_m"].max() <= 208.0
    assert np.max(np.abs(s["i_c"])) <= 10.0


def test_dead_zone_and_saturation_counters(nominal20):
    dz = nominal20.scenario.plant.dead_zone
    # the kernel counts every plant step; the 1 kHz samples estimate the same fraction:
    # agreement within 1 % of the run (sampling error of a 12000-sample fraction is ~0.3 %)
    frac_steps = nominal20.time_in_dead_zone / 12.0
    frac_samples = np.mean(np.abs(nominal20.states["d_a"]) <= dz, axis=1)
    np.testing.assert_allclose(frac_steps, frac_samples, atol=0.01)
    assert np.all(nominal20.time_current_saturated == 0.0)
    low = replace(short(2.0), plant=replace(DEFAULT.plant, i_max=0.5))
    sim = simulate(low, runs=2)
    assert np.all(sim.time_current_saturated > 0.0)
    assert np.max(np.abs(sim.states["i_c"])) <= 0.5


def test_bad_arguments_are_config_errors():
    with pytest.raises(ConfigError, match="runs"):
        simulate(DEFAULT, runs=0)
    with pytest.raises(ConfigError, match="non-negative"):
        simulate(DEFAULT, runs=[-1])
    with pytest.raises(ConfigError, match="K_SD"):
        simulate(DEFAULT, FaultCase("F4", -900.0))
    with pytest.raises(ConfigError, match="Scenario"):
        simulate("paper")  # type: ignore[arg-type]
