"""``ehafdi roc`` and :mod:`ehafdi.study.roc`: end to end on a synthetic residual bank, errors, and
(slow) the study-sized claims on the default scenario with the real bank.

The synthetic bank (``FakeBank``) stands in for :class:`ehafdi.bank.ResidualBank` in the fast tests:
white Gaussian residuals keyed by (seed, run) only — common random numbers as in the real bank —
with F1/F2 shifts ramping from 6 s to 8 s, shaped like the feasibility study's measurements.
"""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

from ehafdi.analysis.roc import Acceptance, monotonicity
from ehafdi.hypotheses import compile_hypothesis, load_hyp
from ehafdi.scenario import NF, FaultCase, Scenario
from ehafdi.session import Session
from ehafdi.signals import SignalSet
from ehafdi.study.roc import RocOptions, expand_fas

HYP = "hypotheses"
RATE = 1000.0

# per-sample σ and fault shifts of the synthetic residuals (docs/estimators.md, slow K)
SIGMA = {"Rx1": 0.05, "Rp1": 2.0, "K1": 5.0, "B1": 89.0, "Rx3": 0.05, "K3": 5.0}
SHIFT = {  # residual → fault → shift per unit magnitude at full size
    "Rx3": {"F1": 0.42, "F2": -0.0133, "F4": -0.00105},
    "Rp1": {"F2": 0.65, "F4": 0.052},
}


class FakeBank:
    """``residuals_many`` on synthetic CRN residuals; records the requests it served."""

    def __init__(self, t_end: float = 12.0):
        self.requests = []
        self.t_end = t_end

    def residuals_many(self, requests, *, executor=None, progress=None, executor_factory=None):
        out = []
        for req in requests:
            self.requests.append(req)
            names = [r for est in req.estimators for r in est.residuals]
            runs = range(req.runs) if isinstance(req.runs, int) else req.runs
            n = round(req.scenario.timing.t_end * RATE)
            t = np.arange(n) / RATE
            on, full = req.scenario.faults.onset, req.scenario.faults.full
            ramp = np.clip((t - on) / (full - on), 0.0, 1.0)
            vals = np.empty((len(runs), len(names), n))
            for i, r in enumerate(runs):
                rng = np.random.default_rng([req.scenario.monte_carlo.seed, r])  # CRN
                for j, name in enumerate(names):
                    noise = rng.standard_normal(n) * SIGMA.get(name, 1.0)
                    if name == "B1":  # a slow walk: one offset per run plus white noise
                        noise = noise * 0.3 + rng.standard_normal() * SIGMA["B1"]
                    s = SHIFT.get(name, {}).get(req.case.fault, 0.0) * req.case.magnitude
                    vals[i, j] = noise + s * ramp
            if progress:
                progress("residuals", len(runs), len(runs))
            out.append(SignalSet(tuple(names), vals, 1.0 / RATE, 0.0))
        return out


def _study(path, runs=24, **kw):
    return Session(bank=FakeBank(), jobs=1).roc(f"{HYP}/{path}", RocOptions(runs=runs, **kw))


@pytest.fixture(scope="module")
def dh1():
    return _study("dh1.hyp", sweeps={"Tx3": (0.0, 0.05, 0.1, 0.15, 0.2), "Tp1": (0.3, 1.2, 2.1)})


