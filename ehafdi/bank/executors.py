"""Executors for Monte Carlo chunks: in-process, a local process pool, or a Dask cluster.

The bank accepts any :class:`concurrent.futures.Executor`. :func:`make_executor` builds the
usual ones: ``jobs=1`` runs chunks in the calling process; ``jobs=N`` a pool of ``N`` worker
processes (``spawn`` start, each with ``cores // N`` numba threads so that workers × threads ≈
cores); ``scheduler="tcp://host:8786"`` a Dask distributed client (the optional ``dask`` extra).
A chunk is a pure function of its arguments, so every executor gives the same bits.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from typing import Any

from ehafdi.errors import ConfigError, ExecutorError

__all__ = [
    "DaskExecutor",
    "InlineExecutor",
    "available_cores",
    "local_pool",
    "make_executor",
]


def available_cores() -> int:
    """CPU cores this process may use (affinity-aware)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


class InlineExecutor(Executor):
    """Runs each submitted call at once in the calling thread (``jobs=1``; no pickling)."""

    def __init__(self) -> None:
        self._shutdown = False

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Future:
        if self._shutdown:
            raise RuntimeError("cannot submit after shutdown")
        fut: Future = Future()
        try:
            fut.set_result(fn(*args, **kwargs))
        except BaseException as exc:  # handed to the caller through the future
            if isinstance(exc, KeyboardInterrupt | SystemExit):
                raise
            fut.set_exception(exc)
        return fut

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        self._shutdown = True


def _init_worker(numba_threads: int) -> None:
    # numba reads NUMBA_NUM_THREADS at import; set it before any kernel module is imported
    os.environ["NUMBA_NUM_THREADS"] = str(numba_threads)
    import sys

    if "numba" in sys.modules:  # already imported (e.g. fork start): cap the pool instead
        sys.modules["numba"].set_num_threads(numba_threads)


def local_pool(workers: int, *, cores: int | None = None) -> ProcessPoolExecutor:
    """A process pool of ``workers`` processes, each with ``max(1, cores // workers)`` numba threads.

    ``spawn`` start: a forked child would inherit numba's thread pool state from the parent.
    """
    import multiprocessing

    if workers < 1:
        raise ConfigError(f"--jobs must be a positive number of workers, got {workers}")
    cores = cores or available_cores()
    return ProcessPoolExecutor(
        max_workers=workers,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_init_worker,
        initargs=(max(1, cores // workers),),
    )


class DaskExecutor(Executor):
    """A :class:`concurrent.futures.Executor` over a Dask distributed client it owns.

    ``shutdown`` closes the client. Chunks are submitted with ``pure=False`` so that Dask never
    deduplicates two submissions.
    """

    def __init__(self, client: Any) -> None:
        self.client = client
        self._executor = client.get_executor(pure=False)

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Future:
        return self._executor.submit(fn, *args, **kwargs)

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        try:
            self._executor.shutdown(wait=wait and not cancel_futures)
        finally:
            self.client.close()


def make_executor(jobs: int | None = None, scheduler: str | None = None) -> Executor:
    """The executor the CLI options name.

    Parameters
    ----------
    jobs
        Local worker processes; ``None`` means every available core, ``1`` runs in-process.
    scheduler
        A Dask scheduler address (``tcp://host:port``); overrides ``jobs``.

    Raises
    ------
    ConfigError
        ``jobs`` is not a positive integer.
    ExecutorError
        The Dask extra is not installed or the scheduler cannot be reached.
    """
    if scheduler is not None:
        return _dask_executor(scheduler)
    if jobs is None:
        jobs = available_cores()
    if not isinstance(jobs, int) or isinstance(jobs, bool) or jobs < 1:
        raise ConfigError(f"--jobs must be a positive number of workers, got {jobs!r}")
    if jobs == 1:
        return InlineExecutor()
    return local_pool(jobs)


def _dask_executor(address: str, timeout: float = 5.0) -> DaskExecutor:
    try:
        from distributed import Client
    except ImportError:
        raise ExecutorError(
            f"--scheduler {address}: Dask is not installed; install it with pip install "
            f"'ehafdi[dask]'"
        ) from None
    try:
        client = Client(address, timeout=timeout, set_as_default=False)
    except (OSError, TimeoutError, ValueError, TypeError) as exc:
        raise ExecutorError(
            f"cannot reach Dask scheduler at {address!r} within {timeout:g} s "
            f"({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else 'no answer'})"
        ) from None
    return DaskExecutor(client)
