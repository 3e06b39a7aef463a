"""float32 storage: what it stores, and what it changes in the D-matrix and the DH1 ROC.

float32 rounds every residual sample to the nearest float32 (relative error ≤ 2⁻²⁴ ≈ 6e-8). The
fast tests check the round trip and the bookkeeping on the cheap fake estimators; the slow one
runs the real estimators through both storages and bounds every statistic (tolerances fixed
before measuring, each with where it comes from).
"""

from __future__ import annotations

import hashlib
import json
import struct
from pathlib import Path

import numpy as np
import pytest
from bank_fakes import CurrentResidual, PosResidual, short_scenario

from ehafdi.bank import ChunkStore, ResidualBank
from ehafdi.bank.cache import MAGIC
from ehafdi.errors import ConfigError
from ehafdi.scenario import NF, FaultCase

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def sc():
    return short_scenario()


def test_float32_storage_is_the_rounded_float64(tmp_path, sc):
    ests = [PosResidual(sc), CurrentResidual(sc)]
    case = FaultCase("F4", 100.0)
    exact = ResidualBank(tmp_path / "a", chunk_runs=2).residuals(sc, case, 4, ests)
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
    # stored as float32: half the payload; every chunk says so in its header
    size = {d: sum(p.stat().st_size for p in (tmp_path / d).rglob("*.chunk")) for d in "ab"}
    assert size["b"] < 0.51 * size["a"]
    for p in (tmp_path / "b").rglob("*.chunk"):
        data = p.read_bytes()
        (hlen,) = struct.unpack("<I", data[len(MAGIC) : len(MAGIC) + 4])
        assert json.loads(data[len(MAGIC) + 4 : len(MAGIC) + 4 + hlen])["dtype"] == "<f4"


def test_storage_is_part_of_the_key_and_set_by_env(tmp_path, sc, monkeypatch):
    ests = [PosResidual(sc)]
    ResidualBank(tmp_path, chunk_runs=2).residuals(sc, NF, 2, ests)
    monkeypatch.setenv("EHAFDI_BANK_STORAGE", "float32")
    b = ResidualBank(tmp_path, chunk_runs=2)
    assert b.storage == "float32"
    b.residuals(sc, NF, 2, ests)
    assert b.computed_chunks == 1  # not served from the float64 entry
    assert len(list(tmp_path.rglob("*.chunk"))) == 2
    assert sorted(e["storage"] for e in b.info()["entries"]) == ["float32", "float64"]
    monkeypatch.setenv("EHAFDI_BANK_STORAGE", "float16")
    with pytest.raises(ConfigError, match="EHAFDI_BANK_STORAGE: 'float16'; expected one of"):
        ResidualBank(tmp_path)
    with pytest.raises(ConfigError, match="storage: 'int8'"):
        ResidualBank(tmp_path, storage="int8")


def test_float32_chunk_corruption_is_detected(tmp_path, sc):
    ests = [PosResidual(sc)]
    ref = ResidualBank(tmp_path, chunk_runs=2, storage="float32").residuals(sc, NF, 2, ests)
    f = next(tmp_path.rglob("*.chunk"))
    data = bytearray(f.read_bytes())
    data[-3] ^= 0x01  # one bit of one float32's mantissa: the CRC must see it
    f.write_bytes(bytes(data))
    # the bank's warm path (rows read and widened into the output) sees it and rebuilds
    b = ResidualBank(tmp_path, chunk_runs=2, storage="float32")
    np.testing.assert_array_equal(b.residuals(sc, NF, 2, ests).values, ref.values)
    assert b.computed_chunks == 1
    # and so does a plain read
    f.write_bytes(bytes(data))
    assert ChunkStore(tmp_path).read_chunk(f.parent.name, 0) is None and not f.exists()


def test_sha256_chunks_from_before_the_crc_are_still_verified(tmp_path):
    # a chunk in the previous format (SHA-256 in the header) is read, and its corruption seen
    store = ChunkStore(tmp_path)
    values = np.arange(2 * 3 * 5, dtype=np.float64).reshape(2, 3, 5) / 7
    payload = values.tobytes()
    header = {
        "shape": [2, 3, 5],
        "dtype": "<f8",
        "names": ["a", "b", "c"],
        "dt": 0.001,
        "t0": 0.0,
        "runs": [4, 5],
        "sha256": hashlib.sha256(payload).hexdigest(),
    }
    hb = json.dumps(header, sort_keys=True).encode()
    path = store.chunk_path("k" * 64, 2)
    path.parent.mkdir(parents=True)
    path.write_bytes(MAGIC + struct.pack("<I", len(hb)) + hb + payload)
    ch = store.read_chunk("k" * 64, 2)
    assert ch is not None and ch.runs == (4, 5) and ch.names == ("a", "b", "c")
    np.testing.assert_array_equal(ch.values, values)
    # and through a sink (the bank's warm path): rows land in the caller's array
    out = np.full((2, 3, 5), np.nan)
    assert store.read_chunk("k" * 64, 2, lambda head: [out[1], out[0]]) is not None
    np.testing.assert_array_equal(out, values[::-1])
    bad = bytearray(path.read_bytes())
    bad[-1] ^= 0x80
    path.write_bytes(bytes(bad))
    assert store.read_chunk("k" * 64, 2) is None and not path.exists()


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


def test_a_subset_of_residuals_reads_and_verifies_only_its_rows(tmp_path, sc):
    from ehafdi.bank import Request

    ests = [PosResidual(sc), CurrentResidual(sc)]
    full = ResidualBank(tmp_path, chunk_runs=2).residuals(sc, NF, 4, ests)
    bank = ResidualBank(tmp_path, chunk_runs=2)
    (got,) = bank.residuals_many([Request(sc, NF, [3, 0, 1], ests, residuals=["Rc", "Ra"])])
    assert got.names == ("Ra", "Rc") and bank.computed_chunks == 0  # estimator order
    np.testing.assert_array_equal(got.values, full.values[[3, 0, 1]][:, [0, 2]])
    # corrupt the last row of FAKEPOS's first chunk (run 1, Rb): a request for Ra does not read
    # it, so it still comes from disk; a request for Rb detects it and rebuilds the chunk
    f = sorted(
        p
        for p in tmp_path.rglob("*.chunk")
        if "FAKEPOS" in p.parent.joinpath("entry.json").read_text()
    )[0]
    data = bytearray(f.read_bytes())
    data[-5] ^= 0xFF
    f.write_bytes(bytes(data))
    b = ResidualBank(tmp_path, chunk_runs=2)
    (ra,) = b.residuals_many([Request(sc, NF, 2, ests, residuals=["Ra"])])
    np.testing.assert_array_equal(ra.values, full.values[:2, :1])
    assert b.computed_chunks == 0 and f.exists()
    (rb,) = b.residuals_many([Request(sc, NF, 2, ests, residuals=["Rb"])])
    np.testing.assert_array_equal(rb.values, full.values[:2, 1:2])
    assert b.computed_chunks == 1
    with pytest.raises(ConfigError, match="residuals \\['Rz'\\]"):
        b.residuals_many([Request(sc, NF, 2, ests, residuals=["Rz"])])
