"""Chunks from local workers through shared memory (``ehafdi.bank.transfer``).

What a worker hands over in a file must be what it would have sent through the pipe, bit for bit;
the file must be gone once received, the folder once the bank call ends (whatever is left in it),
and a folder a killed process left must be removed by the next one. Without usable shared memory
the worker falls back to the pipe. (A 2-worker pool through the bank, every chunk in shared
memory and nothing left: ``test_bank.py::test_process_pool_gives_the_same_bits``.) The twin
entries' comparison with NF's blocks, rewritten on views, is held to the bit semantics it had:
-0.0 is not 0.0, a NaN equals the same NaN.
"""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
from bank_fakes import CurrentResidual, PosResidual, short_scenario

from ehafdi.bank import transfer as tr
from ehafdi.bank.compute import compute_stored
from ehafdi.scenario import NF, FaultCase


@pytest.fixture(scope="module")
def sc():
    return short_scenario()


def _bits(a: np.ndarray) -> bytes:
    return a.dtype.str.encode() + repr(a.shape).encode() + a.tobytes()


def _parts(sc):
    return (
        (NF, (PosResidual(sc), CurrentResidual(sc))),
        (FaultCase("F1", 0.05), (PosResidual(sc),)),
    )


@pytest.mark.parametrize("storage", ["float32", "float64"])
def test_a_shared_chunk_is_the_stored_chunk_and_its_file_goes_on_receipt(tmp_path, sc, storage):
    drop = tr.Drop(tmp_path)
    assert drop.path is not None and os.path.dirname(drop.path) == str(tmp_path)
    ref = compute_stored(sc, (2, 3), _parts(sc), storage)
    sent = tr.compute_shared(drop.path, sc, (2, 3), _parts(sc), storage)
    assert isinstance(sent, tr.SharedChunk) and os.path.isfile(sent.path)
    got = tr.receive(sent)
    assert not os.path.exists(sent.path)  # unlinked at once: the mapping holds the pages
    assert len(got) == len(ref)
    for row, rrow in zip(got, ref, strict=True):
        for (names, values, dt, t0), (rn, rv, rdt, rt0) in zip(row, rrow, strict=True):
            assert (names, dt, t0) == (rn, rdt, rt0)
            assert _bits(values) == _bits(rv)
            assert not values.flags.writeable
            assert values.ctypes.data % 64 == 0  # each array on a cache line of the mapping
    drop.close()
    assert not os.path.exists(tmp_path / os.path.basename(sent.path))
    assert list(tmp_path.iterdir()) == []


def test_without_shared_memory_the_worker_returns_its_arrays(tmp_path, sc, monkeypatch):
    ref = compute_stored(sc, (0, 1), _parts(sc), "float32")

    def same(out):
        assert isinstance(out, list)
        assert [_bits(v) for r in out for _, v, _, _ in r] == [
            _bits(v) for r in ref for _, v, _, _ in r
        ]

    same(tr.compute_shared(None, sc, (0, 1), _parts(sc), "float32"))  # no drop
    same(tr.compute_shared(str(tmp_path / "gone"), sc, (0, 1), _parts(sc), "float32"))
    assert tr.receive(ref) is ref  # a pipe result passes through
    # a full tmpfs fails the write with ENOSPC: the pipe then, and no file left behind
    real = os.fdopen

    class Full:
        def __init__(self, fd, *a, **k):
            self.f = real(fd, *a, **k)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.f.close()

        def seek(self, off):
            return self.f.seek(off)

        def write(self, data):
            raise OSError(28, "No space left on device")

        def truncate(self, n):
            return self.f.truncate(n)

    monkeypatch.setattr(tr.os, "fdopen", Full)
    (tmp_path / "shm").mkdir()
    drop = tr.Drop(tmp_path / "shm")
    same(tr.compute_shared(drop.path, sc, (0, 1), _parts(sc), "float32"))
    assert os.listdir(drop.path) == []
    drop.close()
    # no folder for a drop where there is no writable root
    assert tr.Drop(tmp_path / "missing").path is None


def test_a_dead_process_drop_is_removed_and_a_live_one_kept(tmp_path):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)  # fmt: skip
    gone = tmp_path / f"ehafdi-bank-{int(dead.stdout)}-abc"
    live = tmp_path / f"ehafdi-bank-{os.getppid()}-def"  # the parent of pytest: alive
    other = tmp_path / "ehafdi-bank-notapid-x"
    for d in (gone, live, other):
        d.mkdir()
        (d / "x.chunk").write_bytes(b"left")
    drop = tr.Drop(tmp_path)
    assert not gone.exists() and live.exists() and other.exists()
    assert os.path.basename(drop.path).startswith(f"ehafdi-bank-{os.getpid()}-")
    drop.close()


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_a_twin_block_is_nf_s_only_when_every_bit_is(tmp_path, dtype):
    from ehafdi.bank.store import Layout, ZarrStore

    lay = Layout(("Ra", "Rb"), ("-", "-"), 900, 1e-3, 0.0, dtype, 2, 300, True)
    rng = np.random.default_rng(3)
    nf = rng.standard_normal((2, 2, 900)).astype(dtype)
    nf[0, 0, 10] = 0.0
    nf[1, 1, 350] = np.nan
    values = nf.copy()
    values[0, 0, 10] = -0.0  # block 0: == says equal, the bits do not
    values[1, 1, 700] += 1  # block 2 differs; block 1 shares its NaN with NF: the same bits
    entry = ZarrStore(tmp_path).create_entry("k", lay, {"what": "test"})
    new = entry.write(0, values, range(2), nf=nf)
    assert new.last_shared == (1,)
    written = sorted(p.relative_to(tmp_path / "bank-v2" / "k" / "residuals" / "c").as_posix()
                     for p in (tmp_path / "bank-v2" / "k" / "residuals" / "c").rglob("*")
                     if p.is_file())  # fmt: skip
    assert written == ["0/0/0", "0/0/2", "0/1/0", "0/1/2"]  # block 1 lives in NF's entry