def test_one_pass_grid_equals_direct_evaluation():
    bank = FakeBank()
    sc = Scenario()
    from ehafdi.bank import Request
    from ehafdi.estimators.registry import load_registry

    reg = load_registry()
    ests = [c(sc) for c in reg.for_residuals(["Rx3", "Rp1", "B1"])]
    (sig,) = bank.residuals_many([Request(sc, FaultCase("F1", 0.09), 6, ests)])
    data = sig.as_dict()
    grid = {"Tx3": np.array([0.0, 0.03, 0.06, 0.12]), "Tp1": np.array([0.3, 0.9, 1.5])}
    for path in ("dh1.hyp", "dh1_mean.hyp", "dh2.hyp", "dh2_abs.hyp"):
        hyp = load_hyp(f"{HYP}/{path}").compile(reg.residual_names())
        for win in (slice(8000, 12000), slice(6000, 12000)):
            sw = hyp.sweep(data, grid, window=win, rate=RATE)
            for i, j in itertools.product(range(4), range(3)):
                th = {"Tx3": grid["Tx3"][i], "Tp1": grid["Tp1"][j]}
                d = hyp.evaluate(data, th, rate=RATE)[:, win]
                np.testing.assert_array_equal(sw.alarms[:, i, j], d.sum(axis=1))
                firsts = np.array(
                    [win.start + np.flatnonzero(row)[0] if row.any() else -1 for row in d]
                )
                np.testing.assert_array_equal(sw.first[:, i, j], firsts)


def test_study_rates_equal_direct_evaluation(dh1):
    """Per-sample and per-run P_D from the study = evaluating DH1 at each grid point."""
    bank = FakeBank()
    from ehafdi.bank import Request
    from ehafdi.estimators.registry import load_registry

    reg = load_registry()
    sc = Scenario()
    ests = [c(sc) for c in reg.for_residuals(["Rx3", "Rp1", "B1"])]
    (sig,) = bank.residuals_many([Request(sc, FaultCase("F1", 0.09), 24, ests)])
    hyp = compile_hypothesis(load_hyp(f"{HYP}/dh1.hyp").expression, residuals=reg.residual_names())
    g = next(g for g in dh1.grids if g.target == "F1=+0.09")
    for i, j in itertools.product(range(5), range(3)):
        th = {"Tx3": g.values[0][i], "Tp1": g.values[1][j]}
        d = hyp.evaluate(sig.as_dict(), th, rate=RATE)
        assert g.pd("sample").estimate[i, j] == pytest.approx(d[:, 8000:12000].mean(), abs=1e-12)
        assert g.pd("run").estimate[i, j] == d[:, 6000:12000].any(axis=1).mean()
        delays = [np.flatnonzero(row)[0] / RATE for row in d[:, 6000:12000] if row.any()]
        if delays:  # first alarms survive the study's warm-up-trimmed sweep slices
            assert g.detection.delays.median[i, j] == pytest.approx(np.median(delays), abs=1e-12)


def test_defaults_come_from_the_hyp_file_then_the_paper(dh1):
    assert [g.target for g in dh1.grids] == ["F1=+0.07", "F1=+0.09"]  # magnitudes line
    assert [c.label for c in dh1.fas] == ["NF"]
    assert dh1.windows == {"sample": (8.0, 12.0), "run": (6.0, 12.0)}
    assert dh1.runs == 24
    assert {e["estimator"] for e in dh1.estimators} == {"E1", "E3"}  # the fewest estimators


def test_surfaces_are_monotone_in_each_threshold(dh1):
    for g in dh1.grids:
        for rate in ("sample", "run"):
            # Tx3 enters as Rx3 > Tx3 (non-increasing), Tp1 as |mean(Rp1)| < Tp1 (non-decreasing)
            for iv in (g.pd(rate), g.pfa(rate)):
                m = monotonicity(iv.estimate)
                assert m[0] in ("decreasing", "constant") and m[1] in ("increasing", "constant")


def test_per_run_false_alarms_grow_with_the_deadline():
    grid = {"Tx3": (0.1, 0.15, 0.2), "Tp1": (1.2, 2.1)}
    rates = [
        _study("dh1.hyp", sweeps=grid, deadline=d, faults=(FaultCase("F1", 0.09),))
        .grids[0]
        .pfa("run")
        .estimate
        for d in (0.05, 0.5, 2.0, 6.0)
    ]
    assert all((b >= a).all() for a, b in itertools.pairwise(rates))
    assert (rates[-1] > rates[0]).any()


