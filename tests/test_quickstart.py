"""The notebook flow of docs/quickstart.md ("From Python") runs as printed.

The test executes exactly the ``python`` code block(s) of the page, in a folder holding what the
page's earlier steps leave there: ``my.toml`` (step 1; here a 1.2 s scenario so that the page's
run counts finish in seconds) and the shipped ``hypotheses/``.
"""

from __future__ import annotations

import re
import shutil
from pathlib import Path

from ehafdi.scenario import FaultTiming, MonteCarloSpec, Scenario, TimingSpec, scenario_to_toml
from ehafdi.study.dmatrix import DMatrixStudy, LogicStudy
from ehafdi.study.residuals import ResidualStudy
from ehafdi.study.roc import RocStudy

REPO = Path(__file__).resolve().parents[1]
PAGE = REPO / "docs" / "quickstart.md"


def python_blocks(markdown: str) -> list[str]:
    """The bodies of the page's ```python fenced blocks, in order."""
    return re.findall(r"^```python\n(.*?)^```$", markdown, flags=re.M | re.S)


def test_the_page_has_one_python_block_that_builds_one_session():
    blocks = python_blocks(PAGE.read_text())
    assert len(blocks) == 1
    assert blocks[0].count("Session(") == 1  # one composition root, the studies chain on it


def test_the_notebook_flow_runs_as_printed(tmp_path, monkeypatch, capsys):
    sc = Scenario(
        timing=TimingSpec(dt=1e-4, t_end=1.2, steady_start=0.8),
        faults=FaultTiming(onset=0.4, full=0.6),
        monte_carlo=MonteCarloSpec(seed=11),
    )
    (tmp_path / "my.toml").write_text(scenario_to_toml(sc))
    shutil.copytree(REPO / "hypotheses", tmp_path / "hypotheses")
    monkeypatch.chdir(tmp_path)
    ns: dict = {}
    (code,) = python_blocks(PAGE.read_text())
    exec(compile(code, str(PAGE), "exec"), ns)  # the page's own lines, nothing else

    s = ns["s"]
    assert isinstance(ns["res"], ResidualStudy) and isinstance(ns["dm"], DMatrixStudy)
    assert isinstance(ns["logic"], LogicStudy) and isinstance(ns["roc"], RocStudy)
    assert ns["res"].scenario == sc and len(ns["res"].runs) == 4
    # the chain shares one bank: the logic study simulated nothing (the D-matrix's runs were read)
    assert ns["dm"].timings["runs_computed"] > 0
    assert ns["logic"].dmatrix.timings["runs_computed"] == 0
    assert ns["logic"].logic.to_json() == ns["dm"].logic.to_json()
    assert (tmp_path / "bank").is_dir()
    # what the page prints: the shift line, the groups, the ROC summary
    out = capsys.readouterr().out
    assert "Rx3 shift under F1:" in out and "non-isolable:" in out
    assert ns["roc"].runs == 20 and s.scenario == sc
