"""``ehafdi bank info|prune|clear``, the size budget after a build, fsspec URLs, xarray."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
from bank_fakes import CurrentResidual, PosResidual, markers, short_scenario

from ehafdi.bank import Request, ResidualBank
from ehafdi.scenario import NF, FaultCase


@pytest.fixture
def sc():
    return short_scenario()


def _three_entries(root, sc):
    """NF (FAKEPOS, FAKECUR) and F4 (FAKEPOS) entries, used in that order, 1 s apart."""
    bank = ResidualBank(root, chunk_runs=2)
    bank.residuals(sc, NF, 2, [PosResidual(sc), CurrentResidual(sc)])
    time.sleep(1.05)  # last-use stamps are wall-clock seconds
    bank.residuals(sc, FaultCase("F4", 100.0), 4, [PosResidual(sc)])
    return bank


def test_info_lists_entries_with_size_runs_and_last_use(tmp_path, sc, cli):
    bank = _three_entries(tmp_path, sc)
    code, out, err = cli("bank", "info", "--cache-dir", str(tmp_path), "--json")
    assert code == 0, err
    doc = json.loads(out)
    assert doc == json.loads(json.dumps(bank.info()))
    by = {(e["case"], e["estimator"]): e for e in doc["entries"]}
    assert set(by) == {("NF", "FAKEPOS"), ("NF", "FAKECUR"), ("F4=+100", "FAKEPOS")}
    assert by["F4=+100", "FAKEPOS"]["runs"] == 4 and by["NF", "FAKECUR"]["runs"] == 2
    assert by["NF", "FAKEPOS"]["residuals"] == ["Ra", "Rb"]
    assert by["F4=+100", "FAKEPOS"]["last_use"] > by["NF", "FAKECUR"]["last_use"]
    assert doc["bytes"] == sum(e["bytes"] for e in doc["entries"]) > 0
    code, out, _ = cli("bank", "info", "--cache-dir", str(tmp_path))
    assert code == 0 and "3 entries" in out and "F4=+100" in out and "ago" in out
    assert max(len(line) for line in out.splitlines()) <= 100


def test_prune_by_size_removes_the_least_recently_used(tmp_path, sc, cli):
    bank = _three_entries(tmp_path, sc)
    entries = {(e["case"], e["estimator"]): e for e in bank.info()["entries"]}
    # F4's FAKEPOS entry leaves its time blocks before the onset to NF's FAKEPOS entry, which
    # therefore counts as used with it: a budget of those two removes NF's FAKECUR (used first)
    budget = entries["F4=+100", "FAKEPOS"]["bytes"] + entries["NF", "FAKEPOS"]["bytes"]
    assert entries["F4=+100", "FAKEPOS"]["nf_entry"] == entries["NF", "FAKEPOS"]["key"]
    code, out, err = cli("bank", "prune", "--cache-dir", str(tmp_path), "--max-size", f"{budget}B")
    assert code == 0 and "1 entries removed" in out, (out, err)
    left = sorted((e["case"], e["estimator"]) for e in bank.info()["entries"])
    assert left == [("F4=+100", "FAKEPOS"), ("NF", "FAKEPOS")]
    # what was removed is rebuilt on demand, what is left is read
    b = ResidualBank(tmp_path, chunk_runs=2)
    b.residuals(sc, FaultCase("F4", 100.0), 4, [PosResidual(sc)])
    assert b.computed_chunks == 0


def test_prune_by_age(tmp_path, sc, cli):
    bank = _three_entries(tmp_path, sc)
    code, out, _ = cli("bank", "prune", "--cache-dir", str(tmp_path), "--older-than", "30d")
    assert code == 0 and "0 entries removed" in out and len(bank.info()["entries"]) == 3
    # "older than 1 s", 0.5 s after F4's use: NF's FAKECUR (used ≥ 1.05 s before); NF's FAKEPOS
    # holds F4's blocks before the onset and was used with it
    f4 = next(e for e in bank.info()["entries"] if e["case"] == "F4=+100")
    got = bank.prune(older_than_s=1.0, now=f4["last_use"] + 0.5)
    assert [(e["case"], e["estimator"]) for e in got["removed"]] == [("NF", "FAKECUR")]
    assert len(bank.info()["entries"]) == 2
    # and removing an NF entry removes the fault entries that lean on it
    got = bank.prune(max_bytes=0, keep=())
    assert len(got["removed"]) == 2 and bank.info()["entries"] == []


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--max-size", "5XB"], "--max-size '5XB': expected a size such as 5GB"),
        (["--max-size", "-1"], "--max-size '-1'"),
        (["--older-than", "30"], "--older-than '30': expected an age such as 30d"),
        (["--older-than", "soon"], "--older-than 'soon'"),
        ([], "give --max-size, --older-than or --format-v1"),
    ],
)
def test_prune_bad_input_is_one_line_exit_2_and_removes_nothing(tmp_path, sc, cli, args, needle):
    bank = _three_entries(tmp_path, sc)
    before = bank.info()["entries"]
    code, _out, err = cli("bank", "prune", "--cache-dir", str(tmp_path), *args)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2 and len(lines) == 1 and needle in lines[0], err
    assert "Traceback" not in err
    assert [e["key"] for e in bank.info()["entries"]] == [e["key"] for e in before]


def test_an_older_format_is_reported_and_pruned_only_on_request(tmp_path, sc, cli):
    old = tmp_path / "bank-v1" / ("a" * 64)
    old.mkdir(parents=True)
    (old / "c000000.chunk").write_bytes(b"x" * 3000)
    _three_entries(tmp_path, sc)
    code, out, _ = cli("bank", "info", "--cache-dir", str(tmp_path))
    assert code == 0 and "an older cache format (bank-v1" in out and "--format-v1" in out
    code, out, _ = cli("bank", "clear", "--cache-dir", str(tmp_path))
    assert code == 0 and old.exists() and "older cache format" in out
    code, out, _ = cli("bank", "prune", "--cache-dir", str(tmp_path), "--format-v1")
    assert code == 0 and not old.exists() and "removed the older cache format" in out


def test_a_size_budget_prunes_after_a_build(tmp_path, sc, monkeypatch):
    first = ResidualBank(tmp_path, chunk_runs=2)
    first.residuals(sc, NF, 2, [CurrentResidual(sc)])
    one = first.info()["bytes"]
    time.sleep(1.05)
    # a budget of 1.5 entries: the next build (another entry) keeps its own, drops the older
    monkeypatch.setenv("EHAFDI_BANK_MAX_SIZE", str(int(1.5 * one)))
    b = ResidualBank(tmp_path, chunk_runs=2)
    assert b.max_bytes == int(1.5 * one)
    b.residuals(sc, FaultCase("F4", 100.0), 2, [PosResidual(sc)])
    assert [e["case"] for e in b.info()["entries"]] == ["F4=+100"]
    assert [e["case"] for e in b.last_prune["removed"]] == ["NF"]
    # a warm read builds nothing and prunes nothing
    b.residuals(sc, FaultCase("F4", 100.0), 2, [PosResidual(sc)])
    assert len(b.info()["entries"]) == 1
    monkeypatch.setenv("EHAFDI_BANK_MAX_SIZE", "lots")
    from ehafdi.errors import ConfigError

    with pytest.raises(ConfigError, match="EHAFDI_BANK_MAX_SIZE 'lots'"):
        ResidualBank(tmp_path)


def test_an_fsspec_url_is_a_cache_location(sc, cli):
    # memory:// (the fsspec in-process filesystem): the same bits as a local folder
    import fsspec

    url = f"memory://ehafdi-test-{time.monotonic_ns()}"
    ests = [PosResidual(sc), CurrentResidual(sc)]
    case = FaultCase("F3", 0.6)
    a = ResidualBank(url, chunk_runs=2, storage="float64")
    got = a.residuals(sc, case, 4, ests)
    b = ResidualBank(url, chunk_runs=2, storage="float64")
    again = b.residuals(sc, case, 4, ests)
    assert b.computed_chunks == 0 and again.values.tobytes() == got.values.tobytes()
    fs = fsspec.filesystem("memory")
    assert fs.find(url.split("://")[1] + "/bank-v2")  # the store lives there
    code, out, _ = cli("bank", "info", "--cache-dir", url, "--json")
    assert code == 0 and len(json.loads(out)["entries"]) == 2  # F3: FAKEPOS is NF's, FAKECUR F3's
    code, out, _ = cli("bank", "clear", "--cache-dir", url)
    assert code == 0 and not a.info()["entries"]


def test_xarray_opens_an_entry_as_a_labelled_dataset(tmp_path, sc):
    xr = pytest.importorskip("xarray")
    est = PosResidual(sc)
    bank = ResidualBank(tmp_path, chunk_runs=2, storage="float64")
    got = bank.residuals(sc, FaultCase("F4", 100.0), 4, [est])
    ds = xr.open_zarr(bank.entry_url(sc, FaultCase("F4", 100.0), est), consolidated=False)
    assert ds["residuals"].dims == ("run", "residual", "time")
    assert list(ds["residual"].values) == ["Ra", "Rb"]
    np.testing.assert_array_equal(ds["run"].values, np.arange(4))
    np.testing.assert_allclose(ds["time"].values, got.t0 + got.dt * np.arange(got.n_samples))
    assert ds["time"].attrs["units"] == "s"
    np.testing.assert_array_equal(ds["residuals"].values, got.values)  # the bank's bits
    rb = ds["residuals"].sel(residual="Rb", run=3).values
    np.testing.assert_array_equal(rb, got.values[3, 1])
    meta = ds.attrs["ehafdi"]
    assert meta["case"] == "F4=+100" and meta["estimator"] == "FAKEPOS" and meta["seed"] == 7
    assert meta["dt"] == got.dt and meta["storage"] == "float64" and "content" in meta


def test_request_window_through_residuals_many_matches_the_full_read(tmp_path, sc):
    ests = [PosResidual(sc), CurrentResidual(sc)]
    bank = ResidualBank(tmp_path, chunk_runs=2)
    full = bank.residuals(sc, NF, 3, ests)
    (w,) = bank.residuals_many([Request(sc, NF, 3, ests, samples=slice(1000, None))])
    assert w.values.shape == (3, 3, 200)
    np.testing.assert_array_equal(w.values, full.values[..., 1000:])
    assert len(markers(tmp_path)) == 4  # 2 entries × 2 chunks