def test_ceiling_drawn_and_never_exceeded(dh1):
    from ehafdi.reports.roc import ceiling_excess

    for g in dh1.grids:
        c = dh1.ceilings[g.target]
        assert (c.residual, c.threshold, c.n) == ("Rx3", "Tx3", 2)
        mag = float(g.target.split("=")[1])
        # the synthetic shift is 0.42 × magnitude; 24 runs × 4000 samples: se of a mean < 1e-3
        assert c.shift == pytest.approx(0.42 * mag, abs=1e-9)  # CRN: noise cancels exactly
        assert c.sigma == pytest.approx(0.05, rel=0.02)
        ex = ceiling_excess(dh1, g)
        assert np.isfinite(ex).sum() > 0 and not (ex > 0).any()
    assert _study("dh1_mean.hyp", runs=4).ceilings == {}  # mean(Rx3, 30): no white ceiling


def test_fas_cases_kept_and_maximised():
    st = _study(
        "dh1.hyp",
        sweeps={"Tx3": (0.05, 0.1), "Tp1": (1.2, 3.0)},
        faults=(FaultCase("F1", 0.09),),
        fas=(NF, FaultCase("F2", 5.0)),
    )
    g = st.grids[0]
    assert set(g.false_alarm) == {"NF", "F2=+5"}
    np.testing.assert_array_equal(
        g.pfa("sample").estimate,
        np.maximum(g.false_alarm["NF"].sample.estimate, g.false_alarm["F2=+5"].sample.estimate),
    )
    all_fas = expand_fas(["all"], ("F1",))
    assert [c.label for c in all_fas] == ["NF", "F2=+5", "F3=+1", "F4=+100", "F5=-2000"]


def test_acceptance_on_bounds_is_stricter(dh1):
    g = dh1.grids[1]
    for rate in ("sample", "run"):
        est = g.accepted(rate, Acceptance(0.3, 0.5))
        bnd = g.accepted(rate, Acceptance(0.3, 0.5, "bounds"))
        assert not (bnd & ~est).any()


# --- the command line --------------------------------------------------------------------------


@pytest.fixture
def roc_cli(cli, monkeypatch):
    """``roc_cli(*args)``: ``ehafdi roc *args`` in-process, on a :class:`FakeBank`."""
    import ehafdi.bank

    monkeypatch.setattr(ehafdi.bank, "ResidualBank", lambda cache_dir=None, **kw: FakeBank())
    return lambda *args: cli("roc", *args)


SMALL = ["--runs", "12", "--jobs", "1", "--sweep", "Tx3=0:0.2:0.05", "--sweep", "Tp1=1.2,2.1"]


def test_cli_tables_json_csv_plot(tmp_path, roc_cli):
    csv_path, png = tmp_path / "roc.csv", tmp_path / "roc.png"
    code, out, err = roc_cli(
        "--hyp",
        f"{HYP}/dh1.hyp",
        *SMALL,
        "--csv",
        str(csv_path),
        "--plot",
        str(png),
        "--fas",
        "NF",
        "--fas",
        "F2=5",
        "--tables",
    )
    assert code == 0, err
    assert "P_D, P_FA" in out and "per-sample" in out and "per-run" in out
    assert "F1=+0.09, sample:" in out and "F1=+0.09, run:" in out and "Pareto front" in out
    assert "vs FAS F2=+5" in out and "vs FAS NF" in out  # each FAS case side by side
    assert "tunings (estimator defaults)" in out and "ceiling" in out
    assert png.stat().st_size > 10_000
    rows = csv_path.read_text().splitlines()
    assert rows[0].startswith("hypothesis,target,rate,Tx3,Tp1,pd,")
    assert len(rows) == 1 + 2 * 2 * 5 * 2  # targets × rates × grid
    code, out, err = roc_cli("--hyp", f"{HYP}/dh1.hyp", *SMALL, "--json")
    assert code == 0, err
    doc = json.loads(out)
    assert doc["axes"] == ["Tx3", "Tp1"] and doc["runs"] == 12
    t = doc["targets"][1]
    assert set(t["rates"]) == {"sample", "run"}
    assert np.asarray(t["rates"]["run"]["pd"]["estimate"]).shape == (5, 2)
    assert "delay_median" in t["rates"]["run"] and "ceiling" in t


