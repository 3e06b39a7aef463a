"""The residual bank: exact against direct computation, cache hits, corruption, resume, reuse."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from bank_fakes import (
    CurrentResidual,
    PosConfig,
    PosResidual,
    data_chunks,
    markers,
    short_scenario,
)

from ehafdi.bank import ResidualBank, effective_case, make_executor
from ehafdi.errors import BankError, ConfigError
from ehafdi.plant import simulate
from ehafdi.scenario import NF, FaultCase

HERE = Path(__file__).parent


@pytest.fixture
def sc():
    return short_scenario()


@pytest.fixture(autouse=True)
def exact_storage(monkeypatch):
    # these tests compare with the estimators' own float64 output bit for bit; float32 storage
    # is covered by test_storage.py
    monkeypatch.setenv("EHAFDI_BANK_STORAGE", "float64")


def direct(sc, case, runs, ests):
    """The residuals computed without the bank: plant then each estimator, all runs at once."""
    meas = simulate(sc, fault=case, runs=list(runs)).measurements
    return np.concatenate([e.run(meas).values for e in ests], axis=1)


def test_matches_direct_computation_and_hits_cache(tmp_path, sc):
    ests = [PosResidual(sc), CurrentResidual(sc)]
    bank = ResidualBank(tmp_path, chunk_runs=3, storage="float64")
    case = FaultCase("F4", 100.0)
    got = bank.residuals(sc, case, range(2, 8), ests)
    assert got.names == ("Ra", "Rb", "Rc")
    assert got.values.shape == (6, 3, 1200) and got.values.dtype == np.float64
    np.testing.assert_array_equal(got.values, direct(sc, case, range(2, 8), ests))
    assert bank.computed_chunks == 3  # chunks 0, 1, 2 (runs 0-8)
    again = ResidualBank(tmp_path, chunk_runs=3, storage="float64")
    seen = []
    got2 = again.residuals(sc, case, [7, 0, 4], ests, progress=lambda *a: seen.append(a))
    assert again.computed_chunks == 0 and seen == []
    # runs 7, 0, 4 are rows 5, (outside), 2 of the first request; compare with direct runs
    np.testing.assert_array_equal(got2.values, direct(sc, case, [7, 0, 4], ests))
    np.testing.assert_array_equal(got2.values[[0, 2]], got.values[[5, 2]])


def test_key_changes_with_everything_that_matters(tmp_path, sc):
    bank = ResidualBank(tmp_path, chunk_runs=2)
    bank.residuals(sc, NF, 2, [PosResidual(sc)])
    for other_sc, est, case in [
        (short_scenario(seed=8), PosResidual(short_scenario(seed=8)), NF),
        (sc, PosResidual(sc, PosConfig(gain=2.0)), NF),
        (sc, PosResidual(sc), FaultCase("F1", 0.05)),
    ]:
        b = ResidualBank(tmp_path, chunk_runs=2)
        b.residuals(other_sc, case, 2, [est])
        assert b.computed_chunks == 1


def test_sensor_fault_reuses_nf_for_estimators_that_do_not_read_the_channel(tmp_path, sc):
    pos, cur = PosResidual(sc), CurrentResidual(sc)
    f3 = FaultCase("F3", 1.0)
    assert effective_case(f3, pos) == NF and effective_case(f3, cur) == f3
    # the premise, checked on the plant: a current-sensor bias leaves x_c and x_m bit-identical
    a, b = simulate(sc, NF, runs=2).measurements, simulate(sc, f3, runs=2).measurements
    for name in ("x_c", "x_m", "P_mm"):
        np.testing.assert_array_equal(a[name], b[name])
    bank = ResidualBank(tmp_path, chunk_runs=2)
    bank.residuals(sc, NF, 2, [pos])
    n0 = bank.computed_chunks
    got = bank.residuals(sc, f3, 2, [pos, cur])
    assert bank.computed_chunks == n0 + 1  # only the current estimator's chunk is new
    np.testing.assert_array_equal(got.values, direct(sc, f3, range(2), [pos, cur]))


def test_corrupted_chunk_is_detected_and_rebuilt(tmp_path, sc, caplog):
    ests = [PosResidual(sc)]
    bank = ResidualBank(tmp_path, chunk_runs=2)
    ref = bank.residuals(sc, NF, 4, ests).values.copy()
    files = data_chunks(tmp_path)
    assert len(files) == 2 * 2 and len(markers(tmp_path)) == 2  # 2 chunks × (Ra, Rb)
    originals = [p.read_bytes() for p in files]
    # flip one payload byte of chunk 0's Ra, truncate chunk 1's Rb
    data = bytearray(files[0].read_bytes())
    data[len(data) // 2] ^= 0xFF
    files[0].write_bytes(bytes(data))
    files[3].write_bytes(files[3].read_bytes()[:-100])
    bank2 = ResidualBank(tmp_path, chunk_runs=2)
    got = bank2.residuals(sc, NF, 4, ests)
    assert bank2.computed_chunks == 2  # both detected and rebuilt
    np.testing.assert_array_equal(got.values, ref)
    assert len(bank2.store.rejected) == 2 and "rejected" in caplog.text
    assert [p.read_bytes() for p in data_chunks(tmp_path)] == originals  # rebuilt, same bytes
    again = ResidualBank(tmp_path, chunk_runs=2)
    np.testing.assert_array_equal(again.residuals(sc, NF, 4, ests).values, ref)
    assert again.computed_chunks == 0


def test_a_missing_chunk_file_is_rebuilt_never_read_as_fill(tmp_path, sc):
    # a residuals chunk deleted under an intact marker: Zarr would read its fill value (NaN)
    ests = [PosResidual(sc)]
    ref = ResidualBank(tmp_path, chunk_runs=2).residuals(sc, NF, 4, ests).values.copy()
    data_chunks(tmp_path)[1].unlink()
    b = ResidualBank(tmp_path, chunk_runs=2)
    got = b.residuals(sc, NF, 4, ests)
    assert b.computed_chunks == 1 and np.isfinite(got.values).all()
    np.testing.assert_array_equal(got.values, ref)


def test_garbage_files_are_never_used(tmp_path, sc):
    ests = [PosResidual(sc)]
    bank = ResidualBank(tmp_path, chunk_runs=2)
    ref = bank.residuals(sc, NF, 2, ests).values.copy()
    (f,) = data_chunks(tmp_path)[:1]
    (m,) = markers(tmp_path)
    for target in (f, m):
        good = target.read_bytes()
        for junk in (b"", b"\x00" * 7, good[:9], good[:-4] + b"\0\0\0\0", os.urandom(300)):
            target.write_bytes(junk)
            b = ResidualBank(tmp_path, chunk_runs=2)
            np.testing.assert_array_equal(b.residuals(sc, NF, 2, ests).values, ref)
            assert b.computed_chunks == 1, (target.name, junk[:8])
        assert target.read_bytes() == good  # rebuilt, byte for byte


def test_interrupted_build_keeps_finished_chunks_and_resumes(tmp_path, sc):
    ests = [PosResidual(sc), CurrentResidual(sc)]
    case = FaultCase("F5", -2000.0)
    whole = ResidualBank(tmp_path / "whole", chunk_runs=2).residuals(sc, case, 8, ests).values

    def stop_after_two(stage, done, total):
        if done >= 4:
            raise KeyboardInterrupt

    bank = ResidualBank(tmp_path / "cut", chunk_runs=2)
    with pytest.raises(KeyboardInterrupt):
        bank.residuals(sc, case, 8, ests, progress=stop_after_two)
    assert bank.computed_chunks == 2
    resumed = ResidualBank(tmp_path / "cut", chunk_runs=2)
    got = resumed.residuals(sc, case, 8, ests)
    assert resumed.computed_chunks == 2  # only the two missing chunks
    np.testing.assert_array_equal(got.values, whole)


def test_killed_process_resumes_with_the_same_bits(tmp_path, sc):
    # a real SIGKILL in the middle of a build: no cleanup code runs at all
    script = textwrap.dedent(
        f"""
        import os, signal, sys
        sys.path.insert(0, {str(HERE)!r})
        from bank_fakes import PosResidual, short_scenario
        from ehafdi.bank import ResidualBank
        from ehafdi.scenario import NF
        sc = short_scenario()
        def kill(stage, done, total):
            if done >= 6:
                os.kill(os.getpid(), signal.SIGKILL)
        ResidualBank({str(tmp_path / "cut")!r}, chunk_runs=2).residuals(
            sc, NF, 10, [PosResidual(sc)], progress=kill)
        """
    )
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, timeout=120)
    assert proc.returncode == -9, proc.stderr.decode()
    assert len(markers(tmp_path / "cut")) == 3
    # nothing partial under a chunk's name (a write in flight is a *.partial temporary)
    assert all(len(p.read_bytes()) > 0 for p in data_chunks(tmp_path / "cut"))
    resumed = ResidualBank(tmp_path / "cut", chunk_runs=2)
    got = resumed.residuals(sc, NF, 10, [PosResidual(sc)])
    assert resumed.computed_chunks == 2
    whole = ResidualBank(tmp_path / "whole", chunk_runs=2).residuals(sc, NF, 10, [PosResidual(sc)])
    np.testing.assert_array_equal(got.values, whole.values)


def test_process_pool_gives_the_same_bits(tmp_path, sc, monkeypatch):
    # and the pool's workers hand every chunk over in shared memory (ehafdi.bank.transfer),
    # whose call folder is gone afterwards, nothing left in it
    from ehafdi.bank import bank as bank_mod
    from ehafdi.bank import transfer

    shm = tmp_path / "shm"
    shm.mkdir()
    monkeypatch.setattr(transfer, "SHM_ROOT", shm)
    kinds = []

    def receive(result):
        kinds.append(type(result).__name__)
        return transfer.receive(result)

    monkeypatch.setattr(bank_mod, "receive", receive)
    ests = [PosResidual(sc), CurrentResidual(sc)]
    case = FaultCase("F2", 5.0)
    inline = ResidualBank(tmp_path / "a", chunk_runs=2).residuals(sc, case, 6, ests)
    ex = make_executor(jobs=2)
    try:
        pooled = ResidualBank(tmp_path / "b", chunk_runs=2).residuals(
            sc, case, 6, ests, executor=ex
        )
    finally:
        ex.shutdown()
    np.testing.assert_array_equal(inline.values, pooled.values)
    assert inline.values.tobytes() == pooled.values.tobytes()
    # inline: 3 chunks computed here; the pool: every chunk in shared memory, none by the pipe
    assert kinds == ["list"] * 3 + ["SharedChunk"] * 3
    assert list(shm.iterdir()) == []

    def files(root):  # the chunk files on disk, byte for byte the inline build's
        return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
                if p.is_file() and ".state" not in p.parts}  # fmt: skip

    assert files(tmp_path / "a") == files(tmp_path / "b")


def test_not_writable_cache_dir(tmp_path, sc):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    bank = ResidualBank(blocker / "cache")
    with pytest.raises(BankError, match="not writable"):
        bank.residuals(sc, NF, 1, [PosResidual(sc)])
    assert blocker.read_text() == "not a directory"
    if os.geteuid() != 0:  # root ignores permission bits
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        with pytest.raises(BankError, match="not writable"):
            ResidualBank(ro).residuals(sc, NF, 1, [PosResidual(sc)])
        assert list(ro.iterdir()) == []


def test_info_and_clear(tmp_path, sc):
    bank = ResidualBank(tmp_path, chunk_runs=2)
    bank.residuals(sc, NF, 3, [PosResidual(sc), CurrentResidual(sc)])
    info = bank.info()
    assert len(info["entries"]) == 2 and sum(e["chunks"] for e in info["entries"]) == 4
    assert {e["estimator"] for e in info["entries"]} == {"FAKEPOS", "FAKECUR"}
    assert {e["runs"] for e in info["entries"]} == {4}
    on_disk = sum(p.stat().st_size for p in (tmp_path / "bank-v2").rglob("*") if p.is_file()
                  and ".state" not in p.parts)  # fmt: skip
    assert info["bytes"] == on_disk and info["legacy"] == []
    assert bank.clear() == info["bytes"]
    assert bank.info()["entries"] == [] and tmp_path.exists()


def test_bad_requests(tmp_path, sc):
    bank = ResidualBank(tmp_path)
    with pytest.raises(ConfigError, match="positive count"):
        bank.residuals(sc, NF, 0, [PosResidual(sc)])
    with pytest.raises(ConfigError, match="non-negative"):
        bank.residuals(sc, NF, [-1], [PosResidual(sc)])
    with pytest.raises(ConfigError, match="at least one estimator"):
        bank.residuals(sc, NF, 1, [])
    with pytest.raises(ConfigError, match="produced by both"):
        bank.residuals(sc, NF, 1, [PosResidual(sc), PosResidual(sc)])
    with pytest.raises(ConfigError, match="chunk_runs"):
        ResidualBank(tmp_path, chunk_runs=0)


def test_nf_reuse_premise_holds_for_the_registered_estimators(sc):
    # the bank gives an estimator its NF residuals under a sensor bias on a channel it does not
    # consume; check that premise end to end on every registered estimator, without the bank
    from ehafdi.estimators.registry import load_registry

    reg = load_registry()
    checked = []
    for code, mag in (("F1", 0.11), ("F2", 5.0), ("F3", 1.0)):
        case = FaultCase(code, mag)
        nf = simulate(sc, NF, runs=[3]).measurements
        f = simulate(sc, case, runs=[3]).measurements
        for name in reg.names():
            est = reg.get(name)(sc)
            if effective_case(case, est) == NF:
                np.testing.assert_array_equal(est.run(nf).values, est.run(f).values)
                checked.append((code, name))
    assert {("F3", "E1"), ("F3", "E3")} <= set(checked)


@pytest.mark.parametrize("default_scenario", [False, True])
def test_sensor_bias_on_the_nf_plant_is_bit_identical_to_simulating_it(sc, default_scenario):
    # the bank simulates the plant once for NF and F1-F3 and adds the bias itself
    # (sensor_biased); every channel must equal the plant's own simulation of the case, bit for
    # bit, mid-ramp included, on the short test scenario and on the paper's default scenario
    from ehafdi.plant.sensors import plant_case, sensor_biased
    from ehafdi.scenario import FAULTS, Scenario

    scen = Scenario() if default_scenario else sc
    runs = [2] if default_scenario else [0, 5]
    nf = simulate(scen, NF, runs=runs).measurements
    for code in ("F1", "F2", "F3"):
        for mag in (FAULTS[code].largest, -FAULTS[code].magnitudes[0]):
            case = FaultCase(code, mag)
            assert plant_case(case) == NF
            want = simulate(scen, case, runs=runs).measurements
            got = sensor_biased(scen, case, nf)
            assert got.names == want.names and got.dt == want.dt
            assert np.array_equal(got.values, want.values), (code, mag)
            assert not np.array_equal(got.values, nf.values)  # the bias is there
    assert plant_case(FaultCase("F4", 60.0)) == FaultCase("F4", 60.0)


def test_one_plant_simulation_serves_nf_and_the_sensor_biases(tmp_path, sc, monkeypatch):
    # every case of a chunk is one task: one plant call, NF's simulation serving F1 and F3 and
    # F4 branching from NF's pre-onset prefix; the residuals equal the direct computation
    import ehafdi.plant as plant

    calls = []
    real = plant.simulate_branches
    monkeypatch.setattr(
        plant,
        "simulate_branches",
        lambda s, faults, **k: calls.append([f.label for f in faults]) or real(s, faults, **k),
    )
    from ehafdi.bank import Request

    ests = [PosResidual(sc), CurrentResidual(sc)]
    cases = [NF, FaultCase("F1", 0.05), FaultCase("F3", -1.0), FaultCase("F4", 100.0)]
    bank = ResidualBank(tmp_path, chunk_runs=2)
    got = bank.residuals_many([Request(sc, c, 4, ests) for c in cases])
    assert calls == [["NF", "F4=+100"]] * 2  # one call per chunk (2 chunks of 2 runs)
    assert bank.last_runs_computed == 4 * 4  # case-runs: 4 cases × 4 runs
    assert bank.computed_chunks == 4 * 2  # (case, chunk) pairs
    # entries: NF and F4 both estimators, F1 FAKEPOS only, F3 FAKECUR only (the rest is NF's)
    assert len(markers(tmp_path)) == 6 * 2
    for c, s in zip(cases, got, strict=True):
        np.testing.assert_array_equal(s.values, direct(sc, c, range(4), ests))


def test_repeated_and_unordered_runs_read_straight_into_the_output(tmp_path, sc):
    # the warm path reads each chunk row into its place in the output; a run asked for twice,
    # runs out of order and a request sharing another's chunks all come back right
    from ehafdi.bank import Request

    ests = [PosResidual(sc), CurrentResidual(sc)]
    ResidualBank(tmp_path, chunk_runs=2, storage="float64").residuals(sc, NF, 6, ests)
    bank = ResidualBank(tmp_path, chunk_runs=2, storage="float64")
    runs = [5, 3, 3, 0, 4]
    a, b = bank.residuals_many([Request(sc, NF, runs, ests), Request(sc, NF, 6, ests[:1])])
    assert bank.computed_chunks == 0
    np.testing.assert_array_equal(a.values, direct(sc, NF, runs, ests))
    np.testing.assert_array_equal(b.values, direct(sc, NF, range(6), ests[:1]))
    assert a.values.flags.c_contiguous and not a.values.flags.writeable


def test_a_fault_entry_stores_the_blocks_equal_to_nf_once(tmp_path, sc):
    # the short scenario's fault starts at 0.4 s (sample 400): with time blocks of 200 samples,
    # blocks 0 and 1 of every fault entry are NF's bit for bit (the estimators and, for F4, the
    # plant agree up to the onset) and are stored only in NF's entry
    import zarr

    from ehafdi.bank import Request

    xr = pytest.importorskip("xarray")
    ests = [PosResidual(sc), CurrentResidual(sc)]
    cases = [FaultCase("F4", 100.0), NF, FaultCase("F1", 0.05)]
    bank = ResidualBank(tmp_path, chunk_runs=2, sample_chunk=200)
    got = bank.residuals_many([Request(sc, c, 4, ests) for c in cases])
    for c, g in zip(cases, got, strict=True):
        np.testing.assert_array_equal(g.values, direct(sc, c, range(4), ests))
    entries = {(e["case"], e["estimator"]): e for e in bank.info()["entries"]}
    nf_pos = entries["NF", "FAKEPOS"]
    for which in [("F4=+100", "FAKEPOS"), ("F4=+100", "FAKECUR"), ("F1=+0.05", "FAKEPOS")]:
        e = entries[which]
        flags = zarr.open_array(e["url"] + "/nf_blocks", mode="r")[:]
        assert (flags[:, :2] == 1).all() and (flags[:, 2:] == 0).all(), which
        blocks = {int(p.name) for p in data_chunks(tmp_path) if p.parents[4].name == e["key"]}
        assert blocks == {2, 3, 4, 5}, which  # no file for the blocks NF holds
    assert entries["F4=+100", "FAKEPOS"]["nf_entry"] == nf_pos["key"]
    # a warm read, and xarray through bank.dataset, give the same bits
    again = ResidualBank(tmp_path, chunk_runs=2, sample_chunk=200)
    got2 = again.residuals_many([Request(sc, c, 4, ests) for c in cases])
    assert again.computed_chunks == 0
    for a, b in zip(got, got2, strict=True):
        np.testing.assert_array_equal(a.values, b.values)
    ds = again.dataset(sc, cases[0], ests[0])
    np.testing.assert_array_equal(ds["residuals"].values, got[0].values[:, :2])
    raw = xr.open_zarr(again.entry_url(sc, cases[0], ests[0]), consolidated=False)
    assert np.isnan(raw["residuals"].values[..., :400]).all()  # what open_zarr alone shows
    # NF's block 0 damaged: the F4 request alone cannot complete its chunk 0 from NF, so it is
    # rebuilt (whole, NF being unreadable), with the same bits
    f = next(p for p in data_chunks(tmp_path) if p.parents[4].name == nf_pos["key"])
    f.write_bytes(b"junk")
    b3 = ResidualBank(tmp_path, chunk_runs=2, sample_chunk=200)
    (f4,) = b3.residuals_many([Request(sc, cases[0], 4, ests[:1])])
    np.testing.assert_array_equal(f4.values, got[0].values[:, :2])
    assert b3.computed_chunks == 1


def test_a_warm_read_on_threads_gives_the_bits_of_one_thread(tmp_path, sc, monkeypatch):
    # ResidualBank._fill_all reads the entries of a call on up to 4 threads: each writes its
    # own columns of its request's output, twins read NF's shared blocks, and a chunk whose
    # file is gone is rejected and rebuilt as on one thread
    import threading

    from ehafdi.bank import Request
    from ehafdi.bank import bank as bank_mod

    ests = [PosResidual(sc), CurrentResidual(sc)]
    cases = [NF, FaultCase("F4", 100.0), FaultCase("F1", 0.05), FaultCase("F2", 5.0)]
    reqs = [Request(sc, c, range(1, 7), ests, samples=slice(150, None)) for c in cases]
    built = ResidualBank(tmp_path, chunk_runs=2, sample_chunk=200).residuals_many(reqs)
    names = []
    fill = ResidualBank._fill

    def spy(self, *a, **k):
        names.append(threading.current_thread().name)
        return fill(self, *a, **k)

    monkeypatch.setattr(ResidualBank, "_fill", spy)
    got = {}
    for cores in (1, 4):
        monkeypatch.setattr(bank_mod, "available_cores", lambda cores=cores: cores)
        names.clear()
        bank = ResidualBank(tmp_path, chunk_runs=2, sample_chunk=200)
        got[cores] = bank.residuals_many(reqs)
        assert bank.computed_chunks == 0
        threaded = {n.startswith("ehafdi-bank-read") for n in names}
        assert threaded == {cores > 1}, names
    for a, b, c in zip(built, got[1], got[4], strict=True):
        assert a.values.tobytes() == b.values.tobytes() == c.values.tobytes()
    for case, g in zip(cases, got[4], strict=True):
        np.testing.assert_array_equal(g.values, direct(sc, case, range(1, 7), ests)[..., 150:])
    # one chunk file of F1's FAKEPOS entry gone: rejected on a thread, rebuilt, same bits
    entry = next(e for e in ResidualBank(tmp_path).info()["entries"]
                 if e["case"] == "F1=+0.05" and e["estimator"] == "FAKEPOS")  # fmt: skip
    victim = next(p for p in data_chunks(tmp_path) if p.parents[4].name == entry["key"])
    victim.unlink()
    bank = ResidualBank(tmp_path, chunk_runs=2, sample_chunk=200)
    again = bank.residuals_many(reqs)
    assert bank.computed_chunks == 1
    for a, b in zip(got[1], again, strict=True):
        assert a.values.tobytes() == b.values.tobytes()
