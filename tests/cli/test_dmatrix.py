"""``ehafdi dmatrix``, ``ehafdi logic``, ``ehafdi bank``: output, cache reuse, .hyp skeletons, bad input.

The fast tests use a 1.2 s scenario (fault ramp 0.4-0.6 s, steady window 0.8-1.2 s) with the real
plant and the real E1-E3; the default-scenario D-matrix (the paper's Table 2) is the slow test.
"""

from __future__ import annotations

import json
import socket
from pathlib import Path

import numpy as np
import pytest

from ehafdi.scenario import FaultTiming, MonteCarloSpec, Scenario, TimingSpec, scenario_to_toml

E1, E2, E3 = ("Rx1", "Rp1", "K1", "B1"), ("Rx2", "Rp2", "K2", "B2"), ("Rx3", "K3")


@pytest.fixture(scope="module")
def short_toml(tmp_path_factory):
    sc = Scenario(
        timing=TimingSpec(dt=1e-4, t_end=1.2, steady_start=0.8),
        faults=FaultTiming(onset=0.4, full=0.6),
        monte_carlo=MonteCarloSpec(seed=11),
    )
    p = tmp_path_factory.mktemp("sc") / "short.toml"
    p.write_text(scenario_to_toml(sc))
    return p


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("cache")


def base(short_toml, cache, runs=3):
    # in-process (--jobs 1): the numba kernels this test process compiled are reused
    args = ["--scenario", str(short_toml), "--runs", str(runs), "--cache-dir", str(cache)]
    return [*args, "--jobs", "1"]


def test_dmatrix_json_structure_and_exact_zeros(short_toml, cache, cli):
    code, out, err = cli("dmatrix", *base(short_toml, cache), "--json")
    assert code == 0, err
    doc = json.loads(out)
    assert {"faults", "residuals", "matrix", "effect", "non_isolable"} <= set(doc)
    assert doc["faults"] == ["F1", "F2", "F3", "F4", "F5", "NF"]
    # every registered residual, the paper's ten first (an installed plugin's after them)
    assert doc["residuals"][:10] == [*E1, *E2, *E3]
    m = np.array(doc["matrix"])
    assert m.shape == (6, len(doc["residuals"])) and set(np.unique(m)) <= {0, 1}
    # F3 (current-sensor bias) never reaches E1 and E3: their inputs are bit-identical to NF
    f3 = doc["faults"].index("F3")
    for r in (*E1, *E3):
        j = doc["residuals"].index(r)
        assert doc["effect"]["delta"][f3][j] == 0.0 and m[f3, j] == 0
    assert doc["magnitudes"] == {"F1": 0.11, "F2": 5.0, "F3": 1.0, "F4": 100.0, "F5": -2000.0}
    assert doc["logic"]["groups"] and doc["runs"] == 3


def test_warm_cache_recomputes_nothing_and_gives_the_same_numbers(short_toml, cache, cli):
    args = ["dmatrix", *base(short_toml, cache), "--json"]
    code1, out1, _ = cli(*args)
    code2, out2, _ = cli(*args)
    assert code1 == code2 == 0
    doc1, doc2 = json.loads(out1), json.loads(out2)
    assert doc2["timings"]["runs_computed"] == 0
    doc1.pop("timings"), doc2.pop("timings")
    assert doc1 == doc2
    from ehafdi.session import Session

    # the library reads the same bank (a Session on the same scenario file and cache)
    st = Session(short_toml, cache_dir=cache, jobs=1).dmatrix(runs=3)
    assert st.timings["chunks_computed"] == 0


def test_table_effects_csv_and_plot(short_toml, cache, tmp_path, cli):
    csv_file, png = tmp_path / "dm.csv", tmp_path / "dm.png"
    args = ["--effects", "--csv", str(csv_file), "--plot", str(png)]
    code, out, err = cli("dmatrix", *base(short_toml, cache), *args)
    assert code == 0, err
    assert "D-matrix" in out and "non-isolable groups" in out and "Effects" in out
    assert "agreement with the paper's Table 2" in out
    rows = csv_file.read_text().splitlines()
    # one row per fault case and residual: the paper's ten and any installed plugin's
    n_res = len({r.split(",")[2] for r in rows[1:]})
    assert n_res >= 10
    assert rows[0].startswith("fault,case,residual,entry") and len(rows) == 1 + 6 * n_res
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_residual_selection(short_toml, cache, cli):
    code, out, err = cli("dmatrix", *base(short_toml, cache), "--residuals", "Rx3,K3", "--json")
    assert code == 0, err
    doc = json.loads(out)
    assert doc["residuals"] == ["Rx3", "K3"] and doc["estimators"] == ["E3"]


