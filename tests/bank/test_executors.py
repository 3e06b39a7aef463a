"""Executors: inline, local pool and a real Dask LocalCluster give the same bits; bad options fail."""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from bank_fakes import CurrentResidual, PosResidual, short_scenario

from ehafdi.bank import InlineExecutor, ResidualBank, make_executor
from ehafdi.errors import ConfigError, ExecutorError
from ehafdi.scenario import FaultCase


def test_inline_executor_runs_and_reports_errors():
    ex = InlineExecutor()
    assert ex.submit(divmod, 7, 2).result() == (3, 1)
    fut = ex.submit(divmod, 1, 0)
    with pytest.raises(ZeroDivisionError):
        fut.result()
    ex.shutdown()
    with pytest.raises(RuntimeError):
        ex.submit(divmod, 1, 1)


@pytest.mark.parametrize("jobs", [0, -3, 1.5, True])
def test_bad_jobs(jobs):
    with pytest.raises(ConfigError, match="--jobs"):
        make_executor(jobs=jobs)


def _closed_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def test_unreachable_scheduler_is_one_clear_error():
    pytest.importorskip("distributed")
    from ehafdi.bank.executors import _dask_executor

    addr = f"tcp://127.0.0.1:{_closed_port()}"
    t = time.perf_counter()
    with pytest.raises(ExecutorError, match="cannot reach Dask scheduler") as err:
        _dask_executor(addr, timeout=1.0)
    took = time.perf_counter() - t
    assert addr in str(err.value) and "within 1 s" in str(err.value)
    assert "\n" not in str(err.value)
    # the stated timeout is honoured: the connection is abandoned at 1 s (Dask's own Client
    # took about twice its timeout); 1 s of slack for a loaded 2-core machine
    assert 1.0 <= took < 2.0, took


CHILD = """
import socket, sys, threading
from ehafdi.bank import make_executor
from ehafdi.errors import ExecutorError

def garbage_server():
    # answers like no Dask scheduler would: a frame length of 2^64 - 1 bytes
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen()
    def serve():
        while True:
            conn, _ = srv.accept()
            conn.sendall(b"\\xff" * 64)
    threading.Thread(target=serve, daemon=True).start()
    return srv.getsockname()[1]

def closed_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port

for addr in [f"tcp://127.0.0.1:{closed_port()}", f"tcp://127.0.0.1:{garbage_server()}",
             "foo://bar", "tcp://"]:
    try:
        make_executor(scheduler=addr)
    except ExecutorError as exc:
        print(exc)
    else:
        print("connected?", addr)
"""


def test_failed_scheduler_connections_leave_no_traceback_at_exit():
    # Dask's half-made Client used to print an 'Exception ignored in Client.__del__' traceback
    # (after a 10 s close) when the garbage collector or the interpreter's exit reached it
    pytest.importorskip("distributed")
    r = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert len(lines) == 4, r.stdout
    assert "cannot reach Dask scheduler" in lines[0]
    assert "answered, but not as a Dask scheduler" in lines[1], lines[1]
    assert all("is not a Dask scheduler address" in ln for ln in lines[2:]), lines
    assert all(len(ln) <= 300 for ln in lines)  # no scheduler text echoed whole
    assert "Traceback" not in r.stderr and "Exception ignored" not in r.stderr, r.stderr


def test_dask_local_cluster_matches_local(tmp_path, monkeypatch):
    distributed = pytest.importorskip("distributed")
    sc = short_scenario()
    ests = [PosResidual(sc), CurrentResidual(sc)]
    case = FaultCase("F3", 0.6)
    local = ResidualBank(tmp_path / "local", chunk_runs=2).residuals(sc, case, 6, ests)
    # worker processes must import the fake estimators' module: put its folder on their path
    here = str(Path(__file__).parent)
    monkeypatch.setenv("PYTHONPATH", here + ":" + ":".join(p for p in sys.path if p))
    with distributed.LocalCluster(
        n_workers=2, processes=True, threads_per_worker=1, dashboard_address=":0"
    ) as cluster:
        ex = make_executor(scheduler=cluster.scheduler_address)
        try:
            info = ex.client.scheduler_info()
            assert len(info["workers"]) == 2
            bank = ResidualBank(tmp_path / "dask", chunk_runs=2)
            remote = bank.residuals(sc, case, 6, ests, executor=ex)
        finally:
            ex.shutdown()
    assert bank.computed_chunks == 3 + 3  # FAKEPOS under F3 is its NF entry; FAKECUR is F3's
    np.testing.assert_array_equal(local.values, remote.values)


PLUGIN = """
from dataclasses import dataclass

from ehafdi.estimators import Estimator, EstimatorConfig


@dataclass(frozen=True)
class GainConfig(EstimatorConfig):
    gain: float = 1.0


class Gain(Estimator):
    name = "G1"
    consumes = ("x_c", "x_m")
    residuals = ("Rg1",)
    Config = GainConfig

    def run(self, measurements):
        u = self.inputs(measurements)
        e = u["x_m"] - self.config.gain * self.scenario.plant.K_pfb * u["x_c"]
        return self.output(e[:, None, :], u)


def register(registry):
    registry.add(Gain)
"""


def test_directory_plugin_estimators_reach_spawned_workers(tmp_path):
    """A directory plugin's module has a generated name that a spawned worker cannot import:
    the estimator pickles as (class file, scenario, config fields) and the worker loads the file."""
    from ehafdi.estimators import load_registry

    (tmp_path / "plug").mkdir()
    (tmp_path / "plug" / "gain.py").write_text(PLUGIN)
    reg = load_registry([tmp_path / "plug"])
    cls = reg.get("G1")
    assert cls.__module__.startswith("ehafdi_plugin_")
    sc = short_scenario()
    est = cls(sc, cls.Config(gain=0.5))  # a non-default config must survive the trip
    case = FaultCase("F1", 0.05)
    inline = ResidualBank(tmp_path / "a", chunk_runs=2).residuals(sc, case, 4, [est])
    ex = make_executor(jobs=2)
    try:
        pooled = ResidualBank(tmp_path / "b", chunk_runs=2).residuals(
            sc, case, 4, [est], executor=ex
        )
    finally:
        ex.shutdown()
    assert inline.values.tobytes() == pooled.values.tobytes()
