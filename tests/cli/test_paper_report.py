"""``ehafdi paper``: the report on a reduced scenario, its agreement with ``ehafdi dmatrix`` and
``ehafdi roc``, a verdict that follows its evidence, and bad input.

The reduced scenario is the CLI tests' 1.2 s one (fault ramp 0.4-0.6 s, steady window 0.8-1.2 s,
plant step 0.1 ms) with the real plant and the real E1-E3, 4 runs per case, in-process.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import sys

import numpy as np
import pytest
from paper_checks import check_report_dir

from ehafdi.cli.app import main
from ehafdi.scenario import (
    FaultTiming,
    MonteCarloSpec,
    PlantParams,
    Scenario,
    TimingSpec,
    scenario_to_toml,
)

RUNS = 4
SHORT = Scenario(
    timing=TimingSpec(dt=1e-4, t_end=1.2, steady_start=0.8),
    faults=FaultTiming(onset=0.4, full=0.6),
    monte_carlo=MonteCarloSpec(seed=11, runs=RUNS),
)


def run_cli(*args):
    """``ehafdi *args`` in-process: (exit code, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    old = sys.argv
    sys.argv = ["ehafdi", *args]
    code = 0
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            main()
    except SystemExit as exc:
        code = exc.code or 0
    finally:
        sys.argv = old
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    root = tmp_path_factory.mktemp("paper")
    toml = root / "short.toml"
    toml.write_text(scenario_to_toml(SHORT))
    cache = root / "cache"
    common = ["--scenario", str(toml), "--cache-dir", str(cache), "--jobs", "1"]
    out = root / "report"
    code, stdout, stderr = run_cli("paper", *common, "--out", str(out), "--runs", str(RUNS))
    assert code == 0, stderr
    return {"root": root, "common": common, "out": out, "stdout": stdout, "stderr": stderr}


def test_report_structure_on_a_reduced_scenario(setup):
    doc = check_report_dir(setup["out"])
    files = set(doc["files"])
    for fig in (
        *("fig3", "fig4", "fig5", "fig6", "fig9", "fig10", "fig11", "dh1-sample", "dh1-run"),
        *("small-faults", "system-confusion"),
    ):
        assert {f"figures/{fig}.png", f"figures/{fig}.svg"} <= files
    for t in (
        *("claims", "table1", "table2", "table3", "table4", "table5", "table6", "auc"),
        *("small-faults-pd", "small-faults-delay"),
        *("system-detectors", "system-confusion", "system-modes"),
    ):
        assert f"tables/{t}.csv" in files
    assert len(doc["claims"]) >= 15
    verdicts = {c["verdict"] for c in doc["claims"]}
    assert verdicts <= {"reproduced", "reproduced in a variant", "not reproduced"}
    meta = doc["meta"]
    assert meta["seed"] == 11 and meta["scenario_sha256"] and meta["versions"]["numpy"]
    # the first bank call computed every run the studies read: no stage after it computes any
    stages = list(meta["stage_runs"].items())
    assert stages[0][0] == "residual bank" and stages[0][1] == meta["runs_computed"] > 0
    assert all(n == 0 for _, n in stages[1:]), stages
    assert [k for k, _ in stages][-2:] == [
        "small faults: DH1, CUSUM, GLR",
        "the assembled system (held-out runs)",
    ]
    # every later stage read its residuals from the first stage's read, not from the bank
    memo = meta["residual_memo"]
    assert memo["rows_served_from_memory"] > memo["rows_read"] > 0
    # the held-out block: stated, and disjoint from paper.toml's design runs and the ROC runs
    system = meta["results"]["system"]
    ho = system["held_out"]
    assert ho["runs"]["kind"] == "held-out" and not ho["in_sample"]
    design = ho["design_runs"]
    assert ho["runs"]["first"] > max(design["last"], RUNS - 1)
    assert [m["mode"] for m in ho["modes"]] == [
        "NF", "F1=+0.11", "F2=+5", "F3=+1", "F4=+100", "F5=-2000"
    ]  # fmt: skip
    (ranges,) = [v for k, v in meta["run_ranges"].items() if k.startswith("system evaluation")]
    assert ranges == f"{ho['runs']['first']}..{ho['runs']['last']}"
    assert "paper:" in setup["stderr"]  # plain progress lines (stderr is not a terminal)
    # the summary leads with the claims and ends with where the report is
    lines = setup["stdout"].splitlines()
    assert lines[0].startswith(f"{len(doc['claims'])} claims of the paper:")
    assert lines[-1].startswith(f"report: {setup['out'] / 'index.html'}")
    assert max(len(x) for x in lines) <= 100


def test_report_agrees_with_dmatrix_and_roc_commands(setup):
    from ehafdi.analysis.dmatrix import PAPER_RESIDUALS, PAPER_TABLE2

    res = json.loads((setup["out"] / "report.json").read_text())["meta"]["results"]
    common = setup["common"]
    # the report is on the paper's ten residuals; dmatrix's default adds the plugins' columns
    paper_cols = ("--residuals", ",".join(PAPER_RESIDUALS))
    code, out, err = run_cli("dmatrix", *common, "--runs", str(RUNS), *paper_cols, "--json")
    assert code == 0, err
    dm = json.loads(out)
    assert res["table2"]["matrix"] == dm["matrix"]
    # the agreement count, from the command's matrix against Table 2
    agree = sum(
        int(dm["matrix"][dm["faults"].index(f)][dm["residuals"].index(r)] == v)
        for f, row in PAPER_TABLE2.items()
        for r, v in zip(PAPER_RESIDUALS, row, strict=True)
    )
    assert (res["table2"]["agreement"], res["table2"]["compared"]) == (agree, 60)

    hyp = "hypotheses/dh1.hyp"
    code, out, err = run_cli("roc", "--hyp", hyp, *common, "--runs", str(RUNS), "--json")
    assert code == 0, err
    roc = json.loads(out)
    t09 = next(t for t in roc["targets"] if t["case"] == "F1=+0.09")
    for key in ("recommendation", "best"):
        assert res["dh1"]["F1=+0.09"]["run"][key] == t09["rates"]["run"][key]

    tx = sorted({c["Tx3"] for c in res["table6"]["cells"]})
    code, out, err = run_cli(
        "roc", "--hyp", hyp, *common, "--runs", str(RUNS), "--json", "--fault", "F1=0.09",
        "--fas", "NF", "--fas", "F2=5", "--sweep", "Tx3=" + ",".join(map(str, tx)),
        "--sweep", "Tp1=1.0,1.1",
    )  # fmt: skip
    assert code == 0, err
    t6 = json.loads(out)
    g = t6["targets"][0]["rates"]
    for cell in res["table6"]["cells"]:
        i, j = tx.index(cell["Tx3"]), [1.0, 1.1].index(cell["Tp1"])
        for rate in ("sample", "run"):
            assert cell[rate]["pd"][0] == g[rate]["pd"]["estimate"][i][j]
            for case in ("NF", "F2=+5"):
                assert cell[rate]["pfa"][case][0] == g[rate]["pfa"][case]["estimate"][i][j]


def test_system_and_small_faults_agree_with_evaluate_and_roc(setup):
    """The system section is ``ehafdi evaluate`` on the same held-out runs; each matched point
    is the point of ``ehafdi roc --json`` that the stated rule picks."""
    res = json.loads((setup["out"] / "report.json").read_text())["meta"]["results"]
    common = setup["common"]
    ho = res["system"]["held_out"]
    code, out, err = run_cli(
        "evaluate", "hypotheses/systems/paper.toml", *common, "--runs", str(RUNS),
        "--runs-from", str(ho["runs"]["first"]), "--json",
        *(x for c in ("F1=0.11", "F2=5", "F3=1", "F4=100", "F5=-2000") for x in ("--faults", c)),
    )  # fmt: skip
    assert code == 0, err
    ev = json.loads(out)
    assert ev["held_out"]["modes"] == ho["modes"]
    assert ev["held_out"]["false_alarm_per_run"] == ho["false_alarm_per_run"]

    small = res["small_faults"]
    for hyp, name in (
        ("dh1", "DH1"),
        ("cusum_f1", "CUSUM_F1"),
        ("glr_f1", "GLR_F1"),
    ):
        code, out, err = run_cli(
            "roc", "--hyp", f"hypotheses/{hyp}.hyp", *common, "--runs", str(RUNS), "--json",
            "--fault", "F1=0.03,0.05,0.07",
        )  # fmt: skip
        assert code == 0, err
        roc = json.loads(out)
        targets = {t["case"]: t["rates"]["run"] for t in roc["targets"]}
        pfa = np.asarray(targets["F1=+0.03"]["pfa_max"]["estimate"], float)
        pd = {k: np.asarray(v["pd"]["estimate"], float) for k, v in targets.items()}
        mp = small[name]
        # the rule, written out here: P_FA <= 0.05, then the largest P_D at +0.03 and +0.05,
        # then over all five, then the smaller P_FA, then grid order
        best = None
        for idx in np.ndindex(pfa.shape):
            if pfa[idx] > mp["pfa_max"] + 1e-12:
                continue
            key = (
                -(pd["F1=+0.03"][idx] + pd["F1=+0.05"][idx]),
                -sum(p[idx] for p in pd.values()),
                pfa[idx],
            )
            if best is None or key < best[0]:
                best = (key, idx)
        assert best is not None and mp["candidates"] == int(np.sum(pfa <= mp["pfa_max"] + 1e-12))
        idx = best[1]
        th = {a: roc["values"][k][i] for k, (a, i) in enumerate(zip(roc["axes"], idx, strict=True))}
        assert mp["thresholds"] == th
        assert mp["pfa"][0] == pfa[idx]
        for lab, p in pd.items():
            assert mp["pd"][lab][0] == p[idx]
            med = targets[lab]["delay_median"]
            med = np.asarray([np.nan if v is None else v for v in np.ravel(med)]).reshape(pfa.shape)
            got = mp["delay_median_p90_s"][lab][0]
            assert (np.isnan(med[idx]) and got is None) or got == med[idx]


def test_a_real_claim_follows_its_evidence(setup):
    """Same study, one D-matrix row changed: the verdicts that read it change."""
    from ehafdi.reports.paper_report import build_claims
    from ehafdi.session import Session
    from ehafdi.study.paper_report import paper_study

    with Session(SHORT, cache_dir=setup["root"] / "cache", jobs=1) as s:
        study = paper_study(s)  # warm: read from the bank the report filled
    doc = json.loads((setup["out"] / "report.json").read_text())
    page = {c["id"]: c["verdict"] for c in doc["claims"]}
    assert {c.id: c.assess().verdict.value for c in build_claims(study)} == page
    dm = study.dmatrix.dmatrix
    m = np.array(dm.matrix)
    i2, i4 = dm.faults.index("F2"), dm.faults.index("F4")
    # F4's row made different from F2's (or equal to it): "F2 and F4 are not isolable" flips
    m[i4] = m[i2] if not np.array_equal(m[i2], m[i4]) else 1 - m[i2]
    dm2 = dataclasses.replace(dm, matrix=m)
    study2 = dataclasses.replace(study, dmatrix=dataclasses.replace(study.dmatrix, dmatrix=dm2))
    flipped = {c.id: c.assess().verdict.value for c in build_claims(study2)}
    assert flipped["C1"] != page["C1"]

    # the system claim: every own-group fault isolated and no NF false alarm → reproduced;
    # then one false alarm in every NF run → not reproduced
    from ehafdi.analysis.intervals import binomial_interval

    (sys_id,) = [c.id for c in build_claims(study) if c.anchor == "system"]
    ho = study.system_eval.held_out
    n = ho.nf.n_runs

    def with_modes(nf_alarms: int, correct: int):
        modes = tuple(
            dataclasses.replace(m, detected=binomial_interval(nf_alarms, n))
            if m.is_nominal
            else dataclasses.replace(m, correct=binomial_interval(correct, n))
            for m in ho.modes
        )
        held = dataclasses.replace(ho, modes=modes)
        se = dataclasses.replace(study.system_eval, held_out=held)
        claims = build_claims(dataclasses.replace(study, system_eval=se))
        return {c.id: c.assess().verdict.value for c in claims}[sys_id]

    assert with_modes(0, n) == "reproduced"
    assert with_modes(n, n) == "not reproduced"
    assert with_modes(0, 0) == "not reproduced"


def test_bad_out_and_scenario_inputs_fail_in_one_line_before_any_work(setup, tmp_path):
    common = setup["common"]
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    # a folder that cannot be made (its parent is a file)
    code, _, err = run_cli("paper", *common, "--out", str(blocker / "report"))
    assert code == 2 and "--out" in err and len(err.strip().splitlines()) == 1
    # a folder holding somebody else's files: refused, the file untouched
    other = tmp_path / "busy"
    other.mkdir()
    (other / "notes.txt").write_text("keep me")
    code, _, err = run_cli("paper", *common, "--out", str(other))
    assert code == 2 and "notes.txt" in err and "--force" in err
    assert sorted(p.name for p in other.iterdir()) == ["notes.txt"]
    # a scenario under which Figure 4's F5 = -1200 leaves β negative
    bad = tmp_path / "soft.toml"
    sc = dataclasses.replace(SHORT, plant=PlantParams(beta=1000.0))
    bad.write_text(scenario_to_toml(sc))
    code, _, err = run_cli(
        "paper", "--scenario", str(bad), "--out", str(tmp_path / "r"), "--jobs", "1"
    )
    assert code == 2 and "Figure 4" in err and "F5=-1200" in err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "r").exists()
    code, _, err = run_cli("paper", *common, "--runs", "1", "--out", str(tmp_path / "r"))
    assert code == 2 and "--runs" in err
    # a NUL in the folder name: click refuses it on the command line; the library says so too
    from ehafdi.errors import ConfigError
    from ehafdi.reports.paper_report import check_out_dir

    with pytest.raises(ConfigError, match="NUL"):
        check_out_dir(tmp_path / "a\0b")


