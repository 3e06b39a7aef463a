"""Chunk files whose header is valid JSON with valid CRCs but hostile fields: never trusted.

Every case starts from a chunk the bank wrote (2 runs × 2 residuals × 1200 float64 samples) and
rewrites its header — a dtype the bank never writes (object, structured, integer, string), a
shape whose product overflows int64 or does not match the payload, negative, zero or huge
dimensions, a header length past the end of the file, runs of another chunk — with CRCs that
are valid for the payload as the forged header describes it. The store must reject each one
(deleted, reason recorded and logged), the bank must rebuild it with the original bits, and a
child process doing all of this must exit 0: before the header was validated, the object dtype
made ``ehafdi dmatrix`` segfault (the payload's bytes used as object pointers).
"""

from __future__ import annotations

import json
import logging
import os
import struct
import subprocess
import sys
import textwrap
import zlib
from pathlib import Path

import numpy as np
import pytest
from bank_fakes import PosResidual, short_scenario

from ehafdi.bank import ChunkStore, ResidualBank
from ehafdi.bank.cache import MAGIC, Expected
from ehafdi.scenario import NF

HERE = Path(__file__).parent
N_SAMPLES = 1200  # short_scenario: 1.2 s at the 1 kHz output rate

# (id, header fields replaced, the reason the store must give)
CASES = [
    ("object", {"dtype": "|O"}, r"dtype '\|O', expected one of"),
    ("object-native", {"dtype": "O"}, r"dtype 'O'"),
    ("structured-list", {"dtype": [["a", "<f8"], ["b", "<f8"]]}, r"dtype \[\['a'"),
    ("structured-str", {"dtype": "<f8,<f8"}, r"dtype '<f8,<f8'"),
    ("void", {"dtype": "|V8"}, r"dtype '\|V8'"),
    ("int", {"dtype": "<i8"}, r"dtype '<i8'"),
    ("unicode", {"dtype": "<U2"}, r"dtype '<U2'"),
    ("bytes", {"dtype": "|S8"}, r"dtype '\|S8'"),
    ("datetime", {"dtype": "<M8[s]"}, r"dtype '<M8\[s\]'"),
    ("complex", {"dtype": "<c16"}, r"dtype '<c16'"),
    ("dtype-number", {"dtype": 8}, r"dtype 8"),
    # 2·2·(2⁶² + 1200) wraps to 4800 in int64: the old length check passed it
    ("overflow", {"shape": [2, 2, 2**62 + N_SAMPLES]}, r"shape\[2\] is 4611686018427389104"),
    ("overflow-product", {"shape": [2**31, 2**31, 2**2]}, r"shape\[0\] is 2147483648"),
    ("huge", {"shape": [2, 2, 10**30]}, r"shape\[2\] is 10{30}"),
    ("negative", {"shape": [2, 2, -N_SAMPLES]}, r"shape\[2\] is -1200, expected 1\.\."),
    ("negative-pair", {"shape": [-2, -2, N_SAMPLES]}, r"shape\[0\] is -2"),
    ("zero", {"shape": [0, 2, N_SAMPLES]}, r"shape\[0\] is 0"),
    ("float-dim", {"shape": [2, 2, 1200.0]}, r"shape\[2\] is 1200\.0, expected an integer"),
    ("bool-dim", {"shape": [True, 2, 2400]}, r"shape\[0\] is True, expected an integer"),
    ("mismatch", {"shape": [2, 2, N_SAMPLES - 1]}, r"is 38368 bytes, the payload 38400"),
    ("two-d", {"shape": [4, N_SAMPLES]}, r"shape \[4, 1200\], expected \[runs, signals"),
    ("four-d", {"shape": [2, 2, 2, 600]}, r"shape \[2, 2, 2, 600\]"),
    ("other-runs", {"runs": [2, 3]}, r"runs \[2, 3\], expected chunk 0's 0\.\.1"),
    ("negative-run", {"runs": [-1, 0]}, r"runs\[0\] is -1"),
    ("dup-names", {"names": ["Ra", "Ra"]}, r"names \['Ra', 'Ra'\], expected 2 distinct"),
    ("name-number", {"names": ["Ra", 3]}, r"expected 2 distinct names"),
    ("dt-nan", {"dt": float("nan")}, r"dt is nan, expected a finite number"),
    ("dt-zero", {"dt": 0.0}, r"dt is 0\.0, expected a positive period"),
    ("dt-string", {"dt": "0.001"}, r"dt is '0\.001'"),
    ("t0-inf", {"t0": float("inf")}, r"t0 is inf"),
    ("crc-count", {"crc32_rows": [0]}, r"crc32_rows is not a list of 4 checksums"),
    ("crc-negative", {"crc32_rows": [-1, 0, 0, 0]}, r"crc32_rows\[\] is -1"),
    ("no-shape", {"shape": None}, r"shape None"),
    ("not-object", "[1, 2, 3]", r"header is list, expected a JSON object"),
    ("not-json", "{not json", r"header is not JSON"),
    ("past-the-end", 0xFFFFFFFF, r"header of 4294967295 bytes past the end"),
    ("just-past", "SIZE", r"past the end of the"),
]


