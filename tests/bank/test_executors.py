"""Executors: inline, local pool and a real Dask LocalCluster give the same bits; bad options fail."""

from __future__ import annotations

import socket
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
    addr = f"tcp://127.0.0.1:{_closed_port()}"
    t = time.perf_counter()
    with pytest.raises(ExecutorError, match="cannot reach Dask scheduler") as err:
        make_executor(scheduler=addr)
    assert addr in str(err.value) and "\n" not in str(err.value)
    assert time.perf_counter() - t < 30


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
