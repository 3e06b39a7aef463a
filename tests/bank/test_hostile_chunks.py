"""Zarr metadata and chunks that are hostile, truncated or of another layout: never trusted.

Every case starts from an entry the bank wrote (2 runs × 2 residuals × 1200 float64 samples)
and rewrites one ``zarr.json`` — a dtype the bank never writes (object, structured, integer,
string), a shape whose product overflows int64, negative, zero or huge dimensions, another chunk
grid, codecs removed or unknown, a fill value, dimension names, another entry's attributes,
truncated or non-JSON text, a file over the size bound — or the run marker of a chunk. The store
must reject each one (recorded with the reason and logged), the bank must rebuild it with the
original bits, and a child process doing all of this must exit 0: before metadata was checked,
an object dtype in the old chunk header made ``ehafdi dmatrix`` segfault.
"""

from __future__ import annotations

import json
import logging
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from bank_fakes import PosResidual, short_scenario

from ehafdi.bank import ResidualBank
from ehafdi.bank.store import MAX_METADATA_BYTES
from ehafdi.scenario import NF

HERE = Path(__file__).parent


def _set(doc, path, value):
    """``doc`` with ``doc[path[0]][path[1]]... = value`` (a copy)."""
    doc = json.loads(json.dumps(doc))
    d = doc
    for k in path[:-1]:
        d = d[k]
    d[path[-1]] = value
    return doc


# (id, array ("" the group), change: (path, value) | raw text | callable(doc) -> doc, reason)
CASES = [
    ("object", "residuals", (["data_type"], "object"), r"'data_type' is 'object'"),
    ("object-O", "residuals", (["data_type"], "|O"), r"data_type"),
    ("int", "residuals", (["data_type"], "int64"), r"data_type"),
    ("complex", "residuals", (["data_type"], "complex128"), r"data_type"),
    ("string", "residuals", (["data_type"], "string"), r"data_type"),
    ("structured", "residuals", (["data_type"], {"name": "structured"}), r"data_type"),
    ("float32", "residuals", (["data_type"], "float32"), r"data_type"),
    ("overflow", "residuals", (["shape"], [2**62, 2, 1200]), r"has 4611686018427387904 runs"),
    ("negative", "residuals", (["shape"], [-2, 2, 1200]), r"has -2 runs"),
    ("float-dim", "residuals", (["shape"], [2.0, 2, 1200]), r"has 2\.0 runs"),
    ("bool-dim", "residuals", (["shape"], [True, 2, 1200]), r"has True runs"),
    ("not-multiple", "residuals", (["shape"], [3, 2, 1200]), r"not a multiple of 2"),
    ("samples", "residuals", (["shape"], [2, 2, 10**30]), r"'shape'"),
    ("two-d", "residuals", (["shape"], [2, 2400]), r"shape \[2, 2400\]"),
    ("no-shape", "residuals", (["shape"], None), r"shape None"),
    (
        "grid",
        "residuals",
        (["chunk_grid", "configuration", "chunk_shape"], [2**40, 1, 1200]),
        r"'chunk_grid'",
    ),
    ("zero-grid", "residuals", (["chunk_grid", "configuration", "chunk_shape"], [0, 1, 1200]), ""),
    ("no-crc", "residuals", lambda d: {**d, "codecs": d["codecs"][:-1]}, r"'codecs'"),
    ("evil-codec", "residuals", (["codecs", 1, "name"], "evil"), r"'codecs'"),
    ("fill", "residuals", (["fill_value"], 0.0), r"'fill_value'"),
    ("dims", "residuals", (["dimension_names"], ["a", "b", "c"]), r"'dimension_names'"),
    ("extra-key", "residuals", lambda d: {**d, "storage_transformers": [{"name": "x"}]}, ""),
    ("run-dtype", "run", (["data_type"], "float64"), r"run zarr.json field 'data_type'"),
    ("run-shape", "run", (["shape"], [2**70]), r"run has \d+ runs"),
    ("time-dtype", "time", (["data_type"], "object"), r"time zarr.json"),
    ("names-dtype", "residual", (["data_type"], "int8"), r"residual zarr.json"),
    ("group-attrs", "", (["attributes", "ehafdi", "estimator"], "OTHER"), r"'attributes'"),
    ("group-node", "", (["node_type"], "array"), r"'node_type'"),
    ("group-v2", "", (["zarr_format"], 2), r"'zarr_format'"),
    ("not-json", "residuals", "{not json", r"residuals zarr.json is not JSON"),
    ("truncated", "residuals", "HALF", r"not JSON"),
    ("empty", "residuals", "", r"not JSON"),
    ("list", "residuals", "[1, 2, 3]", r"is list, not an object"),
    ("group-truncated", "", "HALF", r"group zarr.json is not JSON"),
    ("deep", "residuals", "[" * 100_000, r"not JSON"),
    ("huge", "residuals", "BIG", r"zarr.json of \d+ bytes"),
    ("missing", "time", None, r"time/zarr.json is missing"),
]


