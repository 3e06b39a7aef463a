"""A plugin's residuals are validated before anything is cached: names, shape, time base, finite.

Each defect is a fake estimator (``bank_fakes.BadResidual``) run through the bank, inline and on a
process pool: the bank raises a PluginError naming the estimator and the residual, and no chunk
file (nor a temporary one) is left in the cache. The validator itself is checked on arrays built
here, with the defect placed at a known run and sample.
"""

from __future__ import annotations

import numpy as np
import pytest
from bank_fakes import BadConfig, BadResidual, PosResidual, data_chunks, markers, short_scenario

from ehafdi.bank import ResidualBank, make_executor
from ehafdi.bank.validate import check_residuals, expected_chunk, expected_time_base
from ehafdi.errors import PluginError
from ehafdi.plant import simulate
from ehafdi.scenario import NF


@pytest.fixture(scope="module")
def sc():
    return short_scenario()


@pytest.mark.parametrize(
    "mode, needle",
    [
        ("nan", r"FAKEBAD: residual Rbad is nan at run 1, sample 5 \(1 non-finite"),
        ("inf", r"FAKEBAD: residual Rbad is -inf at run 1, sample 5"),
        ("short", r"FAKEBAD .*returned residuals of shape \(2, 1, 1199\), expected \(2, 1, 1200\)"),
        ("unbatched", r"FAKEBAD .*returned residuals of shape \(1, 1200\), expected \(2, 1, "),
        ("names", r"FAKEBAD .*produced residuals \['Rother'\] but declares \['Rbad'\]"),
        ("slow", r"FAKEBAD .*residual dt 0.002 s, expected 0.001 s"),
    ],
)
# the worker checks the estimator contract first (estimators.checks.validate_output: names, shape,
# time base); the bank's check_residuals guards finiteness and, again, everything at write time
def test_bad_plugin_output_is_rejected_and_nothing_cached(tmp_path, sc, mode, needle):
    bad = BadResidual(sc, BadConfig(mode=mode))
    bank = ResidualBank(tmp_path, chunk_runs=2)
    with pytest.raises(PluginError, match=needle):
        bank.residuals(sc, NF, 2, [PosResidual(sc), bad])
    # the good estimator of the same chunk may be stored (it is valid); the bad one is not
    assert not data_chunks(tmp_path, "FAKEBAD")
    assert not list(tmp_path.rglob("*.partial"))


def test_nan_plugin_on_a_process_pool_caches_nothing(tmp_path, sc, monkeypatch):
    import sys
    from pathlib import Path

    here = str(Path(__file__).parent)
    monkeypatch.setenv("PYTHONPATH", here + ":" + ":".join(p for p in sys.path if p))
    bad = BadResidual(sc, BadConfig(mode="nan"))
    ex = make_executor(jobs=2)
    try:
        with pytest.raises(PluginError, match="FAKEBAD: residual Rbad is nan"):
            ResidualBank(tmp_path, chunk_runs=2).residuals(sc, NF, 4, [bad], executor=ex)
    finally:
        ex.shutdown()
    assert not markers(tmp_path) and not list(tmp_path.rglob("*.partial"))


def test_a_valid_plugin_passes_and_its_time_base_is_the_plants(tmp_path, sc):
    good = BadResidual(sc, BadConfig(mode="ok"))
    got = ResidualBank(tmp_path, chunk_runs=2, storage="float64").residuals(sc, NF, 2, [good])
    meas = simulate(sc, NF, runs=2).measurements  # independent: the plant's own time base
    assert expected_time_base(sc, good) == (meas.n_samples, meas.dt, meas.t0)
    np.testing.assert_array_equal(got.values[:, 0], meas["x_m"])
    exp = expected_chunk(sc, good)
    assert (exp.names, exp.n_samples, exp.dt) == (("Rbad",), meas.n_samples, meas.dt)


def test_validator_finds_the_first_non_finite_value_and_counts_them(sc):
    est = PosResidual(sc)  # residuals Ra, Rb
    n, dt, t0 = expected_time_base(sc, est)
    v = np.zeros((3, 2, n))
    check_residuals(est, ("Ra", "Rb"), v, dt, t0, (6, 7, 8), sc)  # valid: no error
    v[2, 1, 40] = np.inf
    v[1, 1, 900] = np.nan  # the first in (run, residual, sample) order
    v[0, 0, 3] = 1.0
    with pytest.raises(
        PluginError,
        match=r"FAKEPOS: residual Rb is nan at run 7, "
        r"sample 900 \(2 non-finite values in this chunk\)",
    ):
        check_residuals(est, ("Ra", "Rb"), v, dt, t0, (6, 7, 8), sc)
    for values, needle in [
        (np.zeros((3, 3, n)), r"shape \(3, 3, 1200\), expected \(3, 2, samples\)"),
        (np.zeros((2, 2, n)), r"shape \(2, 2, 1200\), expected \(3, 2"),
        (np.zeros((3, 2, n), dtype=np.int64), "int64 residuals, expected floating point"),
        (np.zeros((3, 2, n + 1)), "1201 samples per residual"),
    ]:
        with pytest.raises(PluginError, match=needle):
            check_residuals(est, ("Ra", "Rb"), values, dt, t0, 3, sc)
    for bad_dt, bad_t0 in [(0.0, 0.0), (float("nan"), 0.0), (dt, float("inf"))]:
        with pytest.raises(PluginError, match="FAKEPOS returned a"):
            check_residuals(est, ("Ra", "Rb"), np.zeros((3, 2, n)), bad_dt, bad_t0, 3, sc)


def test_a_worker_sends_its_chunk_validated_and_at_the_storage_dtype(sc):
    from ehafdi.bank.compute import compute_chunks, compute_stored

    good = PosResidual(sc)
    parts = ((NF, (good,)),)
    ref = compute_chunks(sc, (0, 1), parts)  # float64, as the estimator computed them
    got = compute_stored(sc, (0, 1), parts, "float32")
    (names, values, dt, t0), (rnames, rvalues, rdt, rt0) = got[0][0], ref[0][0]
    assert (names, dt, t0) == (rnames, rdt, rt0)
    assert values.dtype == np.float32 and values.flags.c_contiguous
    np.testing.assert_array_equal(values, rvalues.astype(np.float32))  # the bank's own cast
    bad = BadResidual(sc, BadConfig(mode="nan"))
    with pytest.raises(PluginError, match="FAKEBAD: residual Rbad is nan at run 1, sample 5"):
        compute_stored(sc, (0, 1), ((NF, (bad,)),), "float32")


def test_an_entry_is_sized_once_for_every_chunk_a_call_writes(tmp_path, sc, monkeypatch):
    from ehafdi.bank.store import ZarrStore

    grown: list[int] = []
    orig = ZarrStore.grow

    def grow(self, entry, n_runs):
        if entry.n_runs < n_runs:
            grown.append(n_runs)
        return orig(self, entry, n_runs)

    monkeypatch.setattr(ZarrStore, "grow", grow)
    bank = ResidualBank(tmp_path, chunk_runs=2, storage="float64")
    first = bank.residuals(sc, NF, 6, [PosResidual(sc)])  # 3 chunks, inline, in order
    assert grown == [6]  # once, to the call's last run (it had grown per chunk: 2, 4, 6)
    warm = ResidualBank(tmp_path, chunk_runs=2, storage="float64")
    again = warm.residuals(sc, NF, 6, [PosResidual(sc)])
    assert warm.last_runs_computed == 0  # every chunk is found: the markers, not the size, count
    np.testing.assert_array_equal(first.values, again.values)
