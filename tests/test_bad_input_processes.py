"""The ``ehafdi`` command under signals: no orphaned workers, Ctrl-C is one line and exit 130.

``ehafdi dmatrix --jobs 2`` on a fresh cache (the paper's scenario: minutes of work, so the
workers are busy compiling or computing when the signal comes) is started in its own process
group; once its two worker processes exist the test sends the signal and watches every
descendant with psutil. The library-level checks (GIL-holding workers, the watchdog alone,
SIGTERM) are in ``tests/bank/test_worker_lifetime.py``.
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

ENTRY = "from ehafdi.cli.app import main; main()"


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


def _workers(me) -> list:
    try:
        kids = me.children(recursive=True)
    except psutil.NoSuchProcess:
        return []
    out = []
    for k in kids:
        try:
            if "spawn_main" in " ".join(k.cmdline()):
                out.append(k)
        except psutil.Error:
            pass
    return out


def _start(tmp_path: Path):
    err = open(tmp_path / "stderr.txt", "w")  # a file: a surviving worker would hold a pipe
    proc = subprocess.Popen(
        [sys.executable, "-c", ENTRY, "dmatrix", "--jobs", "2", "--runs", "40",
         "--cache-dir", str(tmp_path / "cache")],
        stdout=subprocess.DEVNULL,
        stderr=err,
        start_new_session=True,
        preexec_fn=_sigint_default,
    )  # fmt: skip
    err.close()
    me = psutil.Process(proc.pid)
    end = time.monotonic() + 120
    while len(_workers(me)) < 2:
        assert proc.poll() is None, (tmp_path / "stderr.txt").read_text()
        assert time.monotonic() < end, "no workers started"
        time.sleep(0.05)
    time.sleep(1.0)  # past their start-up: importing, then busy in the bank's first calls
    return proc, me, me.children(recursive=True)


def _cleanup(proc, me, procs) -> None:
    for p in [*procs, me]:
        if _alive(p):
            try:
                p.kill()
            except psutil.NoSuchProcess:
                pass
    proc.wait(10)


def test_sigkill_to_dmatrix_leaves_no_worker(tmp_path):
    proc, me, procs = _start(tmp_path)
    try:
        os.kill(proc.pid, signal.SIGKILL)
        assert proc.wait(5) == -signal.SIGKILL
        end = time.monotonic() + 5.0
        while any(_alive(p) for p in procs) and time.monotonic() < end:
            time.sleep(0.05)
        assert [p.pid for p in procs if _alive(p)] == [], "workers outlived ehafdi"
    finally:
        _cleanup(proc, me, procs)


@pytest.mark.parametrize("group", [False, True], ids=["parent", "process-group"])
def test_ctrl_c_on_dmatrix_is_one_line_and_exit_130(tmp_path, group):
    proc, me, procs = _start(tmp_path)
    try:
        (os.killpg if group else os.kill)(proc.pid, signal.SIGINT)
        try:
            code = proc.wait(2.0)
        except subprocess.TimeoutExpired:
            pytest.fail("ehafdi ignored SIGINT for 2 s")
        err = (tmp_path / "stderr.txt").read_text()
        assert code == 130, err
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert lines == ["interrupted"], err  # one line: no traceback from it or its workers
        end = time.monotonic() + 1.0
        while any(_alive(p) for p in procs) and time.monotonic() < end:
            time.sleep(0.05)
        assert [p.pid for p in procs if _alive(p)] == []
        # nothing half-written: chunks are whole or absent
        assert not list((tmp_path / "cache").rglob("*.partial"))
    finally:
        _cleanup(proc, me, procs)
