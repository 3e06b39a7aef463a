"""float32 storage (the default): what it stores, and what it changes in the D-matrix and the ROC.

float32 rounds every residual sample to the nearest float32 (relative error ≤ 2⁻²⁴ ≈ 6e-8). The
fast tests check the round trip and the bookkeeping on the cheap fake estimators; the slow ones
run the real estimators through both storages and bound every statistic (tolerances fixed
before measuring, each with where it comes from), and compare the default commands' JSON.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from bank_fakes import CurrentResidual, PosResidual, data_chunks, short_scenario

from ehafdi.bank import DEFAULT_STORAGE, ResidualBank
from ehafdi.errors import ConfigError
from ehafdi.scenario import NF, FaultCase

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def sc():
    return short_scenario()


def test_float32_storage_is_the_rounded_float64(tmp_path, sc):
    ests = [PosResidual(sc), CurrentResidual(sc)]
    case = FaultCase("F4", 100.0)
    exact = ResidualBank(tmp_path / "a", chunk_runs=2, storage="float64").residuals(
        sc, case, 4, ests
    )
    b32 = ResidualBank(tmp_path / "b", chunk_runs=2, storage="float32")
    built = b32.residuals(sc, case, 4, ests)
    # widened back to float64, and each value the float64 one rounded to float32
    assert built.values.dtype == np.float64
    expected = exact.values.astype(np.float32).astype(np.float64)
    np.testing.assert_array_equal(built.values, expected)
    # a warm read gives the bits the building call returned
    again = ResidualBank(tmp_path / "b", chunk_runs=2, storage="float32")
    np.testing.assert_array_equal(again.residuals(sc, case, 4, ests).values, built.values)
    assert again.computed_chunks == 0
    # stored as float32 (the arrays' metadata says so), the chunks at most 0.75 of float64's:
    # half the raw bytes, and the codecs remove no more of float32's redundancy than of
    # float64's (the 29 extra mantissa bits of a float64 are the least compressible)
    size = {d: sum(p.stat().st_size for p in data_chunks(tmp_path / d)) for d in "ab"}
    assert size["b"] < 0.75 * size["a"], size
    for d, want in (("a", "float64"), ("b", "float32")):
        for p in (tmp_path / d).rglob("residuals/zarr.json"):
            assert json.loads(p.read_text())["data_type"] == want


def test_storage_is_part_of_the_key_and_set_by_env(tmp_path, sc, monkeypatch):
    monkeypatch.delenv("EHAFDI_BANK_STORAGE", raising=False)
    assert DEFAULT_STORAGE == "float32" and ResidualBank(tmp_path).storage == "float32"
    ests = [PosResidual(sc)]
    ResidualBank(tmp_path, chunk_runs=2).residuals(sc, NF, 2, ests)
    monkeypatch.setenv("EHAFDI_BANK_STORAGE", "float64")
    b = ResidualBank(tmp_path, chunk_runs=2)
    assert b.storage == "float64"
    b.residuals(sc, NF, 2, ests)
    assert b.computed_chunks == 1  # not served from the float32 entry
    assert sorted(e["storage"] for e in b.info()["entries"]) == ["float32", "float64"]
    monkeypatch.setenv("EHAFDI_BANK_STORAGE", "float16")
    with pytest.raises(ConfigError, match="EHAFDI_BANK_STORAGE: 'float16'; expected one of"):
        ResidualBank(tmp_path)
    with pytest.raises(ConfigError, match="storage: 'int8'"):
        ResidualBank(tmp_path, storage="int8")


@pytest.mark.parametrize("where", ["start", "middle", "end"])
def test_float32_chunk_corruption_is_detected(tmp_path, sc, where):
    ests = [PosResidual(sc)]
    ref = ResidualBank(tmp_path, chunk_runs=2, storage="float32").residuals(sc, NF, 2, ests)
    f = data_chunks(tmp_path)[0]
    good = f.read_bytes()
    data = bytearray(good)
    at = {"start": 20, "middle": len(data) // 2, "end": len(data) - 5}[where]
    data[at] ^= 0x01  # one bit: in the Blosc frame, the compressed stream or the CRC-32C itself
    f.write_bytes(bytes(data))
    b = ResidualBank(tmp_path, chunk_runs=2, storage="float32")
    np.testing.assert_array_equal(b.residuals(sc, NF, 2, ests).values, ref.values)
    assert b.computed_chunks == 1 and len(b.store.rejected) == 1
    assert f.read_bytes() == good


def test_an_older_format_is_reported_never_read_never_deleted_unasked(tmp_path, sc):
    # a bank-v1 folder (the chunk format before Zarr) beside the new store
    old = tmp_path / "bank-v1" / ("k" * 64)
    old.mkdir(parents=True)
    (old / "c000000.chunk").write_bytes(b"EHAFDI-CHUNK-1\n" + os.urandom(5000))
    (old / "entry.json").write_text("{}")
    bank = ResidualBank(tmp_path, chunk_runs=2)
    bank.residuals(sc, NF, 2, [PosResidual(sc)])
    assert bank.computed_chunks == 1  # computed: nothing of v1 is read
    (leg,) = bank.info()["legacy"]
    assert leg["format"] == "bank-v1" and leg["bytes"] == 5015 + 2 and leg["entries"] == 1
    bank.clear()
    bank.prune(max_bytes=0)
    assert old.is_dir() and len(list(old.iterdir())) == 2  # neither clear nor prune touched it
    got = bank.prune(format_v1=True)
    assert not (tmp_path / "bank-v1").exists() and got["bytes_freed"] == 5017
    assert bank.info()["legacy"] == []


# --- the real statistics ---------------------------------------------------------------------

# Tolerances, fixed before measuring. A float32 sample is x·(1 + ε), |ε| ≤ 2⁻²⁴ ≈ 6e-8.
# - Window means, their differences (Δ), spreads: rounding moves a mean of n samples by at most
#   2⁻²⁴·max|x|; we allow 1e-6 relative to the residual's largest |value| (16× the bound).
# - z-scores (Δ in NF σ): 1e-4 absolute, ≪ the run-to-run sampling error of a z estimate
#   (≈ 1/√runs ≥ 0.2 at these run counts) and ≪ any rule threshold's resolution.
# - Counts that compare a value with a threshold (per-run detection, false alarm, per-sample
#   alarms, AUC ranks) flip only where a sample lies within 2⁻²⁴·|x| of the threshold. Rx3 has
#   σ = 0.05 V, so a sample sits within ~3e-9 V of a given threshold with probability ≈ 2e-8;
#   over the DH1 grid (574 points × 4000 samples × runs) that is O(1) flipped decisions. We
#   allow: per-run rates one run (1/runs), per-sample rates 1e-4 (≥ 8 samples of 4000 × runs;
#   ≪ the ±0.03 Monte Carlo spread of the paper's k/400 cells), AUC 1e-4, D-matrix 0/1 entries
#   and the non-isolable groups identical. The test prints what actually moved.


def _close(a, b, scale, rtol, what):
    a, b = np.broadcast_arrays(np.asarray(a, float), np.asarray(b, float))
    assert np.array_equal(np.isnan(a), np.isnan(b)), what
    d = np.nanmax(np.abs(a - b)) if a.size else 0.0
    assert d <= rtol * scale, f"{what}: max |Δ| {d:g} > {rtol:g}·{scale:g}"
    return d


@pytest.mark.slow
def test_float32_keeps_dmatrix_and_dh1_roc_within_tolerance(tmp_path, monkeypatch):
    from ehafdi.estimators.registry import load_registry
    from ehafdi.scenario import Scenario
    from ehafdi.session import Session

    reg = load_registry()
    # the D-matrix at 10 runs per case (7 blocks × E1–E3), once per storage
    dm = {}
    for st in ("float64", "float32"):
        monkeypatch.setenv("EHAFDI_BANK_STORAGE", st)
        dm[st] = Session(cache_dir=tmp_path / "dm", registry=reg).dmatrix(runs=10).dmatrix
    a, b = dm["float64"], dm["float32"]
    np.testing.assert_array_equal(a.matrix, b.matrix)
    assert a.non_isolable == b.non_isolable
    scale = np.maximum(np.abs(a.nf_mean), a.sd_rr) + np.abs(a.delta).max(axis=0)
    moved = {
        "delta": _close(a.delta / scale, b.delta / scale, 1.0, 1e-6, "Δ"),
        "nf_mean": _close(a.nf_mean / scale, b.nf_mean / scale, 1.0, 1e-6, "μ_NF"),
        "sd_rr": _close(b.sd_rr / a.sd_rr, 1.0, 1.0, 1e-6, "run-to-run σ"),
        "sigma_s": _close(b.sigma_s / a.sigma_s, 1.0, 1.0, 1e-6, "per-sample σ"),
        "z_rr": _close(a.z_rr, b.z_rr, 1.0, 1e-4, "z run-to-run"),
        "z_ps": _close(a.z_ps, b.z_ps, 1.0, 1e-4, "z per sample"),
        "p_detect": _close(a.p_detect, b.p_detect, 1.0, 1.0 / a.n_runs, "P detect"),
        "auc": _close(a.auc, b.auc, 1.0, 1e-4, "AUC"),
    }
    print("D-matrix, float32 vs float64, max |Δ|:", moved)

    # DH1 with its .hyp defaults (F1 = 0.07, 0.09 against NF) at 20 runs, once per storage
    runs = 20
    roc = {}
    for st in ("float64", "float32"):
        session = Session(Scenario(), registry=reg, cache_dir=tmp_path / "roc", storage=st)
        roc[st] = session.roc(ROOT / "hypotheses" / "dh1.hyp", runs=runs)
    n_win = 4000  # samples in the per-sample window [8 s, 12 s) at 1 kHz
    for ga, gb in zip(roc["float64"].grids, roc["float32"].grids, strict=True):
        pairs = [("P_D", ga.detection, gb.detection)]
        pairs += [(f"P_FA {k}", ga.false_alarm[k], gb.false_alarm[k]) for k in ga.false_alarm]
        for what, ra, rb in pairs:
            ds = _close(ra.sample.estimate, rb.sample.estimate, 1.0, 1e-4, f"{what} per sample")
            dr = _close(ra.run.estimate, rb.run.estimate, 1.0, 1.0 / runs, f"{what} per run")
            cells = int(np.count_nonzero(ra.sample.estimate != rb.sample.estimate))
            print(
                f"{ga.target} {what}: per-sample max |Δ| {ds:.2e} (≈{ds * n_win * runs:.0f} "
                f"samples net; {cells} of {ra.sample.estimate.size} grid cells differ), per-run "
                f"max |Δ| {dr:.3f}"
            )


def test_a_subset_of_residuals_reads_and_verifies_only_its_chunks(tmp_path, sc):
    from ehafdi.bank import Request

    ests = [PosResidual(sc), CurrentResidual(sc)]
    full = ResidualBank(tmp_path, chunk_runs=2).residuals(sc, NF, 4, ests)
    bank = ResidualBank(tmp_path, chunk_runs=2)
    (got,) = bank.residuals_many([Request(sc, NF, [3, 0, 1], ests, residuals=["Rc", "Ra"])])
    assert got.names == ("Ra", "Rc") and bank.computed_chunks == 0  # estimator order
    np.testing.assert_array_equal(got.values, full.values[[3, 0, 1]][:, [0, 2]])
    # corrupt FAKEPOS's chunk 0 of Rb: a request for Ra does not decode it, so it still comes
    # from disk; a request for Rb detects it and rebuilds the chunk
    f = next(p for p in data_chunks(tmp_path, "FAKEPOS") if p.parts[-3:] == ("0", "1", "0"))
    data = bytearray(f.read_bytes())
    data[len(data) // 2] ^= 0xFF
    f.write_bytes(bytes(data))
    b = ResidualBank(tmp_path, chunk_runs=2)
    (ra,) = b.residuals_many([Request(sc, NF, 2, ests, residuals=["Ra"])])
    np.testing.assert_array_equal(ra.values, full.values[:2, :1])
    assert b.computed_chunks == 0 and f.read_bytes() == bytes(data)
    (rb,) = b.residuals_many([Request(sc, NF, 2, ests, residuals=["Rb"])])
    np.testing.assert_array_equal(rb.values, full.values[:2, 1:2])
    assert b.computed_chunks == 1
    with pytest.raises(ConfigError, match="residuals \\['Rz'\\]"):
        b.residuals_many([Request(sc, NF, 2, ests, residuals=["Rz"])])


def test_a_time_window_reads_only_its_chunks(tmp_path, sc, monkeypatch):
    from ehafdi.bank import Request

    ests = [PosResidual(sc)]
    full = ResidualBank(tmp_path, chunk_runs=2, sample_chunk=500).residuals(sc, NF, 4, ests)
    # 1200 samples in blocks of 500: samples 600..899 lie in block 1 only; damage blocks 0 and
    # 2 of every chunk: a window inside block 1 still reads from disk, untouched
    for p in data_chunks(tmp_path):
        if p.parts[-1] in ("0", "2"):
            p.write_bytes(b"garbage")
    b = ResidualBank(tmp_path, chunk_runs=2, sample_chunk=500)
    (w,) = b.residuals_many([Request(sc, NF, [3, 1], ests, samples=slice(600, 900))])
    assert b.computed_chunks == 0 and w.values.shape == (2, 2, 300)
    np.testing.assert_array_equal(w.values, full.values[[3, 1]][..., 600:900])
    assert w.t0 == pytest.approx(full.t0 + 600 * full.dt, abs=1e-15) and w.dt == full.dt
    # the whole run needs every block: the damaged ones are detected and rebuilt
    again = b.residuals(sc, NF, 4, ests)
    assert b.computed_chunks == 2
    np.testing.assert_array_equal(again.values, full.values)
    with pytest.raises(ConfigError, match="samples"):
        b.residuals_many([Request(sc, NF, 2, ests, samples=slice(0, 10, 2))])


# the continuous statistics of the two default commands (not rates, delays, cells, intervals):
# what float32 storage may move, by at most 1e-4·max(1, |value|) (the z-score and AUC bound
# above; means and spreads move by ≤ 2⁻²⁴ of the largest |residual|, far less)
CONTINUOUS = (
    r"^\.effect\.(delta|z_rr|z_ps|auc)\[",
    r"^\.nf_scale\.",
    r"^\.nf_spread\.",
    r"^\.targets\[\d+\]\.ceiling\.(shift|shift_sd|sigma|shift_over_sigma|pd_at_pfa_max|max_excess)$",
)


ENTRY = "from ehafdi.cli.app import main; main()"


def _leaves(doc, path=""):
    if isinstance(doc, dict):
        for k, v in doc.items():
            if k != "timings":
                yield from _leaves(v, f"{path}.{k}")
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from _leaves(v, f"{path}[{i}]")
    else:
        yield path, doc


@pytest.mark.slow
@pytest.mark.parametrize(
    "command",
    [["dmatrix", "--json"], ["roc", "--hyp", str(ROOT / "hypotheses" / "dh1.hyp"), "--json"]],
    ids=["dmatrix", "roc-dh1"],
)
def test_float32_changes_no_rate_delay_or_cell_of_the_default_commands(tmp_path, command):
    # the commands a user runs, at their defaults (dmatrix: 20 runs per case; DH1: 400 runs of
    # NF, F1 = 0.07, 0.09), once per storage; every leaf of the JSON less timings compared
    import re

    docs = {}
    for st in ("float64", "float32"):
        env = {**os.environ, "EHAFDI_BANK_STORAGE": st}
        r = subprocess.run(
            [sys.executable, "-c", ENTRY, *command, "--cache-dir", str(tmp_path / st)],
            capture_output=True,
            text=True,
            env=env,
            timeout=1800,
        )
        assert r.returncode == 0, r.stderr[-2000:]
        docs[st] = dict(_leaves(json.loads(r.stdout)))
    a, b = docs["float64"], docs["float32"]
    assert a.keys() == b.keys()
    moved, worst = 0, (0.0, "")
    for k, x in a.items():
        y = b[k]
        if any(re.search(p, k) for p in CONTINUOUS):
            d = abs(x - y)
            assert d <= 1e-4 * max(1.0, abs(x)), (k, x, y)
            moved += d > 0
            worst = max(worst, (d, k))
        else:  # every rate, delay, interval, D-matrix cell, count and label: identical
            assert x == y, (k, x, y)
    print(f"{command[0]}: {len(a)} values, {moved} continuous ones moved, largest {worst}")