def test_logic_json_and_hyp_skeletons_that_hyp_check_accepts(short_toml, cache, tmp_path, cli):
    d = tmp_path / "hyp"
    code, out, err = cli("logic", *base(short_toml, cache), "--json", "--write-hyp", str(d))
    assert code == 0, err
    doc = json.loads(out)
    files = [Path(p) for p in doc["hyp_files"]]
    assert files and all(p.exists() for p in files)
    from ehafdi.hypotheses.files import load_hyp

    for p, g in zip(files, [g for g in doc["groups"] if g["rule"]], strict=True):
        hf = load_hyp(p)
        assert list(hf.targets) == g["faults"]
        hf.compile(doc["residuals"])  # names and sweeps check
        assert len(hf.sweeps) == len(g["literals"])
    code, out, err = cli("hyp", "check", *map(str, files))
    assert code == 0, err + out
    # every derived rule is sound on this D-matrix: true on its own rows, false on the others
    # and on NF's ideal (all-zero) signature
    res = doc["residuals"]
    code, out, _ = cli("dmatrix", *base(short_toml, cache), "--json")
    dm = json.loads(out)
    rows = dict(zip(dm["faults"][:-1], dm["matrix"][:-1], strict=True)) | {"NF": [0] * len(res)}
    for g in doc["groups"]:
        for lit_set in [g["literals"]]:
            for f, row in rows.items():
                holds = all(bool(row[res.index(x["residual"])]) != x["negated"] for x in lit_set)
                assert holds == (f in g["faults"]), (g["rule"], f)


def test_logic_on_the_papers_table2_is_no_longer_than_table3(cli):
    code, out, err = cli("logic", "--paper", "--json")
    assert code == 0, err
    doc = json.loads(out)
    table3 = {"F1": 3, "F2 F4": 2, "F3": 3, "F5": 1}
    got = {" ".join(g["faults"]): len(g["literals"]) for g in doc["groups"]}
    assert set(got) == set(table3)
    assert all(got[k] <= table3[k] for k in table3), got
    assert doc["non_isolable"] == [["F2", "F4"]]
    code, out, _ = cli("logic", "--paper")
    assert "Rx3·¬Rp1·¬B1" in out and "Table 3" in out  # side by side


def test_bank_info_and_clear(tmp_path, short_toml, cli):
    c = tmp_path / "c"
    cli("dmatrix", *base(short_toml, c, runs=2), "--residuals", "Rx3")
    code, out, _ = cli("bank", "info", "--cache-dir", str(c), "--json")
    info = json.loads(out)
    assert code == 0 and info["entries"] and all(e["estimator"] == "E3" for e in info["entries"])
    code, out, _ = cli("bank", "info", "--cache-dir", str(c))
    assert code == 0 and "E3" in out
    code, out, _ = cli("bank", "clear", "--cache-dir", str(c))
    assert code == 0 and "freed" in out
    code, out, _ = cli("bank", "info", "--cache-dir", str(c), "--json")
    assert json.loads(out)["entries"] == []


def _closed_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


@pytest.mark.parametrize(
    "extra, needle",
    [
        (["--fault", "F9=1"], "unknown fault code"),
        (["--fault", "F1=abc"], "not a number"),
        (["--fault", "F4=-900"], "K_SD would be"),
        (["--fault", "F5=-7000"], "β would be"),
        (["--fault", "F1=6"], "sensor span"),
        (["--residuals", "Rx9"], "unknown residual 'Rx9'"),
        (["--jobs", "0"], "--jobs"),
        (["--runs", "1"], "--runs"),
        (["--csv", "/nonexistent-dir/x.csv"], "does not exist"),
        (["--plot", "x.txt"], "expected a file ending"),
        (["--scheduler", "SCHED"], "cannot reach Dask scheduler"),
        (["--scheduler", "SCHED", "--jobs", "2"], "give --jobs or --scheduler, not both"),
    ],
)
def test_bad_input_is_one_line_exit_2(extra, needle, short_toml, tmp_path, cli):
    extra = [f"tcp://127.0.0.1:{_closed_port()}" if a == "SCHED" else a for a in extra]
    c = tmp_path / "cache"
    args = base(short_toml, c)
    if "--scheduler" in extra or "--jobs" in extra:  # --jobs and --scheduler exclude each other
        args = args[:-2]
    code, out, err = cli("dmatrix", *args, *extra)
    assert code == 2, (out, err)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in err, err
    assert not list(c.rglob("run/c/*")) and not list(c.rglob("*.partial"))  # nothing half-written


def test_not_writable_cache_dir(short_toml, tmp_path, cli):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    code, _out, err = cli("dmatrix", *base(short_toml, blocker / "cache"))
    assert code == 2 and "not writable" in err and len(err.strip().splitlines()) == 1
    assert blocker.read_text() == "x"


def test_env_cache_dir(short_toml, tmp_path, monkeypatch, cli):
    monkeypatch.setenv("EHAFDI_CACHE", str(tmp_path / "env"))
    code, _out, err = cli(
        "dmatrix", "--scenario", str(short_toml), "--runs", "2", "--residuals", "K3", "--jobs", "1"
    )
    assert code == 0, err
    assert list((tmp_path / "env").rglob("run/c/*"))


