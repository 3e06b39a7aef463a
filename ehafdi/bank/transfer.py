"""A chunk's residuals from a local worker to the bank through shared memory, not the pipe.

A process pool returns a result by pickling it into a bytes object, writing that through a pipe,
reading it into another bytes object and unpickling it into a third copy: for a bank chunk of
8 runs × 26 cases, 100 MB of float32 four times over, every copy into freshly mapped pages
(about 50 000 page faults a chunk). On a 2-core machine the parent's share of that runs on the
cores the workers compute on.

For a worker on the same machine (:class:`concurrent.futures.ProcessPoolExecutor`, such as
:class:`~ehafdi.bank.executors.LocalPool`), :func:`compute_shared` writes the chunk's validated,
storage-dtype arrays into one file of a RAM-backed folder (``/dev/shm``) with plain ``write``
calls and returns only where each array lies; :func:`receive` maps that file read-only, with
its page tables filled in one call (``MAP_POPULATE``), unlinks it, and gives the arrays as views
of the mapping, which lives as long as they do. The values are the same bits as
:func:`~ehafdi.bank.compute.compute_stored` returns.

The folder (:class:`Drop`) belongs to one bank call and is removed with whatever is left in it
(a cancelled or failed chunk's file) when the call ends. A folder left by a process that was
killed is removed by the next :class:`Drop` of the same user. Where shared memory is not there
or is full (a container's 64 MB ``/dev/shm``), the worker returns its arrays through the pipe
as before: :func:`compute_shared` falls back by itself, and :func:`receive` passes such a result
through.
"""

from __future__ import annotations

import contextlib
import mmap
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ehafdi.bank.compute import compute_stored
from ehafdi.estimators.base import Estimator
from ehafdi.scenario import FaultCase, Scenario

__all__ = ["Drop", "SharedChunk", "compute_shared", "receive"]

SHM_ROOT = Path("/dev/shm")
"""Where :class:`Drop` makes its folder: RAM-backed on Linux (tmpfs)."""
_PREFIX = "ehafdi-bank-"
_ALIGN = 64  # each array starts on a cache line of the mapping


@dataclass(frozen=True)
class SharedChunk:
    """Where a chunk's arrays lie in the shared file ``path`` (what a worker sends back).

    Attributes
    ----------
    path
        The file, ``size`` bytes.
    layout
        :func:`~ehafdi.bank.compute.compute_stored`'s structure (one list per part, one tuple
        per estimator) with each array replaced by ``(offset, dtype, shape)``.
    """

    path: str
    size: int
    layout: list[list[tuple[tuple[str, ...], tuple[int, str, tuple[int, ...]], float, float]]]


class Drop:
    """The folder one bank call's workers leave their chunks in; ``None`` path where there is no
    usable shared memory. Removed, with any file still in it, by :meth:`close`."""

    def __init__(self, root: Path | None = None) -> None:
        self.path: str | None = None
        root = SHM_ROOT if root is None else Path(root)
        if not root.is_dir() or not os.access(root, os.W_OK):
            return
        _remove_orphans(root)
        try:
            self.path = tempfile.mkdtemp(prefix=f"{_PREFIX}{os.getpid()}-", dir=root)
        except OSError:
            self.path = None

    def close(self) -> None:
        if self.path is not None:
            shutil.rmtree(self.path, ignore_errors=True)
            self.path = None


def _remove_orphans(root: Path) -> None:
    """Remove the folders of processes that no longer exist (a killed bank call's)."""
    with contextlib.suppress(OSError):
        for d in root.glob(f"{_PREFIX}*"):
            try:
                pid = int(d.name[len(_PREFIX) :].split("-", 1)[0])
                if d.stat().st_uid != os.getuid():
                    continue
                os.kill(pid, 0)  # raises ProcessLookupError when it is gone
            except ProcessLookupError:
                shutil.rmtree(d, ignore_errors=True)
            except (ValueError, PermissionError, OSError):
                continue


def compute_shared(
    drop: str | None,
    scenario: Scenario,
    runs: tuple[int, ...],
    parts: tuple[tuple[FaultCase, tuple[Estimator, ...]], ...],
    storage: str,
) -> SharedChunk | list:
    """:func:`~ehafdi.bank.compute.compute_stored`, its arrays written to a file in ``drop``.

    Returns a :class:`SharedChunk`, or ``compute_stored``'s own result when ``drop`` is
    ``None`` or the file cannot be written (no space left: tmpfs reports it on ``write``, so a
    full ``/dev/shm`` costs the pipe, never a crash).
    """
    out = compute_stored(scenario, runs, parts, storage)
    if drop is None:
        return out
    layout, arrays, size = [], [], 0
    for res in out:
        row = []
        for names, values, dt, t0 in res:
            size = -(-size // _ALIGN) * _ALIGN
            row.append((names, (size, values.dtype.str, values.shape), dt, t0))
            arrays.append((size, values))
            size += values.nbytes
        layout.append(row)
    try:
        fd, path = tempfile.mkstemp(dir=drop, suffix=".chunk")
    except OSError:  # the folder is gone (the call ended) or full
        return out
    try:
        with os.fdopen(fd, "wb", buffering=0) as f:
            for off, values in arrays:
                f.seek(off)
                view = memoryview(np.ascontiguousarray(values)).cast("B")
                while view:  # a write may take fewer bytes than asked
                    view = view[f.write(view) :]
            f.truncate(max(size, 1))
    except OSError:
        with contextlib.suppress(OSError):
            os.unlink(path)
        return out
    return SharedChunk(path, size, layout)


def receive(result: SharedChunk | list) -> list:
    """A worker's chunk result as ``compute_stored`` gives it: a :class:`SharedChunk`'s arrays
    as read-only views of its file, mapped and unlinked here; any other result as it is."""
    if not isinstance(result, SharedChunk):
        return result
    fd = os.open(result.path, os.O_RDONLY)
    try:
        # MAP_POPULATE: the page tables in one pass here, not one fault per 4 KiB page later
        flags = mmap.MAP_SHARED | getattr(mmap, "MAP_POPULATE", 0)
        mm = mmap.mmap(fd, max(result.size, 1), flags=flags, prot=mmap.PROT_READ)
    finally:
        os.close(fd)
        os.unlink(result.path)  # the mapping keeps the pages until the last view is gone

    def view(off: int, dtype: str, shape: tuple[int, ...]) -> np.ndarray:
        n = int(np.prod(shape))
        return np.frombuffer(mm, dtype, n, off).reshape(shape) if n else np.empty(shape, dtype)

    return [
        [(names, view(*where), dt, t0) for names, where, dt, t0 in row] for row in result.layout
    ]