def _fits(out: str, width: int = 100) -> None:
    lines = out.splitlines()
    assert all(len(line) <= width for line in lines), max(lines, key=len)
    assert "…" not in out  # no cell cut (rich marks a truncated cell with an ellipsis)


def test_default_output_leads_with_the_answer_and_fits_100_columns(roc_cli):
    """Piped, the output is laid out for 100 columns: the recommendation first, every number
    whole; the full grids only with --tables, split into column blocks that fit too."""
    sweeps = ["--sweep", "Tx3=0:0.2:0.005", "--sweep", "Tp1=0.3:4.2:0.3"]  # dh1's 41 × 14 grid
    args = ["--hyp", f"{HYP}/dh1.hyp", "--runs", "12", "--jobs", "1", *sweeps]
    code, out, err = roc_cli(*args)
    assert code == 0, err
    _fits(out)
    first = out.splitlines()[0]
    assert first.startswith("DH1: recommended thresholds (acceptable: P_D > 0.9 and P_FA < 0.1)")
    # a row per target case and rate, with both intervals; the grids are not printed
    assert "F1=+0.07" in out and "F1=+0.09" in out and "(95% CI)" in out
    assert "acceptable region" in out and "of 574 grid points" in out
    assert "P_D, P_FA" not in out and "--tables" in out
    code, out, err = roc_cli(*args, "--tables")
    assert code == 0, err
    _fits(out)
    assert "(columns 1 of" in out and "P_D, P_FA" in out


def test_cli_single_residual_roc(tmp_path, roc_cli):
    png = tmp_path / "rx3.png"
    code, out, err = roc_cli(
        "--residual",
        "Rx3",
        "--fault",
        "F1=0.03,0.09",
        "--runs",
        "6",
        "--jobs",
        "1",
        "--json",
        "--plot",
        str(png),
    )
    assert code == 0, err
    doc = json.loads(out)
    auc = doc["auc"]
    # synthetic shift 0.42·m on σ 0.05: AUC = Φ(δ/(σ√2)); 6 runs × 4000 samples, grid 201 quantiles
    from scipy.stats import norm

    for lab, m in (("F1=+0.03", 0.03), ("F1=+0.09", 0.09)):
        assert auc[lab] == pytest.approx(norm.cdf(0.42 * m / (0.05 * np.sqrt(2))), abs=0.02)
    assert auc["F1=+0.09"] > auc["F1=+0.03"]
    assert png.stat().st_size > 10_000


BAD = [
    (["--hyp", "BADHYP"], "no registered estimator produces it"),
    (["--hyp", f"{HYP}/dh1.hyp", "--sweep", "Tx3="], "no values"),
    (["--hyp", f"{HYP}/dh1.hyp", "--fault", "F3=0.4"], "does not target F3"),
    (["--hyp", f"{HYP}/dh1.hyp", "--window", "8s:14s"], "outside the run"),
    (["--hyp", f"{HYP}/dh1.hyp", "--deadline", "7s"], "end by the end of the run"),
    (["--hyp", f"{HYP}/dh1.hyp", "--fas", "F1=0.05"], "is a target"),
    (["--hyp", f"{HYP}/dh1.hyp", "--rate", "hourly"], "--rate"),
    (["--hyp", "nope.hyp"], "no such file"),
    (["--residual", "Rx9", "--fault", "F1=0.09"], "no registered estimator produces it"),
    (["--hyp", f"{HYP}/dh1.hyp", "--residual", "Rx3"], "exactly one of"),
]


@pytest.mark.parametrize(("args", "needle"), BAD)
def test_bad_input_is_one_line_exit_2(tmp_path, args, needle, roc_cli):
    if "BADHYP" in args:
        bad = tmp_path / "bad.hyp"
        bad.write_text("hypothesis BAD targets F1\n  consec(Rx9 > Tx9, 2)\nsweep Tx9 = 0.1, 0.2\n")
        args = [str(bad) if a == "BADHYP" else a for a in args]
    code, _, err = roc_cli(*args, "--runs", "4", "--jobs", "1")
    assert code == 2
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    first = lines[0]
    assert first.startswith("error:") and needle in first, err
    assert "Traceback" not in err
    if "BADHYP" not in str(args) and "bad.hyp" not in str(args):
        assert len(lines) == 1, err
    else:  # a located hypothesis error: one message line, then the source line and carets
        assert "Rx9" in first and "E3 produces Rx3, K3" in first and len(lines) <= 3


