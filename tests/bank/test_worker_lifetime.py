"""Worker processes never outlive their parent, and Ctrl-C stops a pool at once, quietly.

A parent process runs a 2-worker :func:`ehafdi.bank.local_pool` whose calls keep busy for a
minute (``bank_fakes.busy``: by default a C loop that holds the GIL, as a compiled kernel does,
so only a signal can end the worker early). Once both workers have started their call the test
signals the parent and watches the worker processes (and the pool's resource tracker) with
psutil: SIGKILL or SIGTERM to the parent must leave none alive 5 s later; SIGINT to the parent,
or to its whole process group as a terminal's Ctrl-C does, must end the parent with exit code 130
within 2 s, one line on stderr (the workers share it: no worker traceback) and no worker left.
A zombie counts as gone (it holds no memory; a container's init may be slow to reap it).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

psutil = pytest.importorskip("psutil")

HERE = Path(__file__).parent
ROOT = HERE.parents[1]
LINUX = sys.platform.startswith("linux")

PARENT = """
import sys

from bank_fakes import busy
from ehafdi.bank.executors import local_pool

if __name__ == "__main__":
    flags, hold, pdeathsig = sys.argv[1], sys.argv[2] == "1", sys.argv[3] == "1"
    pool = local_pool(2, pdeathsig=pdeathsig)
    try:
        try:
            futures = [pool.submit(busy, flags, 60.0, hold) for _ in range(4)]
            for f in futures:
                f.result()
        finally:
            pool.shutdown()  # as the bank's residuals_many does
    except KeyboardInterrupt:
        sys.stderr.write("interrupted\\n")
        sys.exit(130)
"""


def _sigint_default() -> None:
    """SIGINT at its default in the child, as in a terminal's foreground job: a shell without
    job control starts a background job (``pytest &``, a CI script's) with SIGINT ignored, and
    the child would inherit that and rightly ignore a Ctrl-C."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _alive(p) -> bool:
    try:
        return p.is_running() and p.status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def _wait_gone(procs, timeout: float) -> list[int]:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        left = [p.pid for p in procs if _alive(p)]
        if not left:
            return []
        time.sleep(0.05)
    return [p.pid for p in procs if _alive(p)]


class Parent:
    """The parent process, its workers (once both are busy) and every descendant."""

    def __init__(self, tmp_path: Path, *, hold_gil: bool = True, pdeathsig: bool = True):
        script = tmp_path / "parent.py"
        script.write_text(PARENT)
        self.flags = tmp_path / "flags"
        self.flags.mkdir()
        self.err_path = tmp_path / "stderr.txt"
        env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(HERE), str(ROOT)])}
        # stderr to a file, not a pipe: a surviving worker would hold a pipe open forever
        with open(self.err_path, "w") as err:
            self.proc = subprocess.Popen(
                [sys.executable, str(script), str(self.flags), str(int(hold_gil)),
                 str(int(pdeathsig))],
                stdout=subprocess.DEVNULL,
                stderr=err,
                env=env,
                start_new_session=True,  # its own process group, as a shell job has
                preexec_fn=_sigint_default,
            )  # fmt: skip
        self.procs: list = []
        self.me = psutil.Process(self.proc.pid)
        end = time.monotonic() + 120  # a cold start imports numpy and ehafdi in each worker
        while len(list(self.flags.iterdir())) < 2:
            assert self.proc.poll() is None, self.stderr()
            assert time.monotonic() < end, "workers did not start"
            time.sleep(0.05)
        self.workers = [psutil.Process(int(f.name.split("-")[1])) for f in self.flags.iterdir()]
        self.procs = self.me.children(recursive=True)
        assert {w.pid for w in self.workers} <= {p.pid for p in self.procs}

    def stderr(self) -> str:
        return self.err_path.read_text()

    def cleanup(self) -> None:
        # whatever the test found, leave no process behind (each by its own pid)
        for p in [*self.procs, self.me]:
            if _alive(p):
                try:
                    p.kill()
                except psutil.NoSuchProcess:
                    pass
        self.proc.wait(10)


