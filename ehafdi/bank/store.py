"""The residual bank's store: one Zarr (v3) group per entry, in a local folder or any fsspec URL.

Layout under the cache root (a folder, or a URL such as ``s3://bucket/cache`` or ``memory://x``)::

    <root>/bank-v2/<entry key>/zarr.json          the group; attributes["ehafdi"]: what it holds
    <root>/bank-v2/<entry key>/residuals/         float32 or float64 (run, residual, time)
    <root>/bank-v2/<entry key>/run/               int64 (run,): run indices, -1 where not built
    <root>/bank-v2/<entry key>/residual/          str (residual,): the residual names
    <root>/bank-v2/<entry key>/time/              float64 (time,): sample times in seconds
    <root>/bank-v2/.state/<entry key>/            last use, claims (not part of the Zarr group)

``xarray.open_zarr(<root>/bank-v2/<key>)`` gives the entry as a labelled dataset (``docs/bank.md``).

**Chunks.** ``residuals`` is chunked ``(chunk_runs, 1, sample_chunk)``: a block of runs (the
bank's chunk), one residual (a reader that wants some residuals decodes only theirs), and
``sample_chunk`` samples (a reader of a time window decodes only the chunks that cover it).
Codecs: little-endian bytes, Blosc (zstd, bit shuffle: the exponents and high mantissa bits of
neighbouring samples agree) and a CRC-32C of every encoded chunk (:data:`CODECS`).

**What is trusted.** Nothing on disk. Every ``zarr.json`` is read as bytes (at most
:data:`MAX_METADATA_BYTES`), parsed, and compared with the document this code would write for
the entry (:func:`expected_metadata`): equal in every field, except the number of runs of
``residuals`` and ``run``, which must be a multiple of the chunk size. A crafted dtype, shape,
codec or chunk grid is therefore never handed to Zarr. An entry whose metadata fails is
*rejected*: logged on the ``ehafdi.bank`` logger, recorded in :attr:`ZarrStore.rejected`, deleted
and rebuilt. A chunk is *present* when its ``run`` chunk (written last: the commit marker) holds
the chunk's run indices and every ``residuals`` chunk of its block exists; a chunk whose bytes
fail the CRC-32C, the Blosc frame or the length check is rejected the same way (its files
deleted) and rebuilt. A local store writes every file to a temporary name and renames it
(Zarr's ``LocalStore``), so a killed build leaves whole chunks; object stores put whole objects.

**Concurrent builds** use a claim file per (entry, chunk) (:meth:`ZarrStore.claim`): created
exclusively (``O_EXCL`` locally), holding host, process id and time. A claim held by a live
process makes another builder wait for that chunk instead of computing it; a claim whose process
is gone (same host) or that is older than :data:`CLAIM_TTL_S` is stale and taken over. A claim
file rather than a lock: it works across machines on any store that can create a file
exclusively, survives a SIGKILL as a recognisable stale claim, and needs no lock daemon. A
metadata change (the run count growing) is serialised by ``flock`` on a local store; elsewhere
two growths may race, and the only effect is that the smaller one wins and the chunks beyond it
read as missing and are built again (with the same bits).
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import socket
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from ehafdi.errors import BankError

__all__ = [
    "CLAIM_TTL_S",
    "CODECS",
    "FORMAT_DIR",
    "LEGACY_DIRS",
    "MAX_METADATA_BYTES",
    "Layout",
    "ZarrStore",
    "default_cache_dir",
    "expected_metadata",
    "resolve_cache_dir",
]

FORMAT_DIR = "bank-v2"
LEGACY_DIRS = ("bank-v1",)
"""Folders of older bank formats: recognised and reported, never read, removed only on request."""
STATE_DIR = ".state"
MAX_METADATA_BYTES = 1 << 20
"""Largest ``zarr.json`` read (1 MiB; an entry's group document is about 10 KiB)."""
CLAIM_TTL_S = 900.0
"""A claim older than this (15 min; a chunk takes seconds) is stale even if its holder lives."""
ZSTD_LEVEL = 1  # measured: zstd 1-5 within 1 % in size on residuals (noise), 1 the fastest
CODECS = ("bytes", "blosc(zstd, bitshuffle)", "crc32c")
"""The codec chain of ``residuals`` chunks, for ``bank info`` and the docs."""

log = logging.getLogger("ehafdi.bank")


def default_cache_dir() -> Path:
    """``$EHAFDI_CACHE`` if set, else the platform's user cache directory for ``ehafdi``."""
    env = os.environ.get("EHAFDI_CACHE")
    if env:
        return Path(env).expanduser()
    import platformdirs

    return Path(platformdirs.user_cache_dir("ehafdi"))


def is_url(root: str | os.PathLike[str]) -> bool:
    """Whether ``root`` is an fsspec URL (``proto://...``) other than a local ``file://`` one."""
    text = os.fspath(root)
    return "://" in text and not text.startswith("file://")


def _repaired_url(path: os.PathLike[str]) -> str | None:
    """A URL that went through :class:`Path` (``memory://x`` → ``memory:/x``), restored.

    Only for a first component ``proto:`` whose protocol fsspec knows (a CLI option typed as a
    path turns ``--cache-dir s3://bucket/cache`` into ``s3:/bucket/cache``).
    """
    import re

    text = os.fspath(path)
    m = re.fullmatch(r"([A-Za-z][A-Za-z0-9+.-]*):/([^/].*)", text)
    if not m or m.group(1) in ("file", "local"):
        return None
    from fsspec.registry import known_implementations

    if m.group(1) not in known_implementations:
        return None
    return f"{m.group(1)}://{m.group(2)}"


def resolve_cache_dir(cache_dir: str | os.PathLike[str] | None) -> Path | str:
    """The cache root: a local :class:`Path`, or an fsspec URL string; default :func:`default_cache_dir`."""
    if cache_dir is None:
        return default_cache_dir()
    if isinstance(cache_dir, Path) and (url := _repaired_url(cache_dir)):
        return url
    text = os.fspath(cache_dir)
    if is_url(text):
        return text.rstrip("/")
    if text.startswith("file://"):
        text = text[len("file://") :]
    return Path(text).expanduser()


@dataclass(frozen=True)
class Layout:
    """What one entry holds: residual ``names`` (with ``units``), the time base and storage.

    ``n_samples`` samples at ``dt`` from ``t0``; ``dtype`` ``"float32"`` or ``"float64"``;
    ``chunk_runs`` runs per chunk; ``sample_chunk`` samples per chunk along time. ``twin``:
    a fault entry with an NF twin (same estimator, NF): a time block of a chunk that is bit for
    bit NF's (before the fault's onset: the estimators share that prefix) is stored once, in
    the NF entry, and flagged in ``nf_blocks``.
    """

    names: tuple[str, ...]
    units: tuple[str, ...]
    n_samples: int
    dt: float
    t0: float
    dtype: str
    chunk_runs: int
    sample_chunk: int
    twin: bool = False  # a fault entry whose time blocks equal to NF's are NF's (nf_blocks)

    @property
    def sample_blocks(self) -> int:
        return -(-self.n_samples // self.sample_chunk)


def _compressors(dtype: str) -> list[Any]:
    from zarr.codecs import BloscCodec, Crc32cCodec

    size = np.dtype(dtype).itemsize
    return [
        BloscCodec(cname="zstd", clevel=ZSTD_LEVEL, shuffle="bitshuffle", typesize=size),
        Crc32cCodec(),
    ]


def _doc(shape, dtype, chunks, fill, codecs, attrs, dims) -> dict[str, Any]:
    return {
        "shape": list(shape),
        "data_type": dtype,
        "chunk_grid": {"name": "regular", "configuration": {"chunk_shape": list(chunks)}},
        "chunk_key_encoding": {"name": "default", "configuration": {"separator": "/"}},
        "fill_value": fill,
        "codecs": codecs,
        "attributes": attrs,
        "dimension_names": list(dims),
        "zarr_format": 3,
        "node_type": "array",
        "storage_transformers": [],
    }


@lru_cache(maxsize=32)
def _expected_arrays(layout: Layout) -> dict[str, dict[str, Any]]:
    """The ``zarr.json`` documents of the entry's arrays, written out here so that a warm read
    never imports Zarr (about 0.4 s); ``tests/bank/test_hostile_chunks.py`` checks that they
    are exactly the documents Zarr writes for the same arrays (:func:`_zarr_expected_arrays`)."""
    n_res, cr, sc = len(layout.names), layout.chunk_runs, layout.sample_chunk
    crc = {"name": "crc32c"}
    little = {"name": "bytes", "configuration": {"endian": "little"}}
    size = np.dtype(layout.dtype).itemsize
    blosc = {
        "name": "blosc",
        "configuration": {
            "typesize": size, "cname": "zstd", "clevel": ZSTD_LEVEL, "shuffle": "bitshuffle",
            "blocksize": 0,
        },
    }  # fmt: skip
    units = dict(zip(layout.names, layout.units, strict=True))
    out = {
        "residuals": _doc(
            (0, n_res, layout.n_samples), layout.dtype, (cr, 1, sc), "NaN", [little, blosc, crc],
            {"long_name": "residual", "units": units}, ("run", "residual", "time"),
        ),
        "run": _doc(
            (0,), "int64", (cr,), -1, [little, crc],
            {"long_name": "Monte Carlo run index (-1: not built)"}, ("run",),
        ),
        "residual": _doc(
            (n_res,), "string", (n_res,), "",
            [{"name": "vlen-utf8", "configuration": {}},
             {"name": "zstd", "configuration": {"level": 0, "checksum": False}}],
            {"long_name": "residual name"}, ("residual",),
        ),
        "time": _doc(
            (layout.n_samples,), "float64", (sc,), "NaN", [little, crc],
            {"units": "s", "long_name": "time", "dt": layout.dt, "t0": layout.t0}, ("time",),
        ),
    }  # fmt: skip
    if layout.twin:
        out["nf_blocks"] = _doc(
            (0, layout.sample_blocks), "int8", (cr, layout.sample_blocks), -1,
            [{"name": "bytes"}, crc],
            {"long_name": "1: this time block is stored in the NF entry (nf_entry)"},
            ("run", "time_block"),
        )  # fmt: skip
    return out


def _zarr_expected_arrays(layout: Layout) -> dict[str, dict[str, Any]]:
    """The ``zarr.json`` documents of the entry's arrays, as Zarr itself writes them."""
    import zarr
    from zarr.storage import MemoryStore

    mem = MemoryStore()
    g = zarr.create_group(mem)
    n_res = len(layout.names)
    g.create_array(
        "residuals",
        shape=(0, n_res, layout.n_samples),
        chunks=(layout.chunk_runs, 1, layout.sample_chunk),
        dtype=layout.dtype,
        fill_value=np.nan,
        compressors=_compressors(layout.dtype),
        dimension_names=("run", "residual", "time"),
        attributes={
            "long_name": "residual",
            "units": dict(zip(layout.names, layout.units, strict=True)),
        },
    )
    g.create_array(
        "run",
        shape=(0,),
        chunks=(layout.chunk_runs,),
        dtype="int64",
        fill_value=-1,
        compressors=_compressors("int64")[1:],
        dimension_names=("run",),
        attributes={"long_name": "Monte Carlo run index (-1: not built)"},
    )
    g.create_array(
        "residual",
        shape=(n_res,),
        chunks=(n_res,),
        dtype=str,
        dimension_names=("residual",),
        attributes={"long_name": "residual name"},
    )
    g.create_array(
        "time",
        shape=(layout.n_samples,),
        chunks=(layout.sample_chunk,),
        dtype="float64",
        fill_value=np.nan,
        compressors=_compressors("float64")[1:],
        dimension_names=("time",),
        attributes={"units": "s", "long_name": "time", "dt": layout.dt, "t0": layout.t0},
    )
    names = ["residuals", "run", "residual", "time"]
    if layout.twin:
        g.create_array(
            "nf_blocks",
            shape=(0, layout.sample_blocks),
            chunks=(layout.chunk_runs, layout.sample_blocks),
            dtype="int8",
            fill_value=-1,
            compressors=_compressors("int8")[1:],
            dimension_names=("run", "time_block"),
            attributes={"long_name": "1: this time block is stored in the NF entry (nf_entry)"},
        )
        names.append("nf_blocks")
    out = {}
    for name in names:
        buf = mem._store_dict[f"{name}/zarr.json"]
        out[name] = json.loads(buf.to_bytes())
    return out


def expected_metadata(layout: Layout, attrs: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Every ``zarr.json`` of an entry, keyed by its path in the group (``""`` the group).

    ``residuals`` and ``run`` have 0 runs here; on disk they hold a multiple of ``chunk_runs``.
    """
    docs = {"": {"zarr_format": 3, "node_type": "group", "attributes": {"ehafdi": attrs}}}
    docs.update(_expected_arrays(layout))
    return docs


class _LocalFS:
    """The subset of fsspec's filesystem interface the store uses, on a local disk (importing
    fsspec costs a warm read about 0.1-0.25 s)."""

    @staticmethod
    def size(path: str) -> int:
        return os.stat(path).st_size

    @staticmethod
    def cat_file(path: str) -> bytes:
        with open(path, "rb") as f:
            return f.read()

    @staticmethod
    def ls(path: str, detail: bool = True) -> list[Any]:
        with os.scandir(path) as it:
            items = [
                (e.path, "directory" if e.is_dir(follow_symlinks=False) else "file") for e in it
            ]
        return [{"name": p, "type": t} for p, t in items] if detail else [p for p, _ in items]

    @staticmethod
    def exists(path: str) -> bool:
        return os.path.exists(path)

    @staticmethod
    def isdir(path: str) -> bool:
        return os.path.isdir(path)

    @staticmethod
    def makedirs(path: str, exist_ok: bool = False) -> None:
        os.makedirs(path, exist_ok=exist_ok)

    @staticmethod
    def pipe_file(path: str, data: bytes) -> None:
        with open(path, "wb") as f:
            f.write(data)

    @staticmethod
    def rm_file(path: str) -> None:
        os.unlink(path)

    @staticmethod
    def rm(path: str, recursive: bool = False) -> None:
        import shutil

        if os.path.isdir(path) and not os.path.islink(path):
            if not recursive:
                raise IsADirectoryError(path)
            shutil.rmtree(path)
        else:
            os.unlink(path)

    @staticmethod
    def du(path: str, total: bool = True) -> int:
        if os.path.isfile(path):
            return os.stat(path).st_size
        if not os.path.isdir(path):
            raise FileNotFoundError(path)
        return sum(os.stat(os.path.join(d, f)).st_size for d, _, fs in os.walk(path) for f in fs)

    @staticmethod
    def find(path: str) -> list[str]:
        return sorted(os.path.join(d, f) for d, _, fs in os.walk(path) for f in fs)

    @staticmethod
    def modified(path: str) -> Any:
        import datetime

        return datetime.datetime.fromtimestamp(os.stat(path).st_mtime, tz=datetime.UTC)

    @staticmethod
    def open(path: str, mode: str = "rb") -> Any:
        return open(path, mode)


class RejectedEntry(Exception):
    """An entry's metadata that must not be used; the message says why."""


def _shorten(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _check_doc(name: str, got: Any, want: dict[str, Any], chunk_runs: int) -> int | None:
    """Compare one parsed ``zarr.json`` with what this code writes; the run count or ``None``."""
    if not isinstance(got, dict):
        raise RejectedEntry(f"{name or 'group'} zarr.json is {type(got).__name__}, not an object")
    runs = None
    if name in ("residuals", "run", "nf_blocks"):
        shape = got.get("shape")
        if not isinstance(shape, list) or len(shape) != len(want["shape"]):
            raise RejectedEntry(f"{name} shape {_shorten(shape)}, expected {want['shape']}")
        n = shape[0]
        if isinstance(n, bool) or not isinstance(n, int) or not 0 <= n <= 2**40:
            raise RejectedEntry(f"{name} has {_shorten(n)} runs, expected 0..2**40")
        if n % chunk_runs:
            raise RejectedEntry(f"{name} has {n} runs, not a multiple of {chunk_runs}")
        got = {**got, "shape": [0, *shape[1:]]}
        runs = n
    if got != want:
        bad = sorted(k for k in set(got) | set(want) if got.get(k) != want.get(k))
        field = bad[0] if bad else "?"
        raise RejectedEntry(
            f"{name or 'group'} zarr.json field {field!r} is {_shorten(got.get(field))}, "
            f"expected {_shorten(want.get(field))}"
        )
    return runs


class ZarrStore:
    """Entries of the residual bank as Zarr v3 groups under ``root/bank-v2``.

    Parameters
    ----------
    root
        The cache root: a local folder (created on first write) or an fsspec URL.
    """

    def __init__(self, root: str | os.PathLike[str]) -> None:
        self.root: Path | str = resolve_cache_dir(root)
        self.local = isinstance(self.root, Path)
        if self.local:  # the few filesystem calls the store makes, without importing fsspec
            self.fs: Any = _LocalFS()
            self.base = str(Path(self.root).absolute() / FORMAT_DIR)
        else:
            import fsspec

            self.fs, path = fsspec.core.url_to_fs(str(self.root))
            self.base = path.rstrip("/") + "/" + FORMAT_DIR
        self.rejected: list[tuple[str, str]] = []  # (what, why), in the order seen
        self._zstore: Any = None

    # paths --------------------------------------------------------------------------------------
    def entry_url(self, key: str) -> str:
        """Where an entry's group lives (a path, or a URL): what ``xarray.open_zarr`` takes."""
        if self.local:
            return f"{self.base}/{key}"
        return f"{str(self.root).rstrip('/')}/{FORMAT_DIR}/{key}"

    def _p(self, *parts: str) -> str:
        return "/".join([self.base, *parts])

    def put(self, rel: str, data: bytes) -> None:
        """Write the file ``rel`` (relative to ``bank-v2``) whole: a local one through a
        temporary name in its folder and a rename (a reader or a killed writer never sees part
        of it); a URL's by one ``pipe_file`` (object stores write an object whole)."""
        path = self._p(rel)
        if not self.local:
            self.fs.pipe_file(path, data)
            return
        folder = os.path.dirname(path)
        tmp = f"{path}.{os.getpid()}.{threading.get_ident()}.partial"
        try:
            f = open(tmp, "wb")
        except FileNotFoundError:
            os.makedirs(folder, exist_ok=True)
            f = open(tmp, "wb")
        try:
            with f:
                f.write(data)
            os.replace(tmp, path)
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            raise

    @property
    def zstore(self) -> Any:
        """The Zarr store rooted at ``bank-v2`` (made on first use)."""
        if self._zstore is None:
            from zarr.storage import FsspecStore, LocalStore

            if self.local:
                self._zstore = LocalStore(self.base)
            else:
                self._zstore = FsspecStore.from_url(f"{str(self.root).rstrip('/')}/{FORMAT_DIR}")
        return self._zstore

    # writability --------------------------------------------------------------------------------
    def ensure_writable(self) -> None:
        """Create the store's folder and prove it writable, or raise :class:`BankError`."""
        probe = self._p(f".probe-{os.getpid()}-{time.monotonic_ns()}")
        try:
            self.fs.makedirs(self.base, exist_ok=True)
            self.fs.pipe_file(probe, b"")
            self.fs.rm_file(probe)
        except (OSError, ValueError) as exc:
            reason = getattr(exc, "strerror", None) or type(exc).__name__
            with contextlib.suppress(Exception):
                self.fs.rm_file(probe)
            raise BankError(
                f"cache directory {self.root} is not writable ({reason}); choose another with "
                f"--cache-dir or EHAFDI_CACHE"
            ) from None

    # metadata -----------------------------------------------------------------------------------
    def _cat(self, path: str) -> bytes | None:
        try:
            size = self.fs.size(path)
            if size is not None and size > MAX_METADATA_BYTES:
                raise RejectedEntry(f"{path.rsplit('/', 2)[-2]} zarr.json of {size} bytes")
            return self.fs.cat_file(path)
        except (FileNotFoundError, NotADirectoryError, IsADirectoryError):
            return None

    def _docs(self, key: str, layout: Layout, attrs: dict[str, Any]) -> dict[str, int] | None:
        """Validate an entry's metadata; its run counts, ``None`` if it does not exist.

        Raises :class:`RejectedEntry` for metadata that is not exactly this code's.
        """
        want = expected_metadata(layout, attrs)
        counts: dict[str, int] = {}
        for name, doc in want.items():
            raw = self._cat(self._p(key, name, "zarr.json") if name else self._p(key, "zarr.json"))
            if raw is None:
                if name == "":
                    return None
                raise RejectedEntry(f"{name}/zarr.json is missing")
            try:
                got = json.loads(raw)
            except (ValueError, UnicodeDecodeError, RecursionError):
                raise RejectedEntry(f"{name or 'group'} zarr.json is not JSON") from None
            n = _check_doc(name, got, doc, layout.chunk_runs)
            if n is not None:
                counts[name] = n
        return counts

    def reject_entry(self, key: str, why: str) -> None:
        """Record, log and delete an entry that must not be used."""
        self.rejected.append((key, why))
        log.warning("cache entry %s rejected (%s); it will be rebuilt", self.entry_url(key), why)
        with contextlib.suppress(FileNotFoundError, OSError):
            self.fs.rm(self._p(key), recursive=True)

    def open_entry(self, key: str, layout: Layout, attrs: dict[str, Any]) -> Entry | None:
        """The entry if its metadata is exactly what this code writes; ``None`` if absent.

        An entry whose metadata is not (hostile, truncated, another layout) is rejected and
        deleted, and ``None`` returned.
        """
        try:
            counts = self._docs(key, layout, attrs)
        except RejectedEntry as exc:
            self.reject_entry(key, str(exc))
            return None
        except OSError as exc:
            raise BankError(f"cannot read cache entry {self.entry_url(key)}: {exc}") from None
        if counts is None:
            return None
        return Entry(self, key, layout, min(counts.values()))

    def create_entry(self, key: str, layout: Layout, attrs: dict[str, Any]) -> Entry:
        """Open the entry, or write its metadata and coordinates (idempotent, race-safe)."""
        entry = self.open_entry(key, layout, attrs)
        if entry is not None:
            return entry
        import zarr
        from zarr.core.buffer import default_buffer_prototype

        proto = default_buffer_prototype()
        docs = expected_metadata(layout, attrs)
        for name in [*(n for n in docs if n), ""]:  # the group last
            path = f"{key}/{name}/zarr.json" if name else f"{key}/zarr.json"
            data = proto.buffer.from_bytes(json.dumps(docs[name], indent=1).encode())
            # another builder may have created it first: its document is the same bytes, and a
            # grown run count must not be reset (set_if_not_exists)
            zarr.core.sync.sync(self.zstore.set_if_not_exists(path, data))
        names = zarr.open_array(self.zstore, path=f"{key}/residual", mode="r+")
        names[:] = np.array(layout.names, dtype=object)
        times = zarr.open_array(self.zstore, path=f"{key}/time", mode="r+")
        times[:] = layout.t0 + layout.dt * np.arange(layout.n_samples)
        entry = self.open_entry(key, layout, attrs)
        if entry is None:
            raise BankError(f"cache entry {self.entry_url(key)} could not be created")
        return entry

    # entries, sizes, last use ---------------------------------------------------------------------
    def keys(self) -> list[str]:
        """Entry keys present (folders of ``bank-v2`` with a ``zarr.json``)."""
        try:
            items = self.fs.ls(self.base, detail=True)
        except (FileNotFoundError, NotADirectoryError):
            return []
        out = []
        for it in items:
            name = it["name"].rstrip("/").rsplit("/", 1)[-1]
            if it.get("type") == "directory" and not name.startswith("."):
                out.append(name)
        return sorted(out)

    def _size(self, path: str) -> int:
        try:
            return int(self.fs.du(path, total=True))
        except (FileNotFoundError, NotADirectoryError):
            return 0

    def touch(self, key: str) -> None:
        """Stamp an entry's last use (best effort: a read-only cache is still read)."""
        with contextlib.suppress(Exception):
            self.fs.makedirs(self._p(STATE_DIR, key), exist_ok=True)
            self.fs.pipe_file(self._p(STATE_DIR, key, "used"), repr(time.time()).encode())

    def last_use(self, key: str) -> float | None:
        """When an entry was last read or written (seconds since the epoch), if known."""
        raw = None
        with contextlib.suppress(Exception):
            raw = self.fs.cat_file(self._p(STATE_DIR, key, "used"))
        if raw is not None:
            with contextlib.suppress(ValueError):
                t = float(raw.decode("ascii", "replace"))
                if math.isfinite(t):
                    return t
        with contextlib.suppress(Exception):
            return float(self.fs.modified(self._p(key, "zarr.json")).timestamp())
        return None

    def describe(self, key: str) -> dict[str, Any]:
        """What ``bank info`` shows of one entry (read loosely: nothing here is used for data)."""
        meta: dict[str, Any] = {}
        with contextlib.suppress(Exception):
            raw = self._cat(self._p(key, "zarr.json"))
            doc = json.loads(raw) if raw else {}
            m = doc.get("attributes", {}).get("ehafdi", {})
            meta = m if isinstance(m, dict) else {}
        chunks = 0
        with contextlib.suppress(Exception):
            chunks = len(self.fs.ls(self._p(key, "run", "c"), detail=False))
        return {
            "key": key,
            "chunks": chunks,
            "runs": chunks * int(meta.get("chunk_runs") or 0),
            "bytes": self._size(self._p(key)),
            "last_use": self.last_use(key),
            "case": meta.get("case"),
            "seed": meta.get("seed"),
            "estimator": meta.get("estimator"),
            "residuals": meta.get("residuals"),
            "chunk_runs": meta.get("chunk_runs"),
            "storage": meta.get("storage"),
            "nf_entry": meta.get("nf_entry"),
            "url": self.entry_url(key),
        }

    def legacy(self) -> list[dict[str, Any]]:
        """Older bank formats under the root: ``[{"format", "path", "bytes", "entries"}]``."""
        out = []
        parent = self.base.rsplit("/", 1)[0]
        for d in LEGACY_DIRS:
            p = f"{parent}/{d}"
            with contextlib.suppress(FileNotFoundError, NotADirectoryError):
                if self.fs.isdir(p):
                    n = len(self.fs.ls(p, detail=False))
                    out.append({"format": d, "path": p, "bytes": self._size(p), "entries": n})
        return out

    def info(self) -> dict[str, Any]:
        """Entries, sizes and last use under the root, and older formats found (nothing changes)."""
        entries = [self.describe(k) for k in self.keys()]
        return {
            "path": str(self.root),
            "format": FORMAT_DIR,
            "entries": entries,
            "bytes": sum(e["bytes"] for e in entries),
            "legacy": self.legacy(),
        }

    def remove(self, key: str) -> int:
        """Delete one entry and its state; the bytes freed."""
        size = self._size(self._p(key))
        for p in (self._p(key), self._p(STATE_DIR, key)):
            with contextlib.suppress(FileNotFoundError):
                self.fs.rm(p, recursive=True)
        return size

    def clear(self) -> int:
        """Remove every entry of this format (older formats are left: ``prune(format_v1=True)``)."""
        freed = sum(self.remove(k) for k in self.keys())
        with contextlib.suppress(FileNotFoundError):
            self.fs.rm(self._p(STATE_DIR), recursive=True)
        return freed

    def prune(
        self,
        *,
        max_bytes: int | None = None,
        older_than_s: float | None = None,
        format_v1: bool = False,
        keep: Sequence[str] = (),
        now: float | None = None,
    ) -> dict[str, Any]:
        """Remove entries unused for ``older_than_s``, then least recently used ones until the
        bank is at most ``max_bytes``; with ``format_v1`` the older formats' folders too.

        ``keep`` names entries never removed (those a build just used). Returns ``{"removed":
        [entry descriptions], "bytes_freed", "bytes_left", "legacy_removed": [paths]}``.
        """
        now = time.time() if now is None else now
        entries = [self.describe(k) for k in self.keys()]
        # an NF entry holds the time blocks its fault twins leave to it: it counts as used when
        # they are, and goes with them (a twin without its NF entry is removed too)
        twins: dict[str, list[dict[str, Any]]] = {}
        for e in entries:
            if e["nf_entry"]:
                twins.setdefault(e["nf_entry"], []).append(e)
        used = {e["key"]: e["last_use"] or 0.0 for e in entries}
        for e in entries:
            for t in twins.get(e["key"], ()):
                used[e["key"]] = max(used[e["key"]], t["last_use"] or 0.0)
        entries.sort(key=lambda e: (used[e["key"]], e["nf_entry"] is None, e["key"]))
        total = sum(e["bytes"] for e in entries)
        removed, freed, gone = [], 0, set()
        keep = set(keep) | {e["nf_entry"] for e in entries if e["key"] in keep and e["nf_entry"]}
        for e in entries:
            if e["key"] in keep or e["key"] in gone:
                continue
            old = older_than_s is not None and (now - used[e["key"]]) > older_than_s
            big = max_bytes is not None and total - freed > max_bytes
            if old or big:
                for x in [e, *twins.get(e["key"], ())]:
                    if x["key"] not in gone:
                        freed += self.remove(x["key"])
                        removed.append(x)
                        gone.add(x["key"])
        legacy_removed = []
        if format_v1:
            for leg in self.legacy():
                freed += leg["bytes"]
                self.fs.rm(leg["path"], recursive=True)
                legacy_removed.append(leg["path"])
        return {
            "removed": removed,
            "bytes_freed": freed,
            "bytes_left": total - sum(e["bytes"] for e in removed),
            "legacy_removed": legacy_removed,
        }

    # claims -------------------------------------------------------------------------------------
    def claim(self, key: str, chunk: int) -> bool:
        """Claim chunk ``chunk`` of ``key`` for this process; ``False`` if a live claim holds it.

        A stale claim (its process gone on this host, or older than :data:`CLAIM_TTL_S`) is
        removed and taken over.
        """
        path = self._p(STATE_DIR, key, f"claim-{chunk}")
        body = json.dumps({"host": socket.gethostname(), "pid": os.getpid(), "time": time.time()})
        for _ in range(2):
            if self._create_exclusive(path, body.encode()):
                return True
            if not self._stale(path):
                return False
            with contextlib.suppress(FileNotFoundError, OSError):
                self.fs.rm_file(path)
        return False

    def built(self, key: str, chunk: int) -> bool:
        """Whether chunk ``chunk`` of ``key`` has its marker (another builder finished it since
        this one planned: it is read, and validated, at assembly)."""
        try:
            return bool(self.fs.exists(self._p(key, "run", "c", str(chunk))))
        except Exception:
            return False

    def release(self, key: str, chunk: int) -> None:
        """Drop this process's claim on a chunk (nothing if it holds none)."""
        path = self._p(STATE_DIR, key, f"claim-{chunk}")
        with contextlib.suppress(Exception):
            doc = json.loads(self.fs.cat_file(path))
            if doc.get("pid") == os.getpid() and doc.get("host") == socket.gethostname():
                self.fs.rm_file(path)

    def claimed(self, key: str, chunk: int) -> bool:
        """Whether a live claim (not this process's) holds the chunk."""
        path = self._p(STATE_DIR, key, f"claim-{chunk}")
        try:
            doc = json.loads(self.fs.cat_file(path))
        except FileNotFoundError:
            return False
        except Exception:
            return not self._stale(path)
        if doc.get("pid") == os.getpid() and doc.get("host") == socket.gethostname():
            return False
        return not self._stale(path)

    def _create_exclusive(self, path: str, data: bytes) -> bool:
        self.fs.makedirs(path.rsplit("/", 1)[0], exist_ok=True)
        if self.local:
            try:
                fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                return False
            with os.fdopen(fd, "wb") as f:
                f.write(data)
            return True
        try:  # an object store: exclusive where the filesystem supports it, else check-then-put
            with self.fs.open(path, "xb") as f:
                f.write(data)
            return True
        except FileExistsError:
            return False
        except (ValueError, NotImplementedError, TypeError):
            if self.fs.exists(path):
                return False
            self.fs.pipe_file(path, data)
            return True

    def _stale(self, path: str) -> bool:
        try:
            doc = json.loads(self.fs.cat_file(path))
            host, pid, t = doc["host"], int(doc["pid"]), float(doc["time"])
        except FileNotFoundError:
            return True
        except Exception:  # unreadable: stale once it is old (a claim being written is young)
            with contextlib.suppress(Exception):
                return time.time() - self.fs.modified(path).timestamp() > 5.0
            return True
        if time.time() - t > CLAIM_TTL_S:
            return True
        if host == socket.gethostname():
            try:
                os.kill(pid, 0)
            except ProcessLookupError:
                return True
            except PermissionError:
                return False
        return False

    # growth -------------------------------------------------------------------------------------
    @contextlib.contextmanager
    def _grow_lock(self, key: str) -> Iterator[None]:
        if not self.local:
            yield
            return
        import fcntl

        d = Path(self._p(STATE_DIR, key))
        d.mkdir(parents=True, exist_ok=True)
        with open(d / "grow.lock", "a+b") as f:
            fcntl.flock(f, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(f, fcntl.LOCK_UN)

    def grow(self, entry: Entry, n_runs: int) -> Entry:
        """Make ``residuals`` and ``run`` hold at least ``n_runs`` runs (never shrinks)."""
        if entry.n_runs >= n_runs:
            return entry
        with self._grow_lock(entry.key):
            for name in (
                ("residuals", "run", "nf_blocks") if entry.layout.twin else ("residuals", "run")
            ):
                path = self._p(entry.key, name, "zarr.json")
                raw = self._cat(path)
                doc = json.loads(raw) if raw else None
                if not isinstance(doc, dict) or not isinstance(doc.get("shape"), list):
                    raise BankError(f"cache entry {entry.key[:12]}: {name} metadata vanished")
                have = doc["shape"][0]
                if isinstance(have, int) and have >= n_runs:
                    continue
                doc["shape"][0] = n_runs
                self.put(f"{entry.key}/{name}/zarr.json", json.dumps(doc, indent=1).encode())
        return Entry(self, entry.key, entry.layout, max(entry.n_runs, n_runs))


class Entry:
    """One validated entry: read present chunks, write chunks. Made by :class:`ZarrStore`.

    A twin entry (``layout.twin``) reads the time blocks it shares with NF from :attr:`nf`
    (the NF entry, set by the bank; ``None``: its shared blocks are unreadable, and the chunks
    that have any count as missing).
    """

    def __init__(self, store: ZarrStore, key: str, layout: Layout, n_runs: int) -> None:
        self.store, self.key, self.layout, self.n_runs = store, key, layout, n_runs
        self.nf: Entry | None = None
        self.nf_present: set[int] = set()
        self.shared: dict[int, frozenset[int]] = {}  # chunk → time blocks stored in the NF entry
        self.last_shared: tuple[int, ...] = ()  # the blocks the last write left to the NF entry
        # decoded time blocks kept for the twins that share them (set by the bank, per call):
        # (key, chunk, residual, block) → values; only blocks in cache_blocks are kept
        self.block_cache: dict[tuple[str, int, int, int], np.ndarray] | None = None
        self.cache_blocks: set[int] = set()

    def _small(self, name: str, chunks: set[int]) -> dict[int, np.ndarray]:
        """Chunk → rows of the small per-chunk array ``name`` (run markers, block flags: codecs
        bytes + CRC-32C, no compression), read as raw files; a corrupt one is rejected."""
        import crc32c

        lay = self.layout
        dtype, width = {"run": ("<i8", 1), "nf_blocks": ("<i1", lay.sample_blocks)}[name]
        out = {}
        for c in sorted(chunks):
            try:
                (raw,) = self._raw([f"{name}/c/{c}" if name == "run" else f"{name}/c/{c}/0"])
            except FileNotFoundError:
                continue
            n = lay.chunk_runs * width * np.dtype(dtype).itemsize
            if len(raw) != n + 4 or crc32c.crc32c(raw[:-4]) != int.from_bytes(raw[-4:], "little"):
                self.reject_chunk(c, f"{name}: CRC-32C or length of its chunk")
                continue
            vals = np.frombuffer(raw[:-4], dtype=dtype)
            out[c] = vals if name == "run" else vals.reshape(lay.chunk_runs, width)
        return out

    def _raw(self, keys: list[str]) -> list[bytes]:
        """The bytes of chunk files ``keys`` (relative to the entry); FileNotFoundError if one
        is missing."""
        st = self.store
        paths = [st._p(self.key, k) for k in keys]
        if st.local:
            out = []
            for p in paths:
                with open(p, "rb") as f:
                    out.append(f.read())
            return out
        got = st.fs.cat(paths, on_error="return") if paths else {}
        res = []
        for p in paths:
            v = got.get(p) if isinstance(got, dict) else got
            if not isinstance(v, bytes | bytearray):
                raise FileNotFoundError(p)
            res.append(bytes(v))
        return res

    def present(self, only: Iterable[int] | None = None) -> set[int]:
        """The chunks whose run marker, block flags and every own residual chunk are on disk.

        ``only`` limits the check to those chunks (a bank call's: a warm read of a few chunks
        of a large entry then lists only their folders, not the whole entry's).
        """
        lay, st = self.layout, self.store
        n_chunks = self.n_runs // lay.chunk_runs
        if n_chunks == 0:
            return set()
        marked = set()
        with contextlib.suppress(FileNotFoundError, NotADirectoryError):
            for p in st.fs.ls(st._p(self.key, "run", "c"), detail=False):
                tail = p.rstrip("/").rsplit("/", 1)[-1]
                if tail.isdigit() and int(tail) < n_chunks:
                    marked.add(int(tail))
        if only is not None:
            marked &= set(only)
        if not marked:
            return set()
        files: dict[int, set[tuple[int, int]]] = {}
        base = st._p(self.key, "residuals", "c") + "/"
        if st.local and only is not None:  # the marked chunks' folders only
            found = [
                os.path.join(d, f)[len(base) :]
                for c in sorted(marked)
                for d, _, fs in os.walk(base + str(c))
                for f in fs
            ]
        elif st.local:  # os.walk: fsspec's find stats every file
            found = [os.path.join(d, f)[len(base) :] for d, _, fs in os.walk(base) for f in fs]
        else:
            found = []
            with contextlib.suppress(FileNotFoundError, NotADirectoryError):
                found = [p[len(base) :] for p in st.fs.find(base) if p.startswith(base)]
        for rel in found:
            parts = rel.split("/")
            if len(parts) == 3 and all(x.isdigit() for x in parts):
                files.setdefault(int(parts[0]), set()).add((int(parts[1]), int(parts[2])))
        # the markers (written last) must hold their block's run indices
        runs = self._small("run", marked)
        good = set()
        for c, got in runs.items():
            lo = c * lay.chunk_runs
            if np.array_equal(got, np.arange(lo, lo + lay.chunk_runs)):
                good.add(c)
            else:
                self.reject_chunk(c, "run marker does not hold the chunk's runs")
        shared: dict[int, frozenset[int]] = dict.fromkeys(good, frozenset())
        if lay.twin:
            flags = self._small("nf_blocks", good)
            for c in list(good):
                row = flags.get(c)
                if row is None or not (np.all(row == row[:1]) and np.isin(row[0], (0, 1)).all()):
                    if row is not None:
                        self.reject_chunk(c, "nf_blocks are not one row of 0/1 flags")
                    good.discard(c)
                    continue
                shared[c] = frozenset(int(s) for s in np.nonzero(row[0] == 1)[0])
        ok = set()
        for c in good:
            own = {
                (r, s)
                for r in range(len(lay.names))
                for s in range(lay.sample_blocks)
                if s not in shared[c]
            }
            if own <= files.get(c, set()):
                ok.add(c)
            else:  # the marker is written last: a chunk with one is finished, and was damaged
                self.reject_chunk(
                    c, f"{len(own - files.get(c, set()))} residual chunk files missing"
                )
        self.shared = {c: shared[c] for c in ok}
        return ok

    def reject_chunk(self, c: int, why: str) -> None:
        """Record, log and delete chunk ``c`` (marker first, then its residual chunks)."""
        st = self.store
        st.rejected.append((f"{self.key}/{c}", why))
        log.warning(
            "cache chunk %s of %s rejected (%s); it will be rebuilt", c, st.entry_url(self.key), why
        )
        with contextlib.suppress(Exception):
            st.fs.rm_file(st._p(self.key, "run", "c", str(c)))
        with contextlib.suppress(Exception):
            st.fs.rm(st._p(self.key, "residuals", "c", str(c)), recursive=True)

    def read(
        self,
        chunks: Sequence[int],
        residuals: Sequence[int],
        samples: slice,
        dest: Callable[[int], np.ndarray | None] | None = None,
    ) -> dict[int, np.ndarray]:
        """Chunks ``chunks`` (present ones) of the wanted residual rows and samples.

        Returns chunk → array ``(chunk_runs, len(residuals), len(samples))``: ``dest(c)`` when
        ``dest`` gives one for chunk ``c`` (a writable array of that shape, of the stored dtype
        or a wider float: the values are decoded straight into it, widened exactly), else a new
        array in the stored dtype. A chunk that fails to decode (CRC-32C, Blosc, length) is
        rejected and left out (its ``dest`` array then holds part of it); a twin's chunk whose
        shared blocks the NF entry cannot give is left out (not rejected).
        """
        lay = self.layout
        sel = list(residuals)
        out: dict[int, np.ndarray] = {}
        # only chunks inside the runs this entry object knows
        chunks = [c for c in chunks if (c + 1) * lay.chunk_runs <= self.n_runs]
        lo_s, hi_s = samples.start or 0, samples.stop
        sc = lay.sample_chunk
        blocks = range(lo_s // sc, -(-hi_s // sc)) if hi_s > lo_s else range(0)
        dtype = np.dtype(lay.dtype).newbyteorder("<")
        scratch = np.empty(lay.chunk_runs * sc, dtype=dtype)  # one decode buffer per call
        with _blosc_one_thread():
            for c in chunks:
                shared = self.shared.get(c, frozenset())
                keys = [(j, r, b) for j, r in enumerate(sel) for b in blocks if b not in shared]
                cache = self.block_cache if self.block_cache is not None else {}
                todo = [k for k in keys if (self.key, c, k[1], k[2]) not in cache]
                try:
                    files = self._raw([f"residuals/c/{c}/{r}/{b}" for _, r, b in todo])
                    got = dict(zip(todo, files, strict=True))
                    raws = [got.get(k) for k in keys]
                    block = dest(c) if dest is not None else None
                    if block is None:
                        block = np.empty((lay.chunk_runs, len(sel), hi_s - lo_s), dtype=lay.dtype)
                    for (j, r, b), raw in zip(keys, raws, strict=True):
                        ck = (self.key, c, r, b)
                        if raw is None:  # decoded earlier in this call (a block twins share)
                            vals = cache[ck]
                        else:
                            keep = self.block_cache is not None and b in self.cache_blocks
                            # a kept block gets its own array; the others share one buffer
                            vals = _decode_chunk(
                                raw, dtype, lay.chunk_runs * sc, None if keep else scratch
                            ).reshape(-1, sc)
                            if keep and self.block_cache is not None:
                                self.block_cache[ck] = vals
                        a0, a1 = max(b * sc, lo_s), min((b + 1) * sc, hi_s)
                        block[:, j, a0 - lo_s : a1 - lo_s] = vals[:, a0 - b * sc : a1 - b * sc]
                except (ValueError, FileNotFoundError, OSError) as exc:
                    self.reject_chunk(c, f"{type(exc).__name__}: {str(exc)[:120]}")
                    continue
                out[c] = block
        # a twin's shared blocks: the NF entry's, bit for bit (checked when they were written)
        need = {c: self.shared.get(c, frozenset()) for c in out}
        need = {c: b for c, b in need.items() if b}
        if need:
            nf = self.nf
            ok = nf is not None and all(c in self.nf_present for c in need)
            got = nf.read(list(need), sel, samples) if ok and nf is not None else {}
            s0 = samples.start or 0
            for c, blocks in need.items():
                if c not in got:
                    # NF's chunk is gone (damaged, pruned): this chunk cannot be completed
                    self.nf_present.discard(c)
                    self.reject_chunk(c, "its time blocks before the onset were NF's, now gone")
                    out.pop(c, None)
                    continue
                for b in blocks:
                    a = max(b * lay.sample_chunk, s0) - s0
                    z = min((b + 1) * lay.sample_chunk, samples.stop) - s0
                    if z > a:
                        out[c][:, :, a:z] = got[c][:, :, a:z]
        return out

    def write(
        self, c: int, values: np.ndarray, runs: Sequence[int], nf: np.ndarray | None = None
    ) -> Entry:
        """Write chunk ``c`` (``values`` (chunk_runs, residuals, samples)), marker last.

        For a twin, ``nf`` (NF's values of the same chunk, at the stored dtype) lets every time
        block bit-identical to NF's be stored once, in the NF entry.
        """
        lay = self.layout
        lo = c * lay.chunk_runs
        if tuple(runs) != tuple(range(lo, lo + lay.chunk_runs)):
            raise BankError(f"chunk {c} of entry {self.key[:12]}: runs {list(runs)[:4]}...")
        want = (lay.chunk_runs, len(lay.names), lay.n_samples)
        if values.shape != want:
            raise BankError(
                f"chunk {c} of entry {self.key[:12]}: values of shape {values.shape}, "
                f"expected {want}"
            )
        values = np.ascontiguousarray(values, dtype=lay.dtype)
        flags = np.zeros(lay.sample_blocks, dtype=np.int8)
        if lay.twin and nf is not None and nf.shape == values.shape:
            nf = np.asarray(nf, dtype=values.dtype)
            bits = np.dtype(f"u{values.dtype.itemsize}")
            for b in range(lay.sample_blocks):
                blk = slice(b * lay.sample_chunk, (b + 1) * lay.sample_chunk)
                # bit for bit, as unsigned integers (array_equal on the floats would equate -0.0
                # and 0.0, and tell NaNs apart), on views: no copy of either block
                if np.array_equal(values[..., blk].view(bits), nf[..., blk].view(bits)):
                    flags[b] = 1
        entry = self.store.grow(self, lo + lay.chunk_runs)
        entry.last_shared = tuple(int(b) for b in np.nonzero(flags == 1)[0])
        # the chunk files are encoded here, by the codec chain of the validated metadata, and
        # written whole (a local file through a temporary name): Zarr's array assignment costs
        # 1.58 ms of CPU per 96 KiB chunk file, this 0.43 ms (bench/bench_bank.py --write);
        # tests/bank/test_hostile_chunks.py checks the bytes equal Zarr's own
        sc, put = lay.sample_chunk, self.store.put
        scratch = np.empty((lay.chunk_runs, sc), dtype=np.dtype(lay.dtype).newbyteorder("<"))
        try:
            with _blosc_one_thread():
                for b in np.nonzero(flags == 0)[0]:
                    s0, s1 = int(b) * sc, min((int(b) + 1) * sc, lay.n_samples)
                    for r in range(len(lay.names)):
                        put(
                            f"{self.key}/residuals/c/{c}/{r}/{int(b)}",
                            _encode_chunk(values[:, r, s0:s1], lay.dtype, sc, scratch),
                        )
            if lay.twin:
                row = np.broadcast_to(flags, (lay.chunk_runs, lay.sample_blocks))
                put(f"{self.key}/nf_blocks/c/{c}/0", _with_crc(row.astype("<i1").tobytes()))
            # the run marker last: a chunk with one is whole
            marker = np.arange(lo, lo + lay.chunk_runs, dtype="<i8").tobytes()
            put(f"{self.key}/run/c/{c}", _with_crc(marker))
        except OSError as exc:
            raise BankError(
                f"cannot write cache entry {self.store.entry_url(self.key)}: {exc}"
            ) from None
        return entry


@contextlib.contextmanager
def _blosc_one_thread() -> Iterator[None]:
    """Blosc without its thread pool while the store encodes or decodes: a 96 KiB chunk codes
    faster on one thread (decode 0.07 against 0.09 ms, 0.07 against 0.11 ms of CPU, measured
    on these residuals) and the bank's workers already keep every core busy. The flag is
    numcodecs' documented switch, restored on exit."""
    from numcodecs import blosc

    old = blosc.use_threads
    blosc.use_threads = False
    try:
        yield
    finally:
        blosc.use_threads = old


def _with_crc(data: bytes) -> bytes:
    """``data`` followed by its CRC-32C, little-endian: Zarr's ``crc32c`` codec."""
    import crc32c

    return data + crc32c.crc32c(data).to_bytes(4, "little")


@lru_cache(maxsize=2)
def _blosc(typesize: int) -> Any:
    from numcodecs import Blosc

    return Blosc(cname="zstd", clevel=ZSTD_LEVEL, shuffle=Blosc.BITSHUFFLE, typesize=typesize)


def _encode_chunk(
    values: np.ndarray, dtype: str, sample_chunk: int, scratch: np.ndarray | None = None
) -> bytes:
    """One ``residuals`` chunk file: ``values`` ``(chunk_runs, samples)`` at ``dtype``, padded
    with NaN (the fill value) to ``sample_chunk`` samples as Zarr pads an edge chunk, through
    the entry's codecs: bytes little-endian, Blosc (zstd, bit shuffle), CRC-32C. ``scratch``, a
    ``(chunk_runs, sample_chunk)`` array of the little-endian ``dtype``, is where a
    non-contiguous block is gathered (one buffer for a whole chunk's files, not one each)."""
    dt = np.dtype(dtype).newbyteorder("<")
    n = values.shape[1]
    if n < sample_chunk or not (values.flags.c_contiguous and values.dtype == dt):
        if scratch is None or scratch.shape != (values.shape[0], sample_chunk):
            scratch = np.empty((values.shape[0], sample_chunk), dtype=dt)
        np.copyto(scratch[:, :n], values, casting="unsafe")  # exact: at the stored dtype already
        scratch[:, n:] = np.nan  # Zarr's fill of an edge chunk (nothing for a whole one)
        data = scratch
    else:
        data = values
    return _with_crc(bytes(_blosc(dt.itemsize).encode(data)))


def _decode_chunk(raw: bytes, dtype: np.dtype, n: int, out: np.ndarray | None = None) -> np.ndarray:
    """One ``residuals`` chunk file decoded by this entry's codec chain (validated metadata:
    bytes little-endian, Blosc, CRC-32C), without Zarr's per-chunk machinery: the CRC-32C of
    the encoded bytes first, then the Blosc frame's length, then Blosc, into ``out`` (``n``
    values of ``dtype``) when given. ValueError when any fails."""
    import crc32c
    from numcodecs import blosc

    if len(raw) < 5:
        raise ValueError(f"chunk of {len(raw)} bytes")
    frame = memoryview(raw)[:-4]
    if crc32c.crc32c(frame) != int.from_bytes(raw[-4:], "little"):
        raise ValueError("CRC-32C of the chunk")
    try:
        nbytes, cbytes, _ = blosc._cbuffer_sizes(frame)
        if nbytes != n * dtype.itemsize or cbytes != len(frame):
            raise ValueError(f"a frame of {nbytes} bytes ({cbytes} encoded), expected {n} values")
        if out is None:
            out = np.empty(n, dtype=dtype)
        blosc.decompress(frame, out)
    except Exception as exc:  # a Blosc frame that does not decode (RuntimeError, ValueError)
        raise ValueError(f"Blosc: {exc}") from None
    return out


_AGE_UNITS = {"s": 1, "m": 60, "min": 60, "h": 3600, "d": 86400, "w": 7 * 86400}


def parse_size(text: str, where: str = "--max-size") -> int:
    """Bytes of a size such as ``5GB``, ``800MiB``, ``120M`` or ``2e9``: the grammar of
    ``--max-memory`` (K, M, G, T are powers of 1024, with or without ``i``/``B``); 0 allowed.
    :class:`~ehafdi.errors.ConfigError` naming ``where`` otherwise."""
    import re

    from ehafdi.errors import ConfigError

    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*([KMGT]i?B?|B)?\s*", str(text))
    value = None
    if m is not None:
        scale = {"": 1, "B": 1, "K": 2**10, "M": 2**20, "G": 2**30, "T": 2**40}
        value = float(m.group(1)) * scale[(m.group(2) or "").rstrip("B").rstrip("i")]
    if value is None or not 0 <= value < 2**62:
        raise ConfigError(
            f"{where} {str(text)[:40]!r}: expected a size such as 5GB, 800MiB or 2e9 (bytes)"
        )
    return int(value)


def _number_unit(text: str) -> tuple[float, str] | None:
    import re

    m = re.fullmatch(r"\s*([0-9]+(?:\.[0-9]*)?|\.[0-9]+)\s*([A-Za-z]*)\s*", text)
    if not m:
        return None
    return float(m.group(1)), m.group(2).lower()


def parse_age(text: str, where: str = "--older-than") -> float:
    """Seconds of an age such as ``30d``, ``12h``, ``2w``, ``90m`` or ``45s``;
    :class:`~ehafdi.errors.ConfigError` naming ``where`` otherwise."""
    from ehafdi.errors import ConfigError

    got = _number_unit(str(text))
    if got is None or got[1] not in _AGE_UNITS or not math.isfinite(got[0]):
        raise ConfigError(
            f"{where} {str(text)[:40]!r}: expected an age such as 30d, 12h, 2w, 90m or 45s"
        )
    return got[0] * _AGE_UNITS[got[1]]