@pytest.mark.slow
def test_default_scenario_reproduces_table2_structure(tmp_path):
    """The paper's scenario, the default number of runs: Table 2's structural claims.

    Prints the number of cells agreeing with Table 2 (recorded in docs/dmatrix.md).
    """
    from ehafdi.analysis.dmatrix import PAPER_RESIDUALS, PAPER_TABLE2, agreement
    from ehafdi.session import Session
    from ehafdi.study.dmatrix import DMATRIX_RUNS

    # the paper's ten residuals (the default adds every installed plugin's columns)
    st = Session(Scenario(), cache_dir=tmp_path, jobs=2).dmatrix(
        runs=DMATRIX_RUNS, residuals=list(PAPER_RESIDUALS)
    )
    dm = st.dmatrix
    assert dm.residuals == PAPER_RESIDUALS
    row = {f: dict(zip(dm.residuals, map(int, dm.matrix[i]), strict=True))
           for i, f in enumerate(dm.faults)}  # fmt: skip
    # F3: exactly 0 on every E1 / E3 residual (they never read i_cm: Δ is exactly 0)
    f3 = dm.faults.index("F3")
    for r in (*E1, *E3):
        assert row["F3"][r] == 0 and dm.delta[f3, dm.residuals.index(r)] == 0.0
    assert any(row["F3"][r] for r in E2)
    # F5: 1 exactly on B1 and B2
    assert [r for r in dm.residuals if row["F5"][r]] == ["B1", "B2"]
    # F1: Rp1 = 0 and B1 = 0; NF row all 0
    assert row["F1"]["Rp1"] == 0 and row["F1"]["B1"] == 0
    assert not any(row["NF"].values())
    # F2 vs F4: identical on every residual but E2's β estimate (see docs/dmatrix.md)
    differ = [r for r in dm.residuals if row["F2"][r] != row["F4"][r]]
    assert set(differ) <= {"B2"}, differ
    agree, total, diff = agreement(dm, PAPER_TABLE2, PAPER_RESIDUALS)
    print(f"\nagreement with the paper's Table 2: {agree}/{total} cells")
    for f, r, ours, paper in diff:
        i, j = dm.faults.index(f), dm.residuals.index(r)
        print(f"  {f}/{r}: ours {ours}, paper {paper} (z_rr {dm.z_rr[i, j]:+.2f}, "
              f"z_ps {dm.z_ps[i, j]:+.3f})")  # fmt: skip
    print(f"non-isolable groups: {dm.non_isolable}; F2/F4 differ in {differ}")
    zero = np.zeros(len(dm.residuals), dtype=int)
    for g in st.logic.groups:
        print(f"  {g.label}: {g.best}  (alternatives: {', '.join(map(str, g.rules[1:])) or '-'})")
        for rule in g.rules:  # sound on the default D-matrix
            for i, f in enumerate(dm.faults[:-1]):
                assert rule.holds(dm.matrix[i], dm.residuals) == (f in g.faults)
            assert not rule.holds(zero, dm.residuals)
    assert agree >= 50  # Table 2 has 60 cells; the feasibility study found 53-56 reproducible


def test_plugin_residual_is_a_column_by_default_and_logic_uses_it(short_toml, cache, tmp_path, cli):
    """A plugin residual is a residual like any other: a D-matrix column without --residuals,
    and the isolation logic may use it."""
    from cli_plugin_fakes import DIFF

    plug = tmp_path / "plug"
    plug.mkdir()
    (plug / "diff.py").write_text(DIFF)
    code, out, err = cli("dmatrix", *base(short_toml, cache), "--plugins", str(plug), "--json")
    assert code == 0, err
    doc = json.loads(out)
    assert doc["residuals"][:10] == [*E1, *E2, *E3] and "Rdx" in doc["residuals"]
    j = doc["residuals"].index("Rdx")
    # Rdx = x_m − x_c moves by exactly the F1 bias (0.11 V at F1's largest magnitude)
    assert doc["matrix"][doc["faults"].index("F1")][j] == 1
    assert doc["matrix"][doc["faults"].index("NF")][j] == 0
    # the table shows the column too, and the paper's comparison stays on the paper's columns
    code, out, err = cli("dmatrix", *base(short_toml, cache), "--plugins", str(plug))
    assert code == 0, err
    assert "Rdx" in out and "agreement with the paper's Table 2" in out
    # logic with the plugin residual and the paper's Rp1: F1 is isolated by Rdx
    code, out, err = cli(
        "logic", *base(short_toml, cache), "--plugins", str(plug), "--residuals", "Rdx,Rp1,Rp2",
        "--json",
    )  # fmt: skip
    assert code == 0, err
    logic = json.loads(out)
    assert logic["residuals"] == ["Rdx", "Rp1", "Rp2"]
    assert "Rdx" in json.dumps(logic["groups"])
    code, out, err = cli("logic", *base(short_toml, cache), "--plugins", str(plug), "--json")
    assert code == 0, err
    assert "Rdx" in json.loads(out)["residuals"]  # the default columns include it