def _fresh(root: Path):
    """A bank under ``root`` with one NF chunk of FAKEPOS (runs 0-1) on disk; its values."""
    sc = short_scenario()
    bank = ResidualBank(root, chunk_runs=2)
    ref = bank.residuals(sc, NF, 2, [PosResidual(sc)])
    (path,) = root.rglob("*.chunk")
    return sc, ref.values, path


def forge(path: Path, change) -> None:
    """Rewrite ``path``'s header per ``change`` (a dict of fields, raw header text, or a length).

    CRCs stay valid: per-row CRC-32s over the payload split into the forged shape's rows where
    that split exists (else the original rows'), and a whole-payload CRC-32 besides.
    """
    data = path.read_bytes()
    n = len(MAGIC)
    (hlen,) = struct.unpack("<I", data[n : n + 4])
    header = json.loads(data[n + 4 : n + 4 + hlen])
    payload = data[n + 4 + hlen :]
    if isinstance(change, int):  # a header length past the file
        path.write_bytes(MAGIC + struct.pack("<I", change) + data[n + 4 :])
        return
    if change == "SIZE":
        path.write_bytes(MAGIC + struct.pack("<I", len(data)) + data[n + 4 :])
        return
    if isinstance(change, str):
        hb = change.encode()
    else:
        header.update(change)
        shape = header.get("shape")
        if isinstance(shape, list) and len(shape) == 3:
            try:
                rows = int(shape[0]) * int(shape[1])
            except (TypeError, ValueError):
                rows = 0
            if 0 < rows <= 64 and len(payload) % rows == 0:
                step = len(payload) // rows
                header["crc32_rows"] = change.get(
                    "crc32_rows",
                    [zlib.crc32(payload[i * step : (i + 1) * step]) for i in range(rows)],
                )
        header["crc32"] = zlib.crc32(payload)
        hb = json.dumps(header).encode()
    path.write_bytes(MAGIC + struct.pack("<I", len(hb)) + hb + payload)


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    root = tmp_path_factory.mktemp("bank")
    sc, ref, path = _fresh(root)
    return root, sc, ref, path, path.read_bytes()


