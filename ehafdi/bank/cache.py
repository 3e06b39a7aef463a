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
verified when a request wants them). Every header field is untrusted input: before any byte of
the payload is read, the dtype must be one the bank writes (float64 or float32, either byte
order), the shape three positive integers whose product (in Python integers: no overflow) times
the item size is exactly the payload's length, the header length within the file, the runs the
consecutive block chunk ``index`` holds, the names distinct strings, ``dt`` and ``t0`` finite
(:func:`parse_header`); a caller may also require the names and time base it expects
(:class:`Expected`). A chunk that fails is *rejected*: deleted, logged on the ``ehafdi.bank``
logger (one warning line with the reason) and recomputed. The CRC detects every burst error up to 32 bits and any other corruption with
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
import logging
import math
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
    "DTYPES",
    "FORMAT_DIR",
    "MAX_HEADER_BYTES",
    "Chunk",
    "ChunkHeader",
    "ChunkStore",
    "CorruptChunk",
    "Expected",
    "Sink",
    "default_cache_dir",
    "parse_header",
    "resolve_cache_dir",
]

FORMAT_DIR = "bank-v1"
MAGIC = b"EHAFDI-CHUNK-1\n"
_TMP_PREFIX = ".tmp-"
DTYPES = ("<f8", "<f4", ">f8", ">f4")
"""The payload dtypes a chunk may declare: what the bank writes (float64 or float32 storage, in
the writer's byte order); anything else (object, structured, integer, string) is rejected."""
MAX_HEADER_BYTES = 1 << 24
"""Largest header read (16 MiB; a chunk of 8 runs × 10 residuals needs about 1 KiB)."""

log = logging.getLogger("ehafdi.bank")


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
        self.rejected: list[tuple[Path, str]] = []  # (chunk file, why), in the order seen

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

    def read_chunk(
        self,
        key: str,
        index: int,
        sink: Sink | None = None,
        expect: Expected | None = None,
    ) -> Chunk | None:
        """The chunk, or ``None`` when it is missing or rejected (a rejected file is deleted).

        Without ``sink`` the payload is read with ``readinto`` into a fresh array of the
        header's shape and dtype (one copy, from the OS into the result). With ``sink``,
        ``sink(header)`` gets the :class:`ChunkHeader` and returns, per run of the chunk,
        ``None`` (not wanted) or a writable float64 array ``(signals, samples)`` with
        C-contiguous rows; each (run, signal) row of the payload is then read straight into it
        (widened when stored as float32) and the returned chunk's ``values`` has zero runs. A
        sink that returns ``None`` declines the chunk (``None`` is returned, the file kept).
        Either way the checksum is verified over every payload byte before the chunk is
        returned; after a ``None`` the sink's arrays may hold part of a corrupt payload.

        The header is validated (:func:`parse_header`, and against ``expect`` when given)
        before the sink is called or any payload byte is read. Every rejection is logged on the
        ``ehafdi.bank`` logger and appended to :attr:`rejected` as ``(path, reason)``.
        """
        path = self.chunk_path(key, index)
        try:
            with open(path, "rb") as f:
                chunk = _read_verified(f, os.fstat(f.fileno()).st_size, sink, index, expect)
        except _Declined:
            return None
        except (FileNotFoundError, NotADirectoryError):
            return None
        except CorruptChunk as exc:
            # corrupt, partial or hostile: never used; removed so that it is recomputed
            self.rejected.append((path, str(exc)))
            log.warning("cache chunk %s rejected (%s); it will be recomputed", path, exc)
            with contextlib.suppress(OSError):
                path.unlink()
            return None
        except OSError as exc:
            raise BankError(f"cannot read cache chunk {path}: {exc.strerror}") from None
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


class CorruptChunk(Exception):
    """A chunk file that must not be used; the message says why (what field, what was expected)."""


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
    crc32_rows: tuple[int, ...] | None = None  # one per (run, signal) row, in file order
    sha256: str | None = None  # of the whole payload (chunks from before the CRC)


@dataclass(frozen=True)
class Expected:
    """What the reader knows a chunk must hold (``None``: not checked).

    ``names`` the residual names in order, ``n_samples`` the samples per row, ``dt`` the sample
    period (equal to a relative 1e-9: two ways of computing one period, ``q / rate`` and
    ``q · (1 / rate)``, differ by a few ulp), ``t0`` the first sample's time (same tolerance,
    absolute in units of ``dt``).
    """

    names: tuple[str, ...] | None = None
    n_samples: int | None = None
    dt: float | None = None
    t0: float | None = None


def _int(value: Any, what: str, lo: int, hi: int) -> int:
    # a JSON integer (not a bool, not a float, not a string) in [lo, hi]
    if isinstance(value, bool) or not isinstance(value, int):
        raise CorruptChunk(f"{what} is {_short(value)}, expected an integer")
    if not lo <= value <= hi:
        raise CorruptChunk(f"{what} is {value}, expected {lo}..{hi}")
    return value


