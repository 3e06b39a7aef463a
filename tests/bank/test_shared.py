"""A shared store: Dask workers write their own chunks (the client writes nothing), and two
processes building the same entries at once split the chunks between them (claim files)."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from bank_fakes import CurrentResidual, PosResidual, markers, short_scenario

from ehafdi.bank import ResidualBank, make_executor
from ehafdi.bank.store import Entry, ZarrStore
from ehafdi.scenario import NF, FaultCase

HERE = Path(__file__).parent


def _no_writes(monkeypatch) -> None:
    """Make every write of the bank's store raise in this process (the workers are others)."""
    import zarr.storage

    def boom(*a, **k):
        raise AssertionError("the client wrote to the store")

    for name in ("ensure_writable", "create_entry", "touch", "claim", "grow", "remove",
                 "clear", "prune", "reject_entry", "_create_exclusive"):  # fmt: skip
        monkeypatch.setattr(ZarrStore, name, boom)
    for name in ("write", "reject_chunk"):
        monkeypatch.setattr(Entry, name, boom)
    for cls in (zarr.storage.LocalStore, zarr.storage.FsspecStore):
        monkeypatch.setattr(cls, "set", boom)
        monkeypatch.setattr(cls, "delete", boom)


def test_dask_workers_write_their_own_chunks_and_the_client_writes_nothing(tmp_path, monkeypatch):
    distributed = pytest.importorskip("distributed")
    sc = short_scenario()
    ests = [PosResidual(sc), CurrentResidual(sc)]
    case = FaultCase("F4", 100.0)
    local = ResidualBank(tmp_path / "local", chunk_runs=2, storage="float64")
    want = local.residuals(sc, case, 6, ests)
    # worker processes must import the fake estimators' module: put its folder on their path
    here = str(HERE)
    monkeypatch.setenv("PYTHONPATH", here + ":" + ":".join(p for p in sys.path if p))
    shared = tmp_path / "shared"
    with distributed.LocalCluster(
        n_workers=2, processes=True, threads_per_worker=1, dashboard_address=":0"
    ) as cluster:
        ex = make_executor(scheduler=cluster.scheduler_address)
        try:
            bank = ResidualBank(shared, chunk_runs=2, storage="float64", shared=True)
            with monkeypatch.context() as m:
                _no_writes(m)
                got = bank.residuals(sc, case, 6, ests, executor=ex)
            pids = ex.client.run(lambda: __import__("os").getpid())
        finally:
            ex.shutdown()
    assert got.values.tobytes() == want.values.tobytes()  # local = Dask, bit for bit
    assert len(markers(shared)) == 2 * 3  # both entries, 3 chunks each, written by the workers
    # and read back by a plain local bank: nothing to compute
    again = ResidualBank(shared, chunk_runs=2, storage="float64")
    assert again.residuals(sc, case, 6, ests).values.tobytes() == want.values.tobytes()
    assert again.computed_chunks == 0 and len(pids) == 2
    assert not list(shared.rglob("claim-*"))  # every claim released


CHILD = """
import json, sys
sys.path.insert(0, {here!r})
from bank_fakes import SlowResidual, short_scenario
from ehafdi.bank import ResidualBank
from ehafdi.scenario import NF
sc = short_scenario()
bank = ResidualBank({root!r}, chunk_runs=2, storage="float64")
got = bank.residuals(sc, NF, 12, [SlowResidual(sc)])
print(json.dumps({{"computed": bank.computed_chunks, "sha": __import__("hashlib").sha256(
    got.values.tobytes()).hexdigest()}}))
"""


def test_two_processes_building_the_same_entry_split_the_chunks(tmp_path):
    import hashlib

    from bank_fakes import SlowResidual

    sc = short_scenario()
    root = tmp_path / "both"
    code = textwrap.dedent(CHILD.format(here=str(HERE), root=str(root)))
    procs = [
        subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
        for _ in range(2)
    ]
    outs = [json.loads(p.communicate(timeout=300)[0]) for p in procs]
    assert all(p.returncode == 0 for p in procs)
    ref = ResidualBank(tmp_path / "one", chunk_runs=2, storage="float64")
    want = ref.residuals(sc, NF, 12, [SlowResidual(sc)])
    sha = hashlib.sha256(want.values.tobytes()).hexdigest()
    assert [o["sha"] for o in outs] == [sha, sha]  # both got the same bits as a single build
    # no chunk computed twice: the six chunks split between the two (claim files)
    assert sum(o["computed"] for o in outs) == 6, outs
    assert len(markers(root)) == 6 and not list(root.rglob("claim-*"))
    again = ResidualBank(root, chunk_runs=2, storage="float64")
    np.testing.assert_array_equal(
        again.residuals(sc, NF, 12, [SlowResidual(sc)]).values, want.values
    )
    assert again.computed_chunks == 0
