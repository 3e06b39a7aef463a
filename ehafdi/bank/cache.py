"""The residual bank's on-disk cache: keyed entries of checksummed, atomically written chunks.

Layout under the cache root::

    <root>/bank-v1/<entry key>/entry.json          what the entry holds (human-readable)
    <root>/bank-v1/<entry key>/c<index>.chunk      runs [index·chunk_runs, (index+1)·chunk_runs)

An entry key is the SHA-256 of everything that determines its numbers (see
:func:`ehafdi.bank.bank.entry_key`). A chunk file is::

    b"EHAFDI-CHUNK-1\\n" | uint32 header length | JSON header | payload (C-order array bytes)

The header carries the array's shape, dtype, signal names, time base, run indices and one CRC-32
per (run, signal) row of the payload (older chunks carry one CRC-32 or one SHA-256 of the whole
payload, still verified). A file whose magic, header or length does not match, or a row whose
checksum does not, is *corrupt*: it is deleted and recomputed, never used. A reader that wants
only some residuals reads and verifies only their rows (the others are skipped unread; they are
verified when a request wants them). The CRC detects every burst error up to 32 bits and any other corruption with
probability 1 − 2⁻³² (it guards against disk and write faults, not against an adversary), at
about twice SHA-256's speed on this project's machine (1.3 vs 0.57 GB/s, see
``docs/performance.md``). The payload is read row by row straight into the caller's array
(:meth:`ChunkStore.read_chunk` with a sink), not copied. Every write goes to a temporary file in
the same directory and is moved into place with :func:`os.replace` (atomic on POSIX and
Windows), so a killed build leaves finished chunks whole and no partial chunk under a chunk's
name.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import struct
import tempfile
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ehafdi.errors import BankError

__all__ = [
    "FORMAT_DIR",
    "Chunk",
    "ChunkHeader",
    "ChunkStore",
    "Sink",
    "default_cache_dir",
    "resolve_cache_dir",
]

FORMAT_DIR = "bank-v1"
MAGIC = b"EHAFDI-CHUNK-1\n"
_TMP_PREFIX = ".tmp-"


def default_cache_dir() -> Path:
    """``$EHAFDI_CACHE`` if set, else the platform's user cache directory for ``ehafdi``."""
    env = os.environ.get("EHAFDI_CACHE")
    if env:
        return Path(env).expanduser()
    import platformdirs

    return Path(platformdirs.user_cache_dir("ehafdi"))


def resolve_cache_dir(cache_dir: str | os.PathLike[str] | None) -> Path:
    """The cache root to use: the argument, else :func:`default_cache_dir`."""
    return Path(cache_dir).expanduser() if cache_dir is not None else default_cache_dir()


@dataclass(frozen=True)
class Chunk:
    """One chunk read back: ``values`` (runs, signals, samples) and its metadata."""

    values: np.ndarray
    names: tuple[str, ...]
    dt: float
    t0: float
    runs: tuple[int, ...]