@pytest.fixture
def parent(tmp_path, request):
    made: list[Parent] = []

    def make(**kw) -> Parent:
        p = Parent(tmp_path, **kw)
        made.append(p)
        return p

    yield make
    for p in made:
        p.cleanup()


@pytest.mark.skipif(not LINUX, reason="PR_SET_PDEATHSIG is Linux's; elsewhere the watchdog")
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM], ids=["SIGKILL", "SIGTERM"])
def test_workers_holding_the_gil_die_with_their_parent(parent, sig):
    p = parent(hold_gil=True)
    os.kill(p.proc.pid, sig)
    assert p.proc.wait(5) == -sig
    assert _wait_gone(p.procs, 5.0) == [], "workers outlived their parent"


def test_watchdog_alone_ends_orphaned_workers(parent):
    # without the parent-death signal (as on macOS/Windows): the lifeline pipe's end-of-file
    p = parent(hold_gil=False, pdeathsig=False)
    os.kill(p.proc.pid, signal.SIGKILL)
    assert p.proc.wait(5) == -signal.SIGKILL
    assert _wait_gone(p.workers, 5.0) == [], "the watchdog did not end the orphaned workers"


@pytest.mark.parametrize("group", [False, True], ids=["parent", "process-group"])
def test_sigint_stops_the_pool_at_once_with_one_line(parent, group):
    p = parent(hold_gil=True)
    t = time.monotonic()
    if group:
        os.killpg(p.proc.pid, signal.SIGINT)  # a terminal's Ctrl-C: every process of the job
    else:
        os.kill(p.proc.pid, signal.SIGINT)
    try:
        code = p.proc.wait(2.0)  # the stated bound: the parent must not wait for running calls
    except subprocess.TimeoutExpired:
        pytest.fail(f"the parent ignored SIGINT for 2 s; stderr: {p.stderr()!r}")
    took = time.monotonic() - t
    assert code == 130, p.stderr()
    assert p.stderr() == "interrupted\n", p.stderr()  # no worker traceback, no pool noise
    assert _wait_gone(p.procs, 1.0) == []
    assert took < 2.0


def test_orderly_shutdown_still_waits_for_running_calls(tmp_path):
    from bank_fakes import busy

    from ehafdi.bank.executors import local_pool

    pool = local_pool(2)
    try:
        warm = [pool.submit(busy, str(tmp_path), 0.0, False) for _ in range(2)]
        assert all(f.result(timeout=120) in pool.worker_pids() for f in warm)
        workers = [psutil.Process(pid) for pid in pool.worker_pids()]
        running = [pool.submit(busy, str(tmp_path), 0.5, False) for _ in range(3)]
    finally:
        pool.shutdown()  # no exception in flight: the usual orderly shutdown
    assert [f.result(timeout=0) in {w.pid for w in workers} for f in running] == [True] * 3
    assert _wait_gone(workers, 5.0) == []


def test_workers_spawned_by_a_thread_outlive_that_thread(tmp_path):
    # the parent-death signal is tied to the spawning thread: armed for a worker spawned by a
    # short-lived thread it would kill the worker when that thread ends (the pool arms it only
    # for the main thread's workers; the others rely on the watchdog)
    import threading

    from bank_fakes import busy

    from ehafdi.bank.executors import local_pool

    pool = local_pool(2)
    first: list = []

    def spawn_and_wait() -> None:
        # the workers start (and arm whatever they arm) while this thread lives, then it ends
        futures = [pool.submit(busy, str(tmp_path), 0.5, False) for _ in range(2)]
        first.extend(f.result(timeout=120) for f in futures)

    try:
        t = threading.Thread(target=spawn_and_wait)
        t.start()
        t.join()
        assert len(first) == 2 and set(first) <= set(pool.worker_pids())
        time.sleep(0.5)  # a death signal tied to the thread would have been delivered by now
        later = [pool.submit(busy, str(tmp_path), 0.0, False) for _ in range(4)]
        assert all(f.result(timeout=60) in pool.worker_pids() for f in later)
    finally:
        pool.shutdown()
