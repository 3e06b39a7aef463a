"""Same seed, same bits: batch splits, SIMD block widths, thread counts, run order; the random
streams (reference draws, sensor noise) have the stated statistics."""

from __future__ import annotations

import math
from dataclasses import replace

import naive  # tests/naive.py, on pytest's pythonpath (pyproject.toml)
import numpy as np
import pytest
from plant_helpers import DEFAULT, QUIET, bits, short
from scipy.stats import chi2

from ehafdi.plant import reference_draws, reference_signal, simulate
from ehafdi.scenario import FaultCase
from ehafdi.scenario.spec import ProcessNoise, SensorSpec

# ---- reproducibility ----------------------------------------------------------------------


def test_same_seed_same_bits_whatever_the_batch_split_or_threads():
    import numba

    # with process noise on, so all three random streams are checked
    sc = replace(short(0.5), process_noise=ProcessNoise(q=(1e-6, 1e-3, 1.0, 1e-4, 1.0, 1e-6)))
    # 37 runs in blocks of 16: two full vector blocks (two 8-lane groups each) and one of 5 runs
    # (its 3 spare lanes repeat a run); the parts below go through the scalar path (1 run,
    # block=1) and through part-filled vector blocks (block=3)
    full = simulate(sc, runs=37, block=16)
    two = min(2, numba.config.NUMBA_NUM_THREADS)
    parts = [
        simulate(sc, runs=[5]),
        simulate(sc, runs=[36, 3, 20, 7], block=3),
        simulate(sc, runs=range(37), block=32, threads=1),
        simulate(sc, runs=range(37), block=1, threads=two),
        simulate(sc, runs=range(10, 30), block=16, threads=two),
    ]
    for part in parts:
        for j, r in enumerate(part.runs):
            assert np.array_equal(
                bits(part.measurements.values[j]), bits(full.measurements.values[r])
            )
            assert np.array_equal(bits(part.states.values[j]), bits(full.states.values[r]))
            assert np.array_equal(part.counts[j], full.counts[r])
    other = simulate(replace(sc, monte_carlo=replace(sc.monte_carlo, seed=7)), runs=[5])
    assert not np.array_equal(other.measurements["x_c"][0], full.measurements["x_c"][5])


@pytest.mark.parametrize("integrator", ["rk4", "euler"])
def test_small_batches_give_the_bits_of_a_large_one(integrator, monkeypatch):
    import sys

    wrapper = sys.modules["ehafdi.plant.simulate"]  # the module (the package exports the function)
    sc = short(0.3)
    sc = replace(sc, timing=replace(sc.timing, integrator=integrator))
    # F4 changes the plant inside the steps (the per-step ramp): move its ramp into the run
    sc = replace(sc, faults=replace(sc.faults, onset=0.1, full=0.2))
    fault = FaultCase("F4", 100.0)
    big = simulate(sc, fault, runs=64)  # four full vector blocks of 16 runs
    # the default choice of path, then every small batch forced vector, then forced scalar
    for scalar_max in (wrapper.SCALAR_MAX_RUNS, 0, 16):
        monkeypatch.setattr(wrapper, "SCALAR_MAX_RUNS", scalar_max)
        for n in (1, 3, 5, 8, 15, 16):
            runs = list(range(60, 60 - 4 * n, -4))  # spread out, in descending order
            _, length, vector = wrapper.work_items(n, 16)
            assert list(vector) == ([False] * n if n <= scalar_max else [True])
            assert sum(length) == n
            # (on two threads, simulate splits 15 and 16 runs into two items)
            part = simulate(sc, fault, runs=runs)
            for j, r in enumerate(runs):
                assert np.array_equal(
                    bits(part.measurements.values[j]), bits(big.measurements.values[r])
                )
                assert np.array_equal(bits(part.states.values[j]), bits(big.states.values[r]))
                assert np.array_equal(part.counts[j], big.counts[r])
    monkeypatch.undo()
    assert [n.tolist() for n in wrapper.work_items(16, 16, threads=2)] == [
        [0, 8],
        [8, 8],
        [True, True],
    ]


