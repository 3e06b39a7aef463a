"""Executors for Monte Carlo chunks: in-process, a local process pool, or a Dask cluster.

The bank accepts any :class:`concurrent.futures.Executor`. :func:`make_executor` builds the
usual ones: ``jobs=1`` runs chunks in the calling process; ``jobs=N`` a pool of ``N`` worker
processes (``spawn`` start, each with ``cores // N`` numba threads so that workers × threads ≈
cores); ``scheduler="tcp://host:8786"`` a Dask distributed client (the optional ``dask`` extra).
A chunk is a pure function of its arguments, so every executor gives the same bits.

Worker processes never outlive their parent (:class:`LocalPool`). On Linux each worker asks the
kernel for SIGKILL when its parent dies (``prctl(PR_SET_PDEATHSIG)``, set in the worker
initializer, and only for workers spawned by the main thread: the kernel ties the signal to the
spawning *thread*); on every platform a watchdog thread in each worker blocks on a pipe whose only
writer is the parent, and ends the worker when it reads end-of-file (the parent exited, was killed,
or shut the pool down). SIGTERM to the parent ends it by default, and its workers with it. Workers
ignore SIGINT (it is blocked while they are spawned and ignored from their initializer on), so a
Ctrl-C on the terminal's process group reaches only the parent; the parent's KeyboardInterrupt
(or SystemExit) propagates, and :meth:`LocalPool.shutdown` called while it does cancels what is
pending and terminates the workers at once instead of waiting for running chunks (whose results
nobody would use). A Dask scheduler that cannot be reached within the stated timeout is one
:class:`~ehafdi.errors.ExecutorError` after that timeout (the client is connected in a helper
thread and discarded quietly).
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
from collections.abc import Callable
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from typing import Any

from ehafdi.errors import ConfigError, ExecutorError

__all__ = [
    "DaskExecutor",
    "InlineExecutor",
    "LocalPool",
    "available_cores",
    "local_pool",
    "make_executor",
    "same_host",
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


_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
ORPHAN_EXIT = 75
"""Exit status of a worker whose parent is gone (EX_TEMPFAIL: nothing of its work is kept)."""


def _set_parent_death_signal() -> bool:
    """Ask Linux for SIGKILL when this process's parent (thread) dies; ``False`` elsewhere.

    SIGKILL: a worker holds nothing to clean up (the parent writes every chunk), and only a
    signal that cannot be caught ends a worker busy in compiled code that holds the GIL.
    """
    if not sys.platform.startswith("linux"):
        return False
    sig = signal.SIGKILL
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0
    except (OSError, AttributeError):  # pragma: no cover - no libc prctl
        return False


def _watch_parent(lifeline: Any) -> None:
    # the parent never sends: recv returns only with end-of-file, when the parent's end closed
    with contextlib.suppress(EOFError, OSError):
        lifeline.recv()
    os._exit(ORPHAN_EXIT)


def _init_worker(numba_threads: int, parent: int, lifeline: Any, pdeathsig: bool) -> None:
    # Ctrl-C is the parent's to handle: a worker's KeyboardInterrupt would only print a traceback
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if hasattr(signal, "pthread_sigmask"):  # blocked while spawning (LocalPool._spawn_process)
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    if pdeathsig:
        _set_parent_death_signal()
    if os.getppid() != parent:  # the parent died before the death signal was armed
        os._exit(ORPHAN_EXIT)
    if lifeline is not None:  # portable fallback, and the only guard where prctl is missing
        threading.Thread(
            target=_watch_parent, args=(lifeline,), name="ehafdi-parent-watch", daemon=True
        ).start()
    # numba reads NUMBA_NUM_THREADS at import; set it before any kernel module is imported
    os.environ["NUMBA_NUM_THREADS"] = str(numba_threads)
    if "numba" in sys.modules:  # already imported (e.g. fork start): cap the pool instead
        sys.modules["numba"].set_num_threads(numba_threads)


class LocalPool(ProcessPoolExecutor):
    """A ``spawn`` process pool whose workers never outlive it or its process.

    Parameters
    ----------
    workers
        Worker processes.
    numba_threads
        numba threads per worker.
    pdeathsig
        Arm Linux's parent-death signal in workers spawned by the main thread (default). Off,
        only the watchdog pipe ends orphaned workers (a worker holding the GIL in compiled code
        then lives until that call returns); tests turn it off to check the watchdog alone.

    ``shutdown(wait=True)`` is the usual orderly shutdown. ``shutdown`` with
    ``cancel_futures=True``, or called while a KeyboardInterrupt or SystemExit propagates (the
    ``finally`` of a caller that was interrupted), cancels pending calls and terminates the
    workers without waiting for running ones: their results would be thrown away anyway.
    """

    def __init__(self, workers: int, numba_threads: int = 1, *, pdeathsig: bool = True) -> None:
        import multiprocessing

        ctx = multiprocessing.get_context("spawn")
        # one pipe, the parent keeps the only writer; each worker's watchdog holds a reader
        self._lifeline_r, self._lifeline_w = ctx.Pipe(duplex=False)
        self._pdeathsig = pdeathsig
        self._init_base = (max(1, int(numba_threads)), os.getpid(), self._lifeline_r)
        super().__init__(
            max_workers=workers,
            mp_context=ctx,
            initializer=_init_worker,
            initargs=(*self._init_base, pdeathsig),
        )

    def _spawn_process(self) -> None:
        # the parent-death signal fires when the spawning *thread* ends: arm it only for the
        # main thread's workers (the main thread lasts as long as the process)
        main = threading.current_thread() is threading.main_thread()
        self._initargs = (*self._init_base, self._pdeathsig and main)
        # SIGINT blocked across the spawn: the child inherits the mask, so a Ctrl-C while it
        # starts up is held (and dropped once its initializer ignores SIGINT)
        mask = getattr(signal, "pthread_sigmask", None)
        old = mask(signal.SIG_BLOCK, {signal.SIGINT}) if mask else None
        try:
            super()._spawn_process()  # type: ignore[misc]
        finally:
            if mask:
                mask(signal.SIG_SETMASK, old)

    def worker_pids(self) -> list[int]:
        """Process ids of the workers started so far (for tests and diagnostics)."""
        return list((getattr(self, "_processes", None) or {}).keys())

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        exc = sys.exc_info()[1]
        if not (cancel_futures or isinstance(exc, KeyboardInterrupt | SystemExit)):
            super().shutdown(wait=wait)
            if wait:
                self._close_lifeline()
            return
        procs = list((getattr(self, "_processes", None) or {}).values())
        super().shutdown(wait=False, cancel_futures=True)
        self._close_lifeline()  # idle workers' watchdogs end them; busy ones get SIGTERM
        for p in procs:
            with contextlib.suppress(OSError, ValueError, AttributeError):
                p.terminate()
        for p in procs:
            with contextlib.suppress(OSError, ValueError, AttributeError, AssertionError):
                p.join(timeout=1.0)  # SIGTERM's default action: gone in milliseconds
                if p.is_alive():
                    p.kill()
                    p.join(timeout=1.0)

    def _close_lifeline(self) -> None:
        for end in (self._lifeline_w, self._lifeline_r):
            with contextlib.suppress(OSError):
                end.close()


def local_pool(workers: int, *, cores: int | None = None, pdeathsig: bool = True) -> LocalPool:
    """A process pool of ``workers`` processes, each with ``max(1, cores // workers)`` numba threads.

    ``spawn`` start: a forked child would inherit numba's thread pool state from the parent.
    The workers end with their parent (:class:`LocalPool`).
    """
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ConfigError(f"jobs must be a positive number of workers, got {workers!r}")
    cores = cores or available_cores()
    return LocalPool(workers, max(1, cores // workers), pdeathsig=pdeathsig)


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
        # interrupted (a KeyboardInterrupt or SystemExit in flight): do not wait for the cluster
        stop = cancel_futures or isinstance(sys.exc_info()[1], KeyboardInterrupt | SystemExit)
        try:
            self._executor.shutdown(wait=wait and not stop)
        finally:
            if stop:
                self.client.close(timeout=2)
            else:
                self.client.close()


def same_host(executor: Executor | None) -> bool:
    """Whether ``executor``'s workers are other processes of this machine: a
    :class:`~concurrent.futures.ProcessPoolExecutor` (such as :class:`LocalPool`), or an executor
    that says so with a true ``same_host`` attribute (one that wraps such a pool). The bank then
    takes their chunks through shared memory (:mod:`ehafdi.bank.transfer`)."""
    if isinstance(executor, ProcessPoolExecutor):
        return True
    return bool(getattr(executor, "same_host", False))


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
    _check_address(address)
    # Client(timeout=t) can take about twice t to fail (connect, then the handshake, then a
    # close), and a half-made client's __del__ prints a traceback at exit: connect in a helper
    # thread, wait exactly `timeout`, and discard a client that fails or comes too late quietly
    state: dict[str, Any] = {}
    lock = threading.Lock()

    def connect() -> None:
        client = Client.__new__(Client)
        try:
            client.__init__(address, timeout=timeout, set_as_default=False)
        except BaseException as exc:  # any failure (even a MemoryError from a garbled reply)
            _discard_client(client)
            with lock:
                state["error"] = exc
            return
        with lock:
            if state.get("abandoned"):
                _discard_client(client)
            else:
                state["client"] = client

    worker = threading.Thread(target=connect, name="ehafdi-dask-connect", daemon=True)
    worker.start()
    worker.join(timeout)
    with lock:
        client = state.get("client")
        exc = state.get("error")
        if client is None:
            state["abandoned"] = True
    if client is not None:
        return DaskExecutor(client)
    if exc is None:
        raise ExecutorError(
            f"cannot reach Dask scheduler at {address!r} within {timeout:g} s (no answer)"
        )
    text = str(exc).splitlines()[0] if str(exc) else ""
    why = f"{type(exc).__name__}: {text}" if text else type(exc).__name__
    if len(why) > 160:  # one line: a scheduler's error text is not echoed whole
        why = why[:157] + "..."
    if isinstance(exc, OSError | TimeoutError):
        raise ExecutorError(
            f"cannot reach Dask scheduler at {address!r} within {timeout:g} s ({why})"
        )
    raise ExecutorError(
        f"cannot use Dask scheduler at {address!r}: it answered, but not as a Dask scheduler "
        f"({why})"
    )


def _check_address(address: str) -> None:
    """Raise :class:`ExecutorError` unless ``address`` parses as a Dask address with a host."""
    from distributed.comm.addressing import parse_address, parse_host_port
    from distributed.comm.registry import get_backend

    try:
        scheme, loc = parse_address(address)
        get_backend(scheme)
        if scheme in ("tcp", "tls"):
            host, _port = parse_host_port(loc, 8786)
            if not host:
                raise ValueError("no host")
    except (ValueError, TypeError) as exc:
        why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ExecutorError(
            f"--scheduler {address!r} is not a Dask scheduler address, e.g. tcp://host:8786 "
            f"({why[:120]})"
        ) from None


def _discard_client(client: Any) -> None:
    """Close a Dask client that failed or is not wanted, briefly and without a word."""
    with contextlib.suppress(BaseException):
        client.close(timeout=1)
    with contextlib.suppress(BaseException):
        client._loop_runner.stop()
    # Client.__del__ closes again unless the loop was never set: a second close of a half-made
    # client waits 10 s and prints a traceback from the garbage collector
    with contextlib.suppress(BaseException):
        client._Client__loop = None