class ChunkStore:
    """Read and write checksummed chunks under ``root/bank-v1``.

    Parameters
    ----------
    root
        The cache root directory (created on first write).
    """

    def __init__(self, root: str | os.PathLike[str]) -> None:
        self.root = Path(root)
        self.base = self.root / FORMAT_DIR

    # paths --------------------------------------------------------------------------------------
    def entry_dir(self, key: str) -> Path:
        """The directory of one entry."""
        return self.base / key

    def chunk_path(self, key: str, index: int) -> Path:
        """The file of chunk ``index`` of entry ``key``."""
        return self.entry_dir(key) / f"c{index:06d}.chunk"

    # writability --------------------------------------------------------------------------------
    def ensure_writable(self) -> None:
        """Create the cache directory and prove it writable, or raise :class:`BankError`.

        Leaves nothing behind when it fails (the probe file is removed either way).
        """
        try:
            self.base.mkdir(parents=True, exist_ok=True)
            fd, probe = tempfile.mkstemp(prefix=_TMP_PREFIX, dir=self.base)
            os.close(fd)
            os.unlink(probe)
        except OSError as exc:
            reason = exc.strerror or type(exc).__name__
            raise BankError(
                f"cache directory {self.root} is not writable ({reason}); choose another with "
                f"--cache-dir or EHAFDI_CACHE"
            ) from None

    # entries ------------------------------------------------------------------------------------
    def write_entry_info(self, key: str, info: dict[str, Any]) -> None:
        """Write ``entry.json`` (atomically) describing an entry."""
        d = self.entry_dir(key)
        d.mkdir(parents=True, exist_ok=True)
        self._atomic_write(d / "entry.json", json.dumps(info, indent=1, sort_keys=True).encode())

    # chunks -------------------------------------------------------------------------------------
    def write_chunk(
        self,
        key: str,
        index: int,
        values: np.ndarray,
        names: tuple[str, ...],
        dt: float,
        t0: float,
        runs: tuple[int, ...],
    ) -> Path:
        """Write one chunk atomically; ``values`` has shape (len(runs), len(names), samples)."""
        arr = np.ascontiguousarray(values)
        if arr.ndim != 3 or arr.shape[0] != len(runs) or arr.shape[1] != len(names):
            raise BankError(
                f"chunk {index} of entry {key[:12]}: values of shape {arr.shape} do not match "
                f"{len(runs)} runs × {len(names)} signals"
            )
        payload = memoryview(arr).cast("B")  # the array's bytes, not a copy
        # one CRC per (run, signal) row, in file order: a reader that wants some rows reads and
        # verifies only those
        rows = arr.reshape(arr.shape[0] * arr.shape[1], arr.shape[2])
        header = {
            "shape": list(arr.shape),
            "dtype": arr.dtype.str,
            "names": list(names),
            "dt": float(dt),
            "t0": float(t0),
            "runs": [int(r) for r in runs],
            "crc32_rows": [zlib.crc32(memoryview(row).cast("B")) for row in rows],
        }
        hb = json.dumps(header, sort_keys=True).encode()
        path = self.chunk_path(key, index)
        path.parent.mkdir(parents=True, exist_ok=True)
        self._atomic_write(path, MAGIC + struct.pack("<I", len(hb)) + hb, payload)
        return path

    def read_chunk(self, key: str, index: int, sink: Sink | None = None) -> Chunk | None:
        """The chunk, or ``None`` when it is missing or corrupt (a corrupt file is deleted).

        Without ``sink`` the payload is read with ``readinto`` into a fresh array of the
        header's shape and dtype (one copy, from the OS into the result). With ``sink``,
        ``sink(header)`` gets the :class:`ChunkHeader` and returns, per run of the chunk,
        ``None`` (not wanted) or a writable float64 array ``(signals, samples)`` with
        C-contiguous rows; each (run, signal) row of the payload is then read straight into it
        (widened when stored as float32) and the returned chunk's ``values`` has zero runs. A
        sink that returns ``None`` declines the chunk (``None`` is returned, the file kept).
        Either way the checksum is verified over every payload byte before the chunk is
        returned; after a ``None`` the sink's arrays may hold part of a corrupt payload.
        """
        path = self.chunk_path(key, index)
        try:
            with open(path, "rb") as f:
                chunk = _read_verified(f, os.fstat(f.fileno()).st_size, sink)
        except _Declined:
            return None
        except (FileNotFoundError, NotADirectoryError):
            return None
        except OSError as exc:
            raise BankError(f"cannot read cache chunk {path}: {exc.strerror}") from None
        if chunk is None:
            # corrupt or partial: never used; removed so it is recomputed
            with contextlib.suppress(OSError):
                path.unlink()
        return chunk

    # info / clear -------------------------------------------------------------------------------
    def info(self) -> dict[str, Any]:
        """Entries, chunk counts and sizes under the root (nothing is modified)."""
        entries = []
        total = 0
        if self.base.is_dir():
            for d in sorted(p for p in self.base.iterdir() if p.is_dir()):
                chunks = sorted(d.glob("c*.chunk"))
                size = sum(p.stat().st_size for p in d.iterdir() if p.is_file())
                total += size
                try:
                    meta = json.loads((d / "entry.json").read_text())
                except (OSError, ValueError):
                    meta = {}
                entries.append(
                    {
                        "key": d.name,
                        "chunks": len(chunks),
                        "bytes": size,
                        "case": meta.get("case"),
                        "seed": meta.get("seed"),
                        "estimator": meta.get("estimator"),
                        "residuals": meta.get("residuals"),
                        "chunk_runs": meta.get("chunk_runs"),
                        "storage": meta.get("storage", "float64"),  # float64 before the setting
                    }
                )
        return {"path": str(self.root), "entries": entries, "bytes": total}

    def clear(self) -> int:
        """Remove every entry (only ehafdi's own ``bank-v1`` directory); returns bytes freed."""
        freed = self.info()["bytes"]
        if self.base.exists():
            try:
                shutil.rmtree(self.base)
            except OSError as exc:
                raise BankError(f"cannot clear cache {self.base}: {exc.strerror}") from None
        return int(freed)

    # internals ----------------------------------------------------------------------------------
    @staticmethod
    def _atomic_write(path: Path, *parts: bytes | memoryview) -> None:
        # temp file in the same directory, fsync, then os.replace: readers see old or new, never half
        fd, tmp = tempfile.mkstemp(prefix=_TMP_PREFIX, dir=path.parent)
        try:
            with os.fdopen(fd, "wb") as f:
                for data in parts:
                    f.write(data)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        except BaseException as exc:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            if isinstance(exc, OSError):
                raise BankError(f"cannot write cache file {path}: {exc.strerror}") from None
            raise


class _Declined(Exception):
    """A sink did not want the chunk."""


