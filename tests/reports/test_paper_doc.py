"""The paper report's writers on a synthetic report: files, images, CSV, HTML links, JSON numbers."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from matplotlib.figure import Figure as MplFigure
from paper_checks import check_report_dir

from ehafdi.errors import ConfigError
from ehafdi.reports.paper_claims import (
    VERDICT_RULE,
    Claim,
    Exceeds,
    PaperInInterval,
    Quantity,
    ReachesRegion,
    Variant,
)
from ehafdi.reports.paper_doc import (
    Bullets,
    Cell,
    Report,
    Section,
    Table,
    Text,
    inline_html,
    save_figure,
    write_report,
)


def synthetic_report(out, pd=0.93):
    fig = MplFigure(figsize=(4, 3))
    ax = fig.subplots()
    x = np.linspace(0, 1, 50)
    ax.plot(x, x**0.5)
    f1 = save_figure(fig, out, "roc-rx3", "ROC of **Rx3** (synthetic)")
    ev = {
        "pd": Quantity("pd", "P_D, Tx3 = 0.06", pd, pd - 0.02, pd + 0.02, paper=0.91),
        "pfa": Quantity("pfa", "P_FA, Tx3 = 0.06", 0.08, 0.07, 0.09, paper=0.08),
    }
    auc = {
        "a3": Quantity("a3", "AUC Rx3 at F1=+0.09", 0.688),
        "a1": Quantity("a1", "AUC Rx1 at F1=+0.09", 0.899),
    }
    claims = (
        Claim(
            "C1",
            "DH1 reaches P_D > 0.9, P_FA < 0.1",
            "§4.3, Table 4",
            "dh1",
            ReachesRegion((("Tx3 = 0.06", "pd", "pfa"),)),
            ev,
            variants=(
                Variant(
                    "per run",
                    ReachesRegion((("Tx3 = 0.135", "rpd", "rpfa"),)),
                    {
                        "rpd": Quantity("rpd", "per-run P_D, Tx3 = 0.135", 0.973, 0.951, 0.985),
                        "rpfa": Quantity("rpfa", "per-run P_FA, Tx3 = 0.135", 0.075, 0.053, 0.105),
                    },
                ),
            ),
        ),
        Claim(
            "C2",
            "Table 4's values",
            "Table 4",
            "dh1",
            PaperInInterval(("pd", "pfa")),
            ev,
        ),
        Claim(
            "C3",
            "Rx3 is more sensitive to F1 than Rx1",
            "§4.3, Figures 5, 6",
            "single",
            Exceeds((("F1=+0.09", "a3", "a1"),), what="AUC(Rx3) > AUC(Rx1)"),
            auc,
        ),
    )
    table = Table(
        "table4",
        "Table 4: (P_D, P_FA) at F1 = +0.07 V",
        ("Tx3 \\ Tp1", "2.4", "2.1"),
        (
            (
                Cell("0.06", 0.06, "head"),
                Cell("0.930, 0.080", 0.93),
                Cell("0.1 | x", mark="differ"),
            ),
            ("0.055", 0.975, float("nan")),
        ),
        note="cells: ours (paper)",
    )
    sections = (
        Section("dh1", "DH1", (Text("See [the ROC](#f-roc-rx3) and `dh1.hyp`."), table, f1)),
        Section("single", "Single residuals", (Bullets(("one <b>", "**two**")),), paper="§4.3"),
    )
    report = Report(
        "ehafdi reproduces the paper",
        ("A lead paragraph.",),
        claims,
        VERDICT_RULE,
        sections,
        meta={"seed": 2019, "runs": {"NF": [0, 400]}, "versions": {"numpy": np.__version__}},
    )
    return report


def test_synthetic_report_structure(tmp_path):
    report = synthetic_report(tmp_path)
    files = write_report(report, tmp_path)
    doc = check_report_dir(tmp_path)
    assert doc["files"] == files
    assert {"figures/roc-rx3.png", "figures/roc-rx3.svg", "tables/table4.csv"} <= set(files)
    assert "tables/claims.csv" in files
    verdicts = {c["id"]: c["verdict"] for c in doc["claims"]}
    assert verdicts == {
        "C1": "reproduced",
        "C2": "reproduced",
        "C3": "not reproduced",
    }
    # the table's numbers and a NaN cell (→ empty in CSV, null in JSON)
    t4 = doc["sections"][0]["tables"][0]
    assert t4["rows"][1] == ["0.055", 0.975, None]
    assert (tmp_path / "tables/table4.csv").read_text().splitlines()[2] == "0.055,0.975,"
    html = (tmp_path / "index.html").read_text()
    assert "&lt;b&gt;" in html and "<strong>two</strong>" in html  # escaped, then marked up
    assert "http" not in html.replace("http-equiv", "")  # nothing to fetch
    md = (tmp_path / "index.md").read_text()
    assert "| 0.06 | 0.930, 0.080 | **0.1 \\| x** |" in md


def test_a_verdict_on_the_page_flips_with_the_evidence(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    write_report(synthetic_report(a, pd=0.93), a)
    write_report(synthetic_report(b, pd=0.85), b)
    va = {c["id"]: c["verdict"] for c in json.loads((a / "report.json").read_text())["claims"]}
    vb = {c["id"]: c["verdict"] for c in json.loads((b / "report.json").read_text())["claims"]}
    # P_D 0.85: not in the region at Tx3 = 0.06, the per-run variant is; 0.91 is outside
    # [0.83 - 0.03, 0.87 + 0.03] = [0.80, 0.90]
    assert va["C1"] == "reproduced" and vb["C1"] == "reproduced in a variant"
    assert va["C2"] == "reproduced" and vb["C2"] == "not reproduced"
    check_report_dir(b)
    assert "reproduced in a variant" in (b / "index.html").read_text()


def test_writer_rejects_a_missing_figure_and_bad_tables(tmp_path):
    report = synthetic_report(tmp_path)
    (tmp_path / "figures" / "roc-rx3.svg").unlink()
    with pytest.raises(ConfigError, match="roc-rx3"):
        write_report(report, tmp_path)
    with pytest.raises(ConfigError, match="row 0 has 2 cells"):
        Table("x", "", ("a",), (("1", "2"),))
    with pytest.raises(ConfigError, match="table id"):
        Table("Bad Id", "", ("a",), (("1",),))
    assert dataclasses.is_dataclass(report)


def test_inline_markup():
    assert inline_html("a **b `c`** [d](#e) <x>") == (
        'a <strong>b <code>c</code></strong> <a href="#e">d</a> &lt;x&gt;'
    )