@pytest.mark.parametrize("change, reason", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_store_rejects_hostile_header(built, change, reason, caplog):
    root, _sc, _ref, path, good = built
    path.write_bytes(good)
    forge(path, change)
    store = ChunkStore(root)
    called = []
    with caplog.at_level(logging.WARNING, logger="ehafdi.bank"):
        got = store.read_chunk(path.parent.name, 0, lambda head: called.append(head))
    assert got is None and not path.exists()  # rejected and deleted
    assert called == []  # the sink never saw the header: no array was sized from it
    ((where, why),) = store.rejected
    assert where == path
    import re

    assert re.search(reason, why), why
    assert "rejected" in caplog.text and why in caplog.text  # reported, with the reason
    # and without a sink (the plain read) it is rejected the same way
    path.write_bytes(good)
    forge(path, change)
    assert ChunkStore(root).read_chunk(path.parent.name, 0) is None and not path.exists()


def test_a_consistent_chunk_of_the_wrong_time_base_is_rejected(built):
    # a header that agrees with its payload (1199 samples, CRCs right) but not with the entry
    root, _sc, _ref, path, good = built
    n = len(MAGIC)
    (hlen,) = struct.unpack("<I", good[n : n + 4])
    header = json.loads(good[n + 4 : n + 4 + hlen])
    values = np.frombuffer(good[n + 4 + hlen :], dtype="<f8").reshape(2, 2, N_SAMPLES)
    short = np.ascontiguousarray(values[..., :-1])
    header.update(shape=[2, 2, N_SAMPLES - 1])
    header["crc32_rows"] = [zlib.crc32(r.tobytes()) for r in short.reshape(4, -1)]
    hb = json.dumps(header).encode()
    path.write_bytes(MAGIC + struct.pack("<I", len(hb)) + hb + short.tobytes())
    store = ChunkStore(root)
    assert store.read_chunk(path.parent.name, 0) is not None  # structurally sound
    exp = Expected(names=("Ra", "Rb"), n_samples=N_SAMPLES, dt=header["dt"], t0=0.0)
    assert store.read_chunk(path.parent.name, 0, expect=exp) is None and not path.exists()
    assert "1199 samples per row, expected 1200" in store.rejected[-1][1]
    for field, value, needle in [
        ("names", ("Ra", "Rc"), "names ['Ra', 'Rb'], expected ['Ra', 'Rc']"),
        ("dt", 2 * header["dt"], "dt 0.001, expected 0.002"),
        ("t0", 0.5, "t0 0.0, expected 0.5"),
    ]:
        path.write_bytes(good)
        bad = Expected(**{**exp.__dict__, "n_samples": N_SAMPLES, field: value})
        assert store.read_chunk(path.parent.name, 0, expect=bad) is None
        assert needle in store.rejected[-1][1]
    path.write_bytes(good)
    assert store.read_chunk(path.parent.name, 0, expect=exp) is not None  # the real one passes


def test_bank_rebuilds_every_hostile_chunk_with_the_same_bits(tmp_path, caplog):
    sc, ref, path = _fresh(tmp_path)
    good = path.read_bytes()
    cases = [*CASES, ("wrong-time-base", {"shape": [2, 2, 600]}, "")]
    for name, change, _ in cases:
        path.write_bytes(good)
        forge(path, change)
        bank = ResidualBank(tmp_path, chunk_runs=2)
        with caplog.at_level(logging.WARNING, logger="ehafdi.bank"):
            got = bank.residuals(sc, NF, 2, [PosResidual(sc)])
        assert bank.computed_chunks == 1, name  # detected and rebuilt
        assert got.values.tobytes() == ref.tobytes(), name
        assert path.read_bytes() == good, name  # the rebuilt chunk is the original, byte for byte
        assert "rejected" in caplog.text, name
        caplog.clear()


CHILD = """
import sys
sys.path.insert(0, {here!r})
from pathlib import Path
from bank_fakes import PosResidual
from test_hostile_chunks import CASES, _fresh, forge
from ehafdi.bank import ResidualBank
from ehafdi.scenario import NF

sc, ref, path = _fresh(Path({root!r}))
good = path.read_bytes()
for name, change, _ in CASES:
    path.write_bytes(good)
    forge(path, change)
    got = ResidualBank({root!r}, chunk_runs=2).residuals(sc, NF, 2, [PosResidual(sc)])
    assert got.values.tobytes() == ref.tobytes(), name
    print("ok", name, flush=True)
"""


def test_hostile_chunks_do_not_crash_a_process(tmp_path):
    # in a child: a segfault (what an object dtype did) would kill the test runner otherwise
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