def _float(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise CorruptChunk(f"{what} is {_short(value)}, expected a finite number")
    return float(value)


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def parse_header(
    header: Any, payload_bytes: int, index: int | None = None, expect: Expected | None = None
) -> ChunkHeader:
    """Validate a chunk header read from disk; nothing in it is trusted.

    Parameters
    ----------
    header
        The decoded JSON header.
    payload_bytes
        Bytes of the file after the header (what the shape and dtype must account for exactly).
    index
        The chunk's index: its runs must be ``index·n .. index·n + n - 1`` with ``n`` runs
        (the bank's aligned chunks); ``None`` skips the check.
    expect
        Names and time base the reader requires (``None``: not checked).

    Returns
    -------
    ChunkHeader
        Shape, dtype (one of :data:`DTYPES`), names, dt, t0, runs and checksums.

    Raises
    ------
    CorruptChunk
        Naming the first field that is wrong and what was expected.
    """
    if not isinstance(header, dict):
        raise CorruptChunk(f"header is {type(header).__name__}, expected a JSON object")
    missing = [k for k in ("shape", "dtype", "names", "dt", "t0", "runs") if k not in header]
    if missing:
        raise CorruptChunk(f"header lacks {', '.join(missing)}")
    dtype_s = header["dtype"]
    # whitelisted before np.dtype sees it: an object dtype ("|O") would make the payload's bytes
    # pointers, a structured one fields; only the floats the bank writes are read
    if not isinstance(dtype_s, str) or dtype_s not in DTYPES:
        raise CorruptChunk(f"dtype {_short(dtype_s)}, expected one of {', '.join(DTYPES)}")
    dtype = np.dtype(dtype_s)
    shape_v = header["shape"]
    if not isinstance(shape_v, list) or len(shape_v) != 3:
        raise CorruptChunk(f"shape {_short(shape_v)}, expected [runs, signals, samples]")
    # each dimension ≥ 1 and at most the payload's item count (a larger one cannot fit); the
    # product is taken in Python integers, which do not overflow
    most = max(1, payload_bytes // dtype.itemsize)
    shape = tuple(_int(d, f"shape[{i}]", 1, most) for i, d in enumerate(shape_v))
    if math.prod(shape) * dtype.itemsize != payload_bytes:
        raise CorruptChunk(
            f"shape {list(shape)} of {dtype_s} is {math.prod(shape) * dtype.itemsize} bytes, "
            f"the payload {payload_bytes}"
        )
    names_v = header["names"]
    if (
        not isinstance(names_v, list)
        or len(names_v) != shape[1]
        or not all(isinstance(n, str) and n for n in names_v)
        or len(set(names_v)) != len(names_v)
    ):
        raise CorruptChunk(f"names {_short(names_v)}, expected {shape[1]} distinct names")
    runs_v = header["runs"]
    if not isinstance(runs_v, list) or len(runs_v) != shape[0]:
        raise CorruptChunk(f"runs {_short(runs_v)}, expected {shape[0]} run indices")
    runs = tuple(_int(r, f"runs[{i}]", 0, 2**62) for i, r in enumerate(runs_v))
    if index is not None and runs != tuple(range(index * shape[0], (index + 1) * shape[0])):
        first = index * shape[0]
        raise CorruptChunk(
            f"runs {_short(list(runs))}, expected chunk {index}'s {first}..{first + shape[0] - 1}"
        )
    dt = _float(header["dt"], "dt")
    t0 = _float(header["t0"], "t0")
    if dt <= 0:
        raise CorruptChunk(f"dt is {dt!r}, expected a positive period")
    rows_v = header.get("crc32_rows")
    crc_rows = None
    if rows_v is not None:
        if not isinstance(rows_v, list) or len(rows_v) != shape[0] * shape[1]:
            raise CorruptChunk(f"crc32_rows is not a list of {shape[0] * shape[1]} checksums")
        crc_rows = tuple(_int(c, "crc32_rows[]", 0, 2**32 - 1) for c in rows_v)
    whole = None
    if "crc32" in header:
        whole = _int(header["crc32"], "crc32", 0, 2**32 - 1)
    sha = header.get("sha256")
    if crc_rows is None and whole is None:
        if not isinstance(sha, str) or len(sha) != 64:
            raise CorruptChunk("no checksum (crc32_rows, crc32 or sha256)")
    head = ChunkHeader(
        shape, dtype, tuple(names_v), dt, t0, runs, whole, crc_rows, sha if sha else None
    )
    if expect is not None:
        _check_expected(head, expect)
    return head


def _check_expected(head: ChunkHeader, expect: Expected) -> None:
    if expect.names is not None and head.names != tuple(expect.names):
        raise CorruptChunk(f"names {list(head.names)}, expected {list(expect.names)}")
    if expect.n_samples is not None and head.shape[2] != expect.n_samples:
        raise CorruptChunk(f"{head.shape[2]} samples per row, expected {expect.n_samples}")
    if expect.dt is not None and not math.isclose(head.dt, expect.dt, rel_tol=1e-9):
        raise CorruptChunk(f"dt {head.dt!r}, expected {expect.dt!r}")
    if expect.t0 is not None and not math.isclose(
        head.t0, expect.t0, rel_tol=1e-9, abs_tol=1e-9 * head.dt
    ):
        raise CorruptChunk(f"t0 {head.t0!r}, expected {expect.t0!r}")


def _read_rows(f: Any, head: ChunkHeader, targets: list[Any]) -> None:
    """Read the payload row by row ((run, signal) = file order) into the targets; verify.

    With per-row CRCs a row nobody wants is skipped unread and unverified (it is not used; a
    request that wants it verifies it then) and every row read is checked against its own
    CRC. Without (chunks with one ``crc32`` of the whole payload) every row is read and the CRC
    chained over them, which equals the CRC of the whole payload. A target must be a float64
    array of the row's length (anything else is the caller's bug, not the file's).
    """
    row_crcs = head.crc32_rows
    crc = 0
    n_sig, n = head.shape[1], head.shape[2]
    scratch = np.empty(n, dtype=head.dtype)  # dtype is whitelisted: plain floats
    raw = memoryview(scratch).cast("B")
    if len(targets) != head.shape[0]:
        raise ValueError(f"the sink gave {len(targets)} targets for {head.shape[0]} runs")
    for r in range(head.shape[0]):
        tgt = targets[r]
        for s in range(n_sig):
            row = tgt[s] if tgt is not None else None
            if row is None and row_crcs is not None:
                f.seek(len(raw), os.SEEK_CUR)
                continue
            if row is not None and (row.dtype != np.float64 or row.shape != (n,)):
                raise ValueError(f"a sink row is {row.dtype}{row.shape}, expected float64({n},)")
            if row is not None and row.dtype == head.dtype and row.flags.c_contiguous:
                buf = memoryview(row).cast("B")  # straight into the caller's array
            else:
                buf = raw
            if f.readinto(buf) != len(buf):
                raise CorruptChunk("the payload is shorter than its header says")
            if row_crcs is not None:
                if zlib.crc32(buf) != row_crcs[r * n_sig + s]:
                    raise CorruptChunk(f"CRC-32 of row (run {head.runs[r]}, {head.names[s]})")
            else:
                crc = zlib.crc32(buf, crc)
            if row is not None and buf is raw:
                row[...] = scratch  # float32 → float64 (exact), or a strided target
    if row_crcs is None and crc != head.crc32:
        raise CorruptChunk("CRC-32 of the payload")


def _read_verified(
    f: Any,
    size: int,
    sink: Sink | None = None,
    index: int | None = None,
    expect: Expected | None = None,
) -> Chunk:
    """Parse and verify a chunk file open at offset 0 (``size`` bytes).

    Raises :class:`CorruptChunk` on any mismatch, :class:`_Declined` when the sink declines.
    """
    n = len(MAGIC)
    lead = f.read(n + 4)
    if len(lead) < n + 4 or lead[:n] != MAGIC:
        raise CorruptChunk("not a chunk file (magic)")
    (hlen,) = struct.unpack("<I", lead[n:])
    start = n + 4 + hlen
    # bounds before reading: the header must lie inside the file (and be of a sane size)
    if hlen > MAX_HEADER_BYTES or start > size:
        raise CorruptChunk(f"header of {hlen} bytes past the end of the {size}-byte file")
    raw_header = f.read(hlen)
    if len(raw_header) != hlen:
        raise CorruptChunk("the file is shorter than its header length")
    try:
        header = json.loads(raw_header)
    except (ValueError, UnicodeDecodeError, RecursionError):
        raise CorruptChunk("header is not JSON") from None
    head = parse_header(header, size - start, index, expect)
    shape, dtype, names, runs = head.shape, head.dtype, head.names, head.runs
    if sink is not None and (head.crc32_rows is not None or head.crc32 is not None):
        targets = sink(head)
        if targets is None:
            raise _Declined
        _read_rows(f, head, targets)
        if f.read(1):
            raise CorruptChunk("the payload is longer than its header says")
        return Chunk(np.empty((0, *shape[1:]), dtype), names, head.dt, head.t0, runs)
    values = np.empty(shape, dtype=dtype)
    buf = memoryview(values).cast("B")
    if f.readinto(buf) != len(buf) or f.read(1):
        # the file changed under us: shorter or longer than its header says
        raise CorruptChunk("the payload's length changed while it was read")
    if head.crc32_rows is not None:
        flat = values.reshape(shape[0] * shape[1], shape[2])
        for i, (row, c) in enumerate(zip(flat, head.crc32_rows, strict=True)):
            if zlib.crc32(memoryview(row).cast("B")) != c:
                r, s = divmod(i, shape[1])
                raise CorruptChunk(f"CRC-32 of row (run {runs[r]}, {names[s]})")
    elif head.crc32 is not None:
        if zlib.crc32(buf) != head.crc32:
            raise CorruptChunk("CRC-32 of the payload")
    elif hashlib.sha256(buf).hexdigest() != head.sha256:  # chunks from before the CRC
        raise CorruptChunk("SHA-256 of the payload")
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