def _fresh(root: Path):
    """A bank under ``root`` with one NF chunk of FAKEPOS (runs 0-1) on disk; its values."""
    sc = short_scenario()
    bank = ResidualBank(root, chunk_runs=2, storage="float64")
    ref = bank.residuals(sc, NF, 2, [PosResidual(sc)])
    (entry,) = [p for p in (root / "bank-v2").iterdir() if not p.name.startswith(".")]
    return sc, ref.values, entry


def forge(entry: Path, array: str, change) -> None:
    """Rewrite ``entry``'s ``array/zarr.json`` (the group's for ``""``) per ``change``."""
    path = entry / array / "zarr.json" if array else entry / "zarr.json"
    text = path.read_text()
    if change is None:
        path.unlink()
        return
    if isinstance(change, str):
        if change == "HALF":
            change = text[: len(text) // 2]
        elif change == "BIG":
            change = text[:-1] + " " * MAX_METADATA_BYTES + "}"
        path.write_text(change)
        return
    doc = json.loads(text)
    doc = change(doc) if callable(change) else _set(doc, *change)
    path.write_text(json.dumps(doc))


def snapshot(entry: Path) -> dict[str, bytes]:
    return {str(p.relative_to(entry)): p.read_bytes() for p in entry.rglob("*") if p.is_file()}


def restore(entry: Path, files: dict[str, bytes]) -> None:
    import shutil

    shutil.rmtree(entry, ignore_errors=True)
    for rel, data in files.items():
        p = entry / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(data)


@pytest.mark.parametrize("array, change, reason", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bank_rejects_and_rebuilds_hostile_metadata(tmp_path, array, change, reason, caplog):
    sc, ref, entry = _fresh(tmp_path)
    good = snapshot(entry)
    forge(entry, array, change)
    bank = ResidualBank(tmp_path, chunk_runs=2, storage="float64")
    with caplog.at_level(logging.WARNING, logger="ehafdi.bank"):
        got = bank.residuals(sc, NF, 2, [PosResidual(sc)])
    assert bank.computed_chunks == 1  # detected and rebuilt
    assert got.values.tobytes() == ref.tobytes()
    ((_key, why),) = bank.store.rejected
    assert re.search(reason, why), why
    assert "rejected" in caplog.text and why in caplog.text  # reported, with the reason
    assert snapshot(entry) == good  # the rebuilt entry is the original, file for file


def test_a_marker_of_other_runs_is_rejected(tmp_path):
    import zarr

    sc, ref, entry = _fresh(tmp_path)
    arr = zarr.open_array(str(entry / "run"), mode="r+")
    arr[0:2] = [5, 6]  # a valid chunk (CRC right) that does not hold chunk 0's runs
    bank = ResidualBank(tmp_path, chunk_runs=2, storage="float64")
    got = bank.residuals(sc, NF, 2, [PosResidual(sc)])
    assert bank.computed_chunks == 1 and got.values.tobytes() == ref.tobytes()
    assert "run marker does not hold" in bank.store.rejected[0][1]


CHILD = """
import sys
sys.path.insert(0, {here!r})
from pathlib import Path
from bank_fakes import PosResidual
from test_hostile_chunks import CASES, _fresh, forge, restore, snapshot
from ehafdi.bank import ResidualBank
from ehafdi.scenario import NF

sc, ref, entry = _fresh(Path({root!r}))
good = snapshot(entry)
for name, array, change, _ in CASES:
    restore(entry, good)
    forge(entry, array, change)
    got = ResidualBank({root!r}, chunk_runs=2, storage="float64").residuals(
        sc, NF, 2, [PosResidual(sc)])
    assert got.values.tobytes() == ref.tobytes(), name
    print("ok", name, flush=True)
"""


def test_hostile_metadata_does_not_crash_a_process(tmp_path):
    # in a child: a segfault would kill the test runner otherwise
    code = CHILD.format(here=str(HERE), root=str(tmp_path / "cache"))
    env = {**os.environ, "PYTHONFAULTHANDLER": "1"}
    r = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )
    assert r.returncode == 0, (r.returncode, r.stdout[-2000:], r.stderr[-4000:])
    assert r.stdout.split().count("ok") == len(CASES)
    assert "Traceback" not in r.stderr and "Fatal Python error" not in r.stderr


@pytest.mark.parametrize("twin", [False, True])
@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_the_metadata_the_store_expects_is_what_zarr_writes(twin, dtype):
    # the store compares every zarr.json with documents it writes out itself (no Zarr import on
    # a warm read); they must be exactly Zarr's own for the same arrays
    from ehafdi.bank.store import Layout, _expected_arrays, _zarr_expected_arrays

    lay = Layout(("Rx1", "Rp1", "K1"), ("V", "-", "-"), 12000, 1e-3, 0.0, dtype, 8, 3000, twin)
    assert _expected_arrays(lay) == _zarr_expected_arrays(lay)


@pytest.mark.parametrize("twin", [False, True])
@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_the_chunk_files_the_store_writes_are_what_zarr_writes(tmp_path, twin, dtype):
    # Entry.write encodes the chunk files itself (no Zarr on the write path); every file must be
    # the bytes Zarr writes for the same assignment into the same arrays, the edge chunk of a
    # run length that is not a multiple of the sample chunk included (Zarr pads it with NaN)
    import zarr

    from ehafdi.bank.store import Layout, ZarrStore

    lay = Layout(("Rx1", "Rp1", "K1"), ("V", "-", "-"), 7000, 1e-3, 0.0, dtype, 8, 3000, twin)
    rng = np.random.default_rng(5)
    values = (rng.standard_normal((8, 3, 7000)) * 1e-3).astype(dtype)
    values[2, 1, 100] = -0.0  # a signed zero and a NaN survive the codecs as they are
    values[3, 0, 6999] = np.nan
    ours = ZarrStore(tmp_path / "ours")
    entry = ours.create_entry("k", lay, {"what": "test"})
    entry = entry.write(1, values, range(8, 16))
    theirs = ZarrStore(tmp_path / "zarr")
    theirs.create_entry("k", lay, {"what": "test"})
    group = zarr.open_group(theirs.zstore, path="k", mode="r+")
    group["residuals"].resize((16, 3, 7000))
    group["run"].resize((16,))
    group["residuals"][8:16] = values
    if twin:
        group["nf_blocks"].resize((16, lay.sample_blocks))
        group["nf_blocks"][8:16] = np.zeros((8, lay.sample_blocks), dtype=np.int8)
    group["run"][8:16] = np.arange(8, 16)

    def files(store):
        root = Path(store.base) / "k"
        return {
            str(p.relative_to(root)): p.read_bytes()
            for p in sorted(root.rglob("*"))
            if p.is_file()
            and "/c/" in str(p.relative_to(root)).replace("\\", "/") + "/"
            and not str(p.relative_to(root)).startswith(("residual/", "time/"))
        }

    mine, zarrs = files(ours), files(theirs)
    assert len(mine) == 3 * 3 + 1 + twin  # 3 residuals × 3 time blocks, the marker, the flags
    assert mine == zarrs
    # and the store reads back what it was given, bit for bit
    back = ours.open_entry("k", lay, {"what": "test"})
    assert back.present() == {1}
    got = back.read([1], [0, 1, 2], slice(0, 7000))[1]
    assert got.tobytes() == values.tobytes()
