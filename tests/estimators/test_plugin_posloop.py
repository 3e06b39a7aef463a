"""The example dual-EKF plugin ``plugins/ehafdi-posloop`` (a model of its own on ehafdi's engine):
found through its entry point and as a directory plugin, listed by ``ehafdi estimators``, passing
``check_estimator`` (its analytic Jacobians included), and its residuals reaching ``ehafdi dmatrix``
and ``ehafdi roc``. And a plugin-style copy of E3's model gives E3's residuals bit for bit."""

from __future__ import annotations

import json
from importlib import metadata
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from ehafdi.cli.app import app
from ehafdi.errors import PluginError
from ehafdi.estimators import load_registry
from ehafdi.estimators.checks import check_estimator, check_jacobians
from ehafdi.estimators.dekf import E3
from ehafdi.plant import simulate
from ehafdi.scenario import Scenario

SRC = Path(__file__).resolve().parents[2] / "plugins" / "ehafdi-posloop" / "src"
SC = Scenario()


def _installed() -> bool:
    try:
        metadata.distribution("ehafdi-posloop")
    except metadata.PackageNotFoundError:
        return False
    return True


@pytest.mark.skipif(not _installed(), reason="pip install -e plugins/ehafdi-posloop (CI does)")
def test_listed_through_its_entry_point():
    reg = load_registry(env=False)
    assert reg.errors == []
    info = reg.info("Q1")
    assert (info.plugin, info.origin) == ("posloop", "ehafdi-posloop 0.1.0")
    assert reg.owner_of("Kq") == "Q1"
    out = CliRunner().invoke(app, ["estimators", "--json"])
    assert out.exit_code == 0, out.output
    assert "Q1" in {e["name"] for e in json.loads(out.stdout)["estimators"]}
    out = CliRunner().invoke(app, ["estimators", "--plugins", str(SRC), "--json"])


def test_loads_as_a_directory_plugin_and_passes_check_estimator():
    reg = load_registry([SRC], entry_points=False, env=False)
    assert reg.errors == [] and reg.names() == ["Q1"]
    cls = reg.get("Q1")
    sim = simulate(SC, runs=3)
    out = check_estimator(cls, SC, sim.measurements)  # the Jacobian check included
    assert out.names == ("Rpq", "Kq", "Bq") and np.isfinite(out.values).all()


def test_check_jacobians_catches_a_wrong_entry(monkeypatch):
    from ehafdi_posloop import POSLOOP

    cfg = reg_cls().Config()
    prm = POSLOOP.get("pack")(SC.plant, cfg)
    x0 = POSLOOP.get("equilibrium")(SC.plant, SC.reference.x0, prm)
    check_jacobians(POSLOOP, x0, SC.reference.x0, np.zeros(2), prm)
    from ehafdi.estimators.dekf import _filter

    real = _filter.model_jacobians

    def wrong(*a):
        f, A, Fth, Fu = real(*a)
        A = A.copy()
        A[3, 0] *= 1.01  # a 1 % error in one entry
        return f, A, Fth, Fu

    monkeypatch.setattr(_filter, "model_jacobians", wrong)
    with pytest.raises(PluginError, match=r"df/dx\[:, 0\] \(x\) row 3"):
        check_jacobians(POSLOOP, x0, SC.reference.x0, np.zeros(2), prm)


def reg_cls():
    return load_registry([SRC], entry_points=False, env=False).get("Q1")


def test_residuals_reach_dmatrix_and_roc(tmp_path):
    # a directory plugin (no install needed); --jobs 1: the kernels this process compiled serve
    hyp = tmp_path / "q.hyp"
    hyp.write_text(
        "hypothesis DQ targets F2\n  abs(mean(Rpq, 30)) > Tq\nsweep Tq = 0.5 .. 2.5 step 0.5\n"
        "magnitudes F2 = 5\nfas NF\n"
    )
    base = ["--plugins", str(SRC), "--cache-dir", str(tmp_path / "c"), "--runs", "2", "--jobs", "1"]
    r = CliRunner().invoke(app, ["dmatrix", *base, "--residuals", "Rx3,Rpq,Kq,Bq", "--json"])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert doc["residuals"] == ["Rx3", "Rpq", "Kq", "Bq"]
    assert len(doc["matrix"]) == len(doc["faults"]) and all(len(r) == 4 for r in doc["matrix"])
    r = CliRunner().invoke(app, ["roc", "--hyp", str(hyp), *base, "--json"])
    assert r.exit_code == 0, r.output
    assert "DQ" in r.stdout


@pytest.mark.parametrize("runs", [1, 11])
def test_a_plugin_copy_of_e3s_model_gives_e3s_bits(runs):
    from tests.estimators.e3_copy_model import E3Copy

    m = simulate(SC, runs=runs).measurements
    a, b = E3(SC).run(m), E3Copy(SC).run(m)
    assert a.values.tobytes() == b.values.tobytes()


def test_the_docs_show_the_shipped_files():
    """docs/plugins.md's worked example is the plugin's two files, character for character."""
    doc = (Path(__file__).resolve().parents[2] / "docs" / "plugins.md").read_text()
    for name in ("estimator.py", "equations.py"):
        head = f"`plugins/ehafdi-posloop/src/ehafdi_posloop/{name}`:\n\n```python\n"
        assert head in doc, name
        block = doc.split(head, 1)[1].split("```\n", 1)[0]
        assert block == (SRC / "ehafdi_posloop" / name).read_text(), name