# --- study-sized, on the default scenario with the real bank (slow) ---------------------------
# Set EHAFDI_TEST_CACHE to a bank directory to reuse residuals between sessions.


@pytest.fixture(scope="module")
def real_bank(tmp_path_factory):
    import os

    cache = os.environ.get("EHAFDI_TEST_CACHE") or tmp_path_factory.mktemp("bank")
    with Session(cache_dir=cache) as session:
        yield session


def _real(real_bank, path, runs=400, **kw):
    return real_bank.roc(path, RocOptions(runs=runs, **kw))


def _monotone(st):
    for g in st.grids:
        for rate in ("sample", "run"):
            for iv in (g.pd(rate), g.pfa(rate)):
                m = monotonicity(iv.estimate)
                assert m[0] in ("decreasing", "constant") and m[1] in ("increasing", "constant")


@pytest.mark.slow
def test_study_dh1_as_printed(real_bank):
    from ehafdi.reports.roc import ceiling_excess

    st = _real(real_bank, f"{HYP}/dh1.hyp")
    _monotone(st)
    for g in st.grids:  # per sample: never above the white-Gaussian ceiling beyond the CIs
        ex = ceiling_excess(st, g)
        assert np.isfinite(ex).sum() > 100 and not (ex > 0).any()
        assert g.recommend("sample", Acceptance()) is None  # the printed DH1 cannot make it
        assert float(st.ceilings[g.target].pd(0.1)) < 0.9
    # per run, with Tx3 up to 0.2 V: P_D > 0.9 at P_FA < 0.1 at F1 = +0.09 (feasibility 0.96/0.04)
    g09 = next(g for g in st.grids if g.target == "F1=+0.09")
    assert g09.recommend("run", Acceptance()) is not None


@pytest.mark.slow
def test_study_dh1_per_run_on_bounds_with_1000_runs(real_bank):
    # a per-run P_FA near 0.1 needs about 1000 runs for a ±0.02 interval (notes §B.4)
    st = _real(real_bank, f"{HYP}/dh1.hyp", runs=1000, faults=(FaultCase("F1", 0.09),))
    rec = st.grids[0].recommend("run", Acceptance(on="bounds"))
    assert rec is not None and rec.pd_lo > 0.9 and rec.pfa_hi < 0.1


@pytest.mark.slow
def test_study_dh1_mean_variant_per_sample(real_bank):
    st = _real(real_bank, f"{HYP}/dh1_mean.hyp", faults=(FaultCase("F1", 0.09),))
    _monotone(st)
    rec = st.grids[0].recommend("sample", Acceptance(on="bounds"))  # feasibility 0.95/0.05
    assert rec is not None