def test_streams_do_not_depend_on_the_fault_case():
    sc = replace(short(7.0), process_noise=ProcessNoise(q=(0.0, 0.0, 1.0, 0.0, 0.0, 0.0)))
    nf = simulate(sc, runs=[4])
    f5 = simulate(sc, FaultCase("F5", -1200.0), runs=[4])
    assert np.array_equal(bits(nf.measurements["x_c"]), bits(f5.measurements["x_c"]))
    before = nf.states.window(0.0, 6.0)  # the fault starts at 6 s: identical up to there
    assert np.array_equal(bits(nf.states.values[..., before]), bits(f5.states.values[..., before]))
    assert not np.array_equal(nf.states["P_m"][:, -1], f5.states["P_m"][:, -1])


def test_reference_signal_matches_the_loop_and_the_kernel():
    sc = short(1.0)
    draws = reference_draws(sc, 2, 10)
    t = np.linspace(0.0, 0.999, 37)
    loop = [naive.reference_loop(draws, ti, 0.1, 0.5, 2.0) for ti in t]
    # closed form vs hold-by-hold loop: rounding only
    np.testing.assert_allclose(reference_signal(sc, draws, t), loop, rtol=0, atol=1e-13)
    sim = simulate(sc, runs=[2])
    tk = sim.measurements.time
    # the kernel steps the exact solution 100000 times: rounding growth bound 1e-11 cm
    np.testing.assert_allclose(
        sim.measurements["x_c"][0], reference_signal(sc, draws, tk), atol=1e-11
    )


def test_reference_draws_have_the_stated_mean_and_variance():
    draws = np.concatenate([reference_draws(DEFAULT, r, 100) for r in range(40)])
    n = len(draws)
    # mean: 4.4 σ/√n two-sided (p ≈ 1e-5); variance: χ² bounds at 1e-5 per side
    assert abs(draws.mean() - 2.0) < 4.4 * math.sqrt(0.5 / n)
    s2 = draws.var(ddof=1)
    lo, hi = chi2.ppf([1e-5, 1 - 1e-5], n - 1) * 0.5 / (n - 1)
    assert lo < s2 < hi


def test_sensor_noise_sigma_per_output_sample_and_averaged_at_the_plant_step():
    sc = short(2.0)
    sim = simulate(sc, runs=2)
    noise = sim.measurements["P_mm"] - sim.states["P_m"]
    n = noise.size
    lo, hi = chi2.ppf([1e-5, 1 - 1e-5], n) / n  # χ² bounds on σ̂²/σ², p = 1e-5 per side
    assert lo < np.mean(noise**2) / 2.0**2 < hi
    pl = simulate(replace(sc, sensors=SensorSpec(noise_at="plant")), runs=2)
    noise = pl.measurements["x_m"] - pl.states["x"]
    # averaging 100 plant-step samples: σ / √100
    assert lo < np.mean(noise**2) / (0.05 / 10.0) ** 2 < hi


def test_process_noise_changes_the_run_and_does_not_depend_on_the_step():
    q = (0.0, 0.0, 1.0, 0.0, 0.0, 0.0)  # 1 ksc²/s on the pressure equation
    sc = replace(short(1.0), sensors=QUIET, process_noise=ProcessNoise(q=q))
    a = simulate(sc).states["P_m"]
    quiet = simulate(replace(sc, process_noise=ProcessNoise())).states["P_m"]
    b = simulate(replace(sc, timing=replace(sc.timing, dt=5e-6))).states["P_m"]
    assert np.max(np.abs(a - quiet)) > 0.01  # the noise acts
    # the same realisation at any step (held per output period): only integration error differs
    assert np.max(np.abs(a - b)) < 1e-3