def test_force_keeps_other_files_and_a_rerun_replaces_only_the_reports(setup, tmp_path):
    import shutil

    out = tmp_path / "mixed"
    shutil.copytree(setup["out"], out)
    (out / "notes.txt").write_text("keep me")
    (out / "figures" / "mine.png").write_bytes(b"not the report's")
    code, _, err = run_cli("paper", *setup["common"], "--out", str(out), "--force")
    assert code == 0, err
    assert (out / "notes.txt").read_text() == "keep me"
    assert (out / "figures" / "mine.png").read_bytes() == b"not the report's"
    doc = check_report_dir(out)
    assert "notes.txt" not in doc["files"]
    # the report's own folder (only its files there) needs no --force, and may replace them all
    from ehafdi.reports.paper_report import check_out_dir

    folder, previous = check_out_dir(setup["out"])
    assert folder == setup["out"] and set(previous) == set(doc["files"])


@pytest.mark.slow  # a second report (about 40 s on the shared box); CI runs the slow tests too
def test_figures_drawn_in_worker_processes_are_the_same_files(setup, tmp_path):
    """``--jobs 2`` draws the figures in two forked processes, and Figures 3, 4, 10, 11 in a
    third while the study goes on (EarlyFigures): the same bytes as one process, and nothing of
    the early process's folder left."""
    common = [a if a != "1" else "2" for a in setup["common"]]  # --jobs 1 -> --jobs 2
    out = tmp_path / "two"
    code, _, err = run_cli("paper", *common, "--out", str(out), "--runs", str(RUNS), "--json")
    assert code == 0, err
    assert not [p for p in out.iterdir() if p.name.startswith(".early-figures-")]
    figures = sorted(p.name for p in (setup["out"] / "figures").iterdir())
    assert figures == sorted(p.name for p in (out / "figures").iterdir()) and figures
    for name in figures:
        assert (out / "figures" / name).read_bytes() == (
            setup["out"] / "figures" / name
        ).read_bytes(), name