@pytest.mark.slow
def test_study_table6_fas_f2_against_nf(real_bank, tmp_path):
    """FAS {F2=+5} vs NF at the same thresholds (the paper's Table 6 remark).

    Signed Rx3 moves negative under F2, so P_FA(F2=+5) < P_FA(NF) everywhere; with |Rx3| and a
    loose Rp1 gate (Tp1 = 4.2) F2 raises P_FA above NF, as the paper says; at Table 6's tight
    Tp1 (1.0, 1.1) the Rp1 gate exonerates F2 (Rp1 moves about +3 ksc under F2 = +5) either way.
    """
    abs_hyp = tmp_path / "dh1_abs.hyp"
    abs_hyp.write_text(
        "hypothesis DH1_abs targets F1\n"
        "  consec(abs(Rx3) > Tx3, 2) & abs(mean(Rp1, 30)) < Tp1 & abs(B1) < 200\n"
        "sweep Tx3 = 0.01\nsweep Tp1 = 1.0\n"
    )
    t6 = {"Tx3": (0.01, 0.025, 0.05, 0.055, 0.06, 0.065), "Tp1": (1.0, 1.1, 4.2)}
    kw = {"faults": (FaultCase("F1", 0.09),), "fas": (NF, FaultCase("F2", 5.0)), "sweeps": t6}
    signed = _real(real_bank, f"{HYP}/dh1.hyp", **kw).grids[0]
    absolute = _real(real_bank, str(abs_hyp), **kw).grids[0]
    nf, f2 = (signed.false_alarm[k].sample.estimate for k in ("NF", "F2=+5"))
    assert (f2 < nf).all()
    nf, f2 = (absolute.false_alarm[k].sample.estimate for k in ("NF", "F2=+5"))
    assert (f2[1:, 2] > nf[1:, 2]).all()  # loose gate, Tx3 ≥ 0.025
    assert (f2[:, :2] < nf[:, :2]).all()  # Table 6's Tp1: the Rp1 gate exonerates F2


@pytest.mark.slow
def test_study_dh2_per_run(real_bank):
    kw = {"faults": (FaultCase("F4", 60.0), FaultCase("F2", 2.0))}
    printed = _real(real_bank, f"{HYP}/dh2.hyp", **kw)
    assert {g.target for g in printed.grids} == {"F4=+60", "F2=+2"}  # reported, whatever it gives
    absolute = _real(real_bank, f"{HYP}/dh2_abs.hyp", **kw)
    f4 = next(g for g in absolute.grids if g.target == "F4=+60")
    assert f4.recommend("run", Acceptance()) is not None  # > 90 % detected at < 10 % FA vs NF


def test_cli_fas_all_and_deadline(roc_cli):
    code, out, err = roc_cli(
        "--hyp",
        f"{HYP}/dh1.hyp",
        *SMALL,
        "--fault",
        "F1=0.09",
        "--fas",
        "all",
        "--deadline",
        "500ms",
        "--json",
    )
    assert code == 0, err
    doc = json.loads(out)
    assert doc["fas"] == ["NF", "F2=+5", "F3=+1", "F4=+100", "F5=-2000"]
    assert doc["windows"]["run"] == [6.0, 6.5]
    rates = doc["targets"][0]["rates"]["run"]
    assert set(rates["pfa"]) == set(doc["fas"])
    pfa_max = np.asarray(rates["pfa_max"]["estimate"])
    per_case = np.stack([np.asarray(rates["pfa"][c]["estimate"]) for c in doc["fas"]])
    np.testing.assert_array_equal(pfa_max, per_case.max(axis=0))


def test_residual_sweep_counts_match_a_direct_count():
    # the single-residual sweep (a histogram of threshold ranks) against counting x > T and the
    # first such sample directly, run by run and threshold by threshold; ties with a threshold,
    # NaN samples and thresholds outside the data included
    from ehafdi.study.roc import residual_sweep_counts

    rng = np.random.default_rng(11)
    x = rng.standard_normal((7, 300))
    x[1, 5:9] = 0.25  # exactly on a threshold: not > T
    x[2, 40] = np.nan
    t = np.array([-5.0, -1.0, 0.0, 0.25, 0.5, 1.7, 9.0, np.nan])  # NaN last, as np.unique
    win = slice(20, 260)
    sw = residual_sweep_counts(x, t, win, 1e-3)
    alarms, first = np.asarray(sw.alarms), np.asarray(sw.first)
    for r in range(x.shape[0]):
        seg = x[r, win]
        for j, tj in enumerate(t):
            # numpy's order: a NaN sample lies above every number, a NaN threshold above every
            # sample (np.searchsorted's convention, which the sort-based count followed)
            over = np.zeros(seg.size, bool) if np.isnan(tj) else ~(seg <= tj)
            assert alarms[r, j] == over.sum()
            hits = np.nonzero(over)[0]
            assert first[r, j] == (win.start + hits[0] if hits.size else -1)
