"""The lane kernel (runs in SIMD lanes) against the scalar kernel: the same bytes, whatever the split.

``engine.run_filter(kernel="scalar")`` runs :func:`_filter.dekf` one run at a time, the
reference; ``kernel="lanes"`` runs the same source compiled for groups of ``L`` runs. Every
output must be byte-identical (``tobytes``), not close: the lane kernel performs each run's IEEE
operations in the scalar kernel's order, so any difference is a bug. Batches of 3, 9 and 11 runs
leave a partial (padded) last group.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ehafdi.errors import ConfigError
from ehafdi.estimators.dekf import E1, E2, E3, _filter, engine
from ehafdi.plant import simulate
from ehafdi.scenario import NF, FaultCase, Scenario

SC = Scenario()
RUNS = 11
N = 9000  # samples kept: through the F4/F5 ramp (6 → 8 s) and one second past it
FIELDS = ("innov", "nis", "theta", "sigma_theta")


@pytest.fixture(scope="module")
def sims():
    cases = {"NF": NF, "F4": FaultCase("F4", 100.0), "F5": FaultCase("F5", -2000.0)}
    return {k: simulate(SC, c, runs=RUNS) for k, c in cases.items()}


def _problem(cls, preset, mode, sim, runs):
    """The engine's arrays of ``cls`` with ``preset`` in ``mode`` and the first ``runs`` runs."""
    est = cls(SC, dataclasses.replace(cls.Config.preset(preset), mode=mode))
    y, u, dec = est._inputs(sim.measurements)
    kw = est._arrays(sim.measurements.dt * dec)
    return kw, np.ascontiguousarray(y[:runs, :N]), np.ascontiguousarray(u[:runs, :N])


def _same(a, b, fields=FIELDS):
    for f in fields:
        x, z = getattr(a, f), getattr(b, f)
        assert x.shape == z.shape and x.tobytes() == z.tobytes(), f


@pytest.mark.parametrize("mode", ["dual", "static", "joint"])
@pytest.mark.parametrize("preset", ["default", "fast"])
@pytest.mark.parametrize(
    ("cls", "case", "runs"),
    [(E1, "NF", 3), (E1, "F4", 11), (E2, "F5", 9), (E2, "F4", 3), (E3, "F4", 11), (E3, "NF", 9)],
)
def test_lanes_equal_the_scalar_kernel_byte_for_byte(sims, cls, case, runs, preset, mode):
    kw, y, u = _problem(cls, preset, mode, sims[case], runs)
    ref = engine.run_filter(**kw, y=y, u=u, kernel="scalar", save_state=True)
    got = engine.run_filter(**kw, y=y, u=u, kernel="lanes", save_state=True)
    _same(ref, got, (*FIELDS, "state"))
    assert np.isfinite(got.innov).all() and np.isfinite(got.theta).all()


@pytest.mark.parametrize("mode", ["dual", "static", "joint"])
@pytest.mark.parametrize(("cls", "case"), [(E1, "F4"), (E2, "F5"), (E3, "F4")])
def test_resume_and_save_give_the_scalar_bits(sims, cls, case, mode):
    """Save at K = 6001 (not a multiple of qd_every: the saved van Loan Q_d is reused) and resume,
    with every combination of kernels for the prefix and the rest: the uninterrupted scalar
    run's bytes, and the saved states equal."""
    kw, y, u = _problem(cls, "default", mode, sims[case], 9)
    K = 6001
    full = engine.run_filter(**kw, y=y, u=u, kernel="scalar")
    pre = {
        k: engine.run_filter(**kw, y=y[:, :K], u=u[:, :K], kernel=k, save_state=True)
        for k in ("scalar", "lanes")
    }
    _same(pre["scalar"], pre["lanes"], (*FIELDS, "state"))
    for k_pre in ("scalar", "lanes"):
        for k_rest in ("scalar", "lanes"):
            res = engine.run_filter(**kw, y=y, u=u, kernel=k_rest, resume=pre[k_pre])
            _same(full, res)


def test_a_run_has_the_same_bits_alone_in_any_lane_and_thread_split(sims):
    """Run r alone (auto: the scalar kernel; forced: the lane kernel, 7 padded lanes), in a batch
    of 11 on 1 and 2 threads, and in the reversed batch (another lane, another group)."""
    kw, y, u = _problem(E1, "fast", "dual", sims["F4"], RUNS)
    one = engine.run_filter(**kw, y=y, u=u, threads=1)
    two = engine.run_filter(**kw, y=y, u=u, threads=2)
    rev = engine.run_filter(**kw, y=y[::-1].copy(), u=u[::-1].copy(), threads=2)
    _same(one, two)
    for r in (0, 5, 8, 10):
        for k in ("auto", "lanes"):
            alone = engine.run_filter(**kw, y=y[r : r + 1], u=u[r : r + 1], kernel=k)
            for f in FIELDS:
                a = getattr(alone, f)[0].tobytes()
                assert a == getattr(one, f)[r].tobytes() == getattr(rev, f)[RUNS - 1 - r].tobytes()


def test_estimators_pick_the_lanes_for_batches(sims, monkeypatch):
    """E1-E3's run and run_many on a batch go through the lane kernel; a single run does not."""
    calls = []
    real = _filter.dekf

    class Spy:
        def __call__(self, *a):
            if a[2].ndim == 2:  # the lane kind, (0, L)
                calls.append(a[0])
            return real(*a)

    monkeypatch.setattr(_filter, "dekf", Spy())
    m = sims["F4"].measurements
    E3(SC).run(m)
    assert calls and sorted(calls) == list(range(len(calls)))  # one call per thread (≤ 2 groups)
    calls.clear()
    E3(SC).run(m.run(0))
    assert calls == []


def test_a_failed_cholesky_gives_nan_in_both_kernels(sims):
    """R < 0 makes S indefinite from the first sample: each lane's NIS and θ are NaN, as the
    scalar kernel's (the same NaN bytes)."""
    kw, y, u = _problem(E3, "default", "dual", sims["NF"], 3)
    kw = dict(kw, R=-np.eye(1))
    ref = engine.run_filter(**kw, y=y[:, :50], u=u[:, :50], kernel="scalar")
    got = engine.run_filter(**kw, y=y[:, :50], u=u[:, :50], kernel="lanes")
    assert np.isnan(ref.nis).all() and np.isnan(got.theta[:, 1:]).all()
    _same(ref, got)


def test_kernel_choice_is_validated(sims):
    kw, y, u = _problem(E3, "default", "dual", sims["NF"], 3)
    with pytest.raises(ConfigError, match="kernel must be"):
        engine.run_filter(**kw, y=y, u=u, kernel="simd")
    with pytest.raises(ConfigError, match="lane kernel runs without truth"):
        engine.run_filter(**kw, y=y, u=u, kernel="lanes", store_x=True)
    # the truth and stored-state paths fall back to the scalar kernel under "auto"
    res = engine.run_filter(**kw, y=y[:, :200], u=u[:, :200], store_x=True)
    ref = engine.run_filter(**kw, y=y[:, :200], u=u[:, :200], kernel="lanes")
    _same(res, ref)