Sink = Callable[["ChunkHeader"], "list[np.ndarray | None] | None"]
"""Where :meth:`ChunkStore.read_chunk` puts a chunk's runs (see there)."""


@dataclass(frozen=True)
class ChunkHeader:
    """What a chunk file says it holds: payload ``shape`` (runs, signals, samples) and dtype."""

    shape: tuple[int, int, int]
    dtype: np.dtype
    names: tuple[str, ...]
    dt: float
    t0: float
    runs: tuple[int, ...]
    crc32: int | None = None  # of the whole payload (chunks without per-row CRCs)


def _read_rows(f: Any, head: ChunkHeader, targets: list[Any], row_crcs: list[int] | None) -> bool:
    """Read the payload row by row ((run, signal) = file order) into the targets; verify.

    With ``row_crcs`` (one CRC per row) a row nobody wants is skipped unread and unverified
    (it is not used; a request that wants it verifies it then) and every row read is checked
    against its own CRC. Without (chunks with one ``crc32`` of the whole payload) every row is
    read and the CRC chained over them, which equals the CRC of the whole payload.
    """
    crc = 0
    scratch = np.empty(head.shape[2], dtype=head.dtype)
    raw = memoryview(scratch).cast("B")
    n_sig = head.shape[1]
    if row_crcs is not None and len(row_crcs) != head.shape[0] * n_sig:
        return False
    for r in range(head.shape[0]):
        tgt = targets[r]
        for s in range(n_sig):
            row = tgt[s] if tgt is not None else None
            if row is None and row_crcs is not None:
                f.seek(len(raw), os.SEEK_CUR)
                continue
            if row is not None and row.dtype == head.dtype and row.flags.c_contiguous:
                buf = memoryview(row).cast("B")  # straight into the caller's array
            else:
                buf = raw
            if f.readinto(buf) != len(buf):
                return False
            if row_crcs is not None:
                if zlib.crc32(buf) != int(row_crcs[r * n_sig + s]):
                    return False
            else:
                crc = zlib.crc32(buf, crc)
            if row is not None and buf is raw:
                row[...] = scratch  # float32 → float64 (exact), or a strided target
    return row_crcs is not None or crc == head.crc32


def _read_verified(f: Any, size: int, sink: Sink | None = None) -> Chunk | None:
    """Parse and verify a chunk file open at offset 0 (``size`` bytes); ``None`` on any mismatch."""
    n = len(MAGIC)
    lead = f.read(n + 4)
    if len(lead) < n + 4 or lead[:n] != MAGIC:
        return None
    (hlen,) = struct.unpack("<I", lead[n:])
    start = n + 4 + hlen
    if start > size:
        return None
    try:
        header = json.loads(f.read(hlen))
        shape = tuple(int(s) for s in header["shape"])
        dtype = np.dtype(header["dtype"])
        names = tuple(header["names"])
        runs = tuple(int(r) for r in header["runs"])
        if len(shape) != 3 or shape[0] != len(runs) or shape[1] != len(names):
            return None
        if size - start != int(np.prod(shape)) * dtype.itemsize:
            return None
        whole = int(header["crc32"]) if "crc32" in header else None
        head = ChunkHeader(
            shape, dtype, names, float(header["dt"]), float(header["t0"]), runs, whole
        )
        row_crcs = header.get("crc32_rows")
        if row_crcs is not None and (
            not isinstance(row_crcs, list) or len(row_crcs) != shape[0] * shape[1]
        ):
            return None
        if sink is not None and (row_crcs is not None or whole is not None):
            targets = sink(head)
            if targets is None:
                raise _Declined
            if not _read_rows(f, head, targets, row_crcs) or f.read(1):
                return None
            return Chunk(np.empty((0, *shape[1:]), dtype), names, head.dt, head.t0, runs)
        values = np.empty(shape, dtype=dtype)
        buf = memoryview(values).cast("B")
        if f.readinto(buf) != len(buf) or f.read(1):
            return None  # the file changed under us: shorter or longer than its header says
        if row_crcs is not None:
            flat = values.reshape(shape[0] * shape[1], shape[2])
            if any(
                zlib.crc32(memoryview(row).cast("B")) != int(c)
                for row, c in zip(flat, row_crcs, strict=True)
            ):
                return None
        elif whole is not None:
            if zlib.crc32(buf) != whole:
                return None
        elif hashlib.sha256(buf).hexdigest() != header["sha256"]:  # chunks from before the CRC
            return None
        values.setflags(write=False)
        if sink is not None:  # a SHA-256 chunk, verified whole: copied into the sink's arrays
            targets = sink(head)
            if targets is None:
                raise _Declined
            for r, tgt in enumerate(targets):
                if tgt is not None:
                    tgt[...] = values[r]
            return Chunk(np.empty((0, *shape[1:]), dtype), names, head.dt, head.t0, runs)
        return Chunk(values, names, head.dt, head.t0, runs)
    except (ValueError, KeyError, TypeError, UnicodeDecodeError):
        return None
