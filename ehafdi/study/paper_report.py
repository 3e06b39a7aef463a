"""``ehafdi paper``: the paper's study, computed through one session and one bank.

:func:`paper_study` runs, on one residual bank and one executor, every study the paper reports
and returns them in a :class:`PaperStudy` for :mod:`ehafdi.reports.paper_report` to lay out:

- the residual grids of Figures 3, 4, 10 and 11 (one run of each fault case and of NF);
- the D-matrix and isolation logic (Tables 2 and 3) by the D-matrix study itself;
- the single-residual ROCs of Rx3 and Rx1 at F1 = 0.03 ... 0.11 V (Figures 5 and 6);
- DH1's joint ROC over its ``.hyp`` grid (Tables 4, 5, Figures 7, 8), its smoothed variant, and
  the Table 6 set-up (F1 = +0.09 V against FAS {NF, F2 = +5}, at Table 6's thresholds, as
  printed and with ``|Rx3|``);
- DH2 at F2 = +2 and F4 = +60 (Figures 12, 13), as printed and with ``|Rx3|``;
- the sign of K3 under F2 = −5 (the paper's remark on K_SD under a negative F2 bias).

Each number comes from the same function the single commands call (``ehafdi dmatrix``,
``ehafdi roc``), so the report and those commands agree by construction for the same scenario
and runs. Every fault case is validated against the scenario before any work starts.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ehafdi.errors import ConfigError
from ehafdi.paper import (
    DH1_ABS_TEXT,
    RESIDUAL_ROC_MAGNITUDES,
    TABLE6,
)
from ehafdi.paper import DH2_TARGETS as _DH2
from ehafdi.paper import FIGURE_CASES as _FIG
from ehafdi.paper import K3_SIGN_CASE as _K3
from ehafdi.paper import TABLE6_FAS as _T6FAS
from ehafdi.scenario import FAULTS, NF, FaultCase, Scenario

__all__ = [
    "DH2_TARGETS",
    "FIGURE_CASES",
    "K3_SIGN_CASE",
    "TABLE6_FAS",
    "PaperOptions",
    "PaperStudy",
    "ResidualFigure",
    "hypotheses_dir",
    "paper_cases",
    "paper_study",
    "study_meta",
]

FIGURE_CASES: dict[str, FaultCase] = {k: FaultCase(*v) for k, v in _FIG.items()}
"""Figures 3, 4, 10, 11: the fault case whose residuals each shows."""
K3_SIGN_CASE = FaultCase(*_K3)
TABLE6_FAS = FaultCase(*_T6FAS)
DH2_TARGETS = tuple(FaultCase(*c) for c in _DH2)


def hypotheses_dir() -> Path:
    """The shipped ``hypotheses/`` folder (beside the package in a source checkout or sdist)."""
    import ehafdi

    return Path(ehafdi.__file__).resolve().parent.parent / "hypotheses"


@dataclass(frozen=True)
class PaperOptions:
    """What ``ehafdi paper`` may change.

    Attributes
    ----------
    runs
        Runs per ROC case (default ``scenario.monte_carlo.runs``, the paper's 400).
    dmatrix_runs
        Runs per D-matrix case (default :data:`ehafdi.study.dmatrix.DMATRIX_RUNS`, at most
        ``runs``).
    figure_run
        The run drawn in the residual figures.
    hyp_dir
        Where ``dh1.hyp``, ``dh1_mean.hyp``, ``dh2.hyp``, ``dh2_abs.hyp`` are read from.
    """

    runs: int | None = None
    dmatrix_runs: int | None = None
    figure_run: int = 0
    hyp_dir: Path | None = None


@dataclass(frozen=True, eq=False)
class ResidualFigure:
    """One residual grid: the residual study of one run under the fault and NF."""

    key: str
    case: FaultCase
    study: Any  # ehafdi.study.residuals.ResidualStudy
    in_table1: bool


@dataclass(frozen=True, eq=False)
class PaperStudy:
    """Everything the paper report shows (see the module docstring)."""

    scenario: Scenario
    runs: int
    dmatrix_runs: int
    figures: tuple[ResidualFigure, ...]
    dmatrix: Any  # DMatrixStudy
    paper_logic: Any  # IsolationLogic derived from the paper's Table 2
    residual_rocs: Mapping[str, Any]  # residual → ResidualRoc
    dh1: Any  # RocStudy over dh1.hyp's grid
    dh1_mean: Any
    table6: Any  # RocStudy: DH1 at F1=+0.09 vs {NF, F2=+5}, Table 6's thresholds
    table6_abs: Any
    dh2: Any  # RocStudy at F2=+2, F4=+60
    dh2_abs: Any
    k3_sign: Mapping[str, float]
    hyp_paths: Mapping[str, str]
    timings: Mapping[str, float] = field(default_factory=dict)
    runs_computed: int = 0
    stage_runs: Mapping[str, int] = field(default_factory=dict)  # case-runs computed per stage
    git_commit: str | None = None  # HEAD (+dirty) of the source checkout when the study started
    meta: Mapping[str, Any] = field(default_factory=dict)  # study_meta(): provenance


Progress = Callable[[str, int, int], None]


def paper_cases(scenario: Scenario) -> list[FaultCase]:
    """Every fault case the report simulates, validated against ``scenario`` (a
    :class:`ConfigError` naming the figure or table that needs it when one is out of range)."""
    from ehafdi.scenario import validate_fault

    needs: list[tuple[str, FaultCase]] = [(f"Figure {k[3:]}", c) for k, c in FIGURE_CASES.items()]
    needs += [(f"Table 2 ({c})", FaultCase(c, FAULTS[c].largest)) for c in FAULTS]
    needs += [("Figures 5, 6", FaultCase("F1", m)) for m in RESIDUAL_ROC_MAGNITUDES]
    needs += [("Table 6", TABLE6_FAS)] + [("Figures 12, 13", c) for c in DH2_TARGETS]
    needs.append(("the K3 sign remark (§4.3)", K3_SIGN_CASE))
    out: list[FaultCase] = []
    for what, case in needs:
        try:
            validate_fault(case, scenario)
        except ConfigError as exc:
            raise ConfigError(
                f"scenario: {what} needs {case.label}, which it rejects: {exc}"
            ) from None
        if case not in out:
            out.append(case)
    return out


class _Stages:
    """Progress over the whole report: ``progress(stage, runs_done, runs_total)``, where the
    runs are case-runs the bank computes (0 of 0 on a warm bank) and ``stage`` reads
    ``"k/n name"``."""

    def __init__(self, progress: Progress | None, names: Sequence[str], total_runs: int):
        self.progress, self.names, self.total = progress, list(names), total_runs
        self.base = 0  # runs done by the finished stages
        self.current = ""
        self.timings: dict[str, float] = {}
        self.runs: dict[str, int] = {}  # case-runs the bank computed in each stage
        self._t0 = 0.0
        self._last = 0

    def start(self, name: str) -> None:
        self.current = f"{self.names.index(name) + 1}/{len(self.names)} {name}"
        self._t0 = time.perf_counter()
        self._last = 0
        self.emit(0)

    def emit(self, done: int) -> None:
        if self.progress is not None:
            self.progress(self.current, min(self.base + done, self.total), self.total)

    def bank(self, *args: Any) -> None:
        """The bank's ``(done, total)`` or a study's ``(what, done, total)`` callback."""
        done = args[-2]
        if len(args) == 3 and args[0] != "residuals":
            return  # a study's later stages (sweep, rates) are not bank runs
        self._last = int(done)
        self.emit(self._last)

    def finish(self, name: str, computed: int) -> None:
        self.timings[name] = time.perf_counter() - self._t0
        self.runs[name] = int(computed)
        self.base += computed


def paper_study(
    session: Any,
    options: PaperOptions | None = None,
    *,
    progress: Progress | None = None,
) -> PaperStudy:
    """Compute the whole paper on ``session`` (scenario, registry, bank, executor).

    Parameters
    ----------
    session
        The composition root: ``scenario``, ``registry``, ``bank``, ``executor()``.
    options
        :class:`PaperOptions`.
    progress
        ``progress(stage, runs_done, runs_total)``: the stage (``"3/9 DH1 (Tables 4, 5)"``) and
        the case-runs computed so far of those the bank is missing.

    Raises
    ------
    ConfigError
        A fault case the scenario rejects, a bad run count, a missing ``.hyp`` file.
    """
    from ehafdi.analysis.dmatrix import PAPER_RESIDUALS, PAPER_TABLE2, window_means
    from ehafdi.analysis.isolation import derive_logic
    from ehafdi.bank import Request
    from ehafdi.hypotheses import load_hyp, parse_hyp
    from ehafdi.signals import SignalSet
    from ehafdi.study.dmatrix import DMATRIX_RUNS
    from ehafdi.study.residuals import ResidualStudy, residual_stats
    from ehafdi.study.roc import RocOptions

    options = options or PaperOptions()
    scenario = session.scenario
    t_start = time.perf_counter()
    commit = _git_commit()  # the code that computes, read before it does
    paper_cases(scenario)
    runs = options.runs if options.runs is not None else scenario.monte_carlo.runs
    if isinstance(runs, bool) or not isinstance(runs, int) or runs < 2:
        raise ConfigError(f"runs {runs!r}: expected an integer >= 2 (intervals need two runs)")
    dm_runs = options.dmatrix_runs or min(DMATRIX_RUNS, runs)
    if isinstance(dm_runs, bool) or not isinstance(dm_runs, int) or dm_runs < 2:
        raise ConfigError(f"dmatrix_runs {dm_runs!r}: expected an integer >= 2")
    hyp_dir = Path(options.hyp_dir) if options.hyp_dir is not None else hypotheses_dir()
    hyp_paths = {k: hyp_dir / f"{k}.hyp" for k in ("dh1", "dh1_mean", "dh2", "dh2_abs")}
    for k, p in hyp_paths.items():
        if not p.is_file():
            raise ConfigError(f"hyp_dir: {p} not found (the paper report needs {k}.hyp)")
    hyps = {k: load_hyp(p) for k, p in hyp_paths.items()}
    hyps["dh1_abs"] = parse_hyp(DH1_ABS_TEXT, "<DH1_abs>")
    fig_run = options.figure_run
    if not isinstance(fig_run, int) or fig_run < 0:
        raise ConfigError(f"figure_run {fig_run!r}: expected a run index >= 0")

    registry = session.registry
    all_est = registry.for_residuals(list(PAPER_RESIDUALS))
    ests = [cls(scenario) for cls in all_est]
    by_res = {r: e for e in ests for r in e.residuals}
    e13 = [by_res["Rx1"], by_res["Rx3"]]

    # Everything the studies below read, computed first in one bank call: one executor queue,
    # one plant simulation per chunk for NF and all sensor-bias cases, E1 and E3 together.
    from ehafdi.study.dmatrix import reference_seed

    f1 = [FaultCase("F1", m) for m in RESIDUAL_ROC_MAGNITUDES]
    roc_cases = [NF, *f1, TABLE6_FAS, *DH2_TARGETS]
    ref_sc = dataclasses.replace(
        scenario,
        monte_carlo=dataclasses.replace(
            scenario.monte_carlo, seed=reference_seed(scenario.monte_carlo.seed)
        ),
    )

    # read back one row per estimator (the call is for computing, not reading; an estimator
    # none of whose residuals is named would be dropped from the request, and not computed)
    def rows(estimators: Sequence[Any]) -> list[str]:
        return [e.residuals[0] for e in estimators]

    plan = [Request(scenario, c, runs, e13, residuals=rows(e13)) for c in roc_cases]
    dm_cases = [NF, *(FaultCase(c, FAULTS[c].largest) for c in FAULTS)]
    plan += [Request(scenario, c, dm_runs, ests, residuals=rows(ests)) for c in dm_cases]
    plan.append(Request(ref_sc, NF, dm_runs, ests, residuals=rows(ests)))
    plan += [
        Request(scenario, c, fig_run + 1, ests, residuals=rows(ests)) for c in FIGURE_CASES.values()
    ]
    plan.append(Request(scenario, K3_SIGN_CASE, dm_runs, [by_res["K3"]]))
    stage_names = [
        "residual bank",
        "residual figures (3, 4, 10, 11)",
        "D-matrix (Tables 2, 3)",
        "ROC of Rx3 and Rx1 (Figures 5, 6)",
        "DH1 (Tables 4, 5; Figures 7, 8)",
        "DH1 smoothed variant",
        "DH1 with F2 in the FAS (Table 6, Figure 9)",
        "DH2 (Figures 12, 13)",
        "K3 under F2 < 0",
    ]
    bank = session.bank
    missing = bank.missing_runs(plan)
    st = _Stages(progress, stage_names, missing)
    computed_total = 0
    # a session sharing the caller's registry, bank and executor, whose studies' bank progress
    # is counted into the report's stages (the caller's session is left as it was)
    session = session.with_scenario(scenario)
    session.progress = st.bank

    def computed() -> int:
        return int(getattr(bank, "last_runs_computed", 0))

    st.start(stage_names[0])
    session.compute(plan)
    computed_total += computed()
    st.finish(stage_names[0], computed())

    # 1. residual figures: one run of each case and of NF, every estimator
    st.start(stage_names[1])
    n_fig = fig_run + 1
    reqs = [Request(scenario, NF, n_fig, ests)]
    reqs += [Request(scenario, c, n_fig, ests) for c in FIGURE_CASES.values()]
    sets = session.compute(reqs)
    nf_set = sets[0]
    owners = {r: e.name for e in ests for r in e.residuals}
    t = scenario.timing
    win = nf_set.window(t.steady_start, t.t_end)
    figures = []
    for (key, case), fs in zip(FIGURE_CASES.items(), sets[1:], strict=True):
        pick = slice(fig_run, fig_run + 1)
        f_one = SignalSet(fs.names, fs.values[pick], fs.dt, fs.t0)
        n_one = SignalSet(nf_set.names, nf_set.values[pick], nf_set.dt, nf_set.t0)
        study = ResidualStudy(
            scenario=scenario,
            case=case,
            runs=(fig_run,),
            estimators=tuple(e.name for e in ests),
            origins={},
            fault=f_one,
            nominal=n_one,
            window=(float(t.steady_start), float(t.t_end)),
            samples=win,
            stats=residual_stats(f_one, n_one, win, owners),
        )
        lo, hi = sorted((0.0, max(FAULTS[case.fault].magnitudes, key=abs)))
        figures.append(ResidualFigure(key, case, study, lo <= case.magnitude <= hi))
    computed_total += computed()
    st.finish(stage_names[1], computed())
    del sets, nf_set

    # 2. D-matrix and logic: the D-matrix study itself
    st.start(stage_names[2])
    dm = session.dmatrix(runs=dm_runs, residuals=list(PAPER_RESIDUALS))  # the paper's ten
    faults = [f for f in PAPER_TABLE2 if f != "NF"]
    paper_logic = derive_logic(
        np.array([PAPER_TABLE2[f] for f in faults]),
        faults,
        list(dm.dmatrix.residuals),
        nf_row=PAPER_TABLE2["NF"],
    )
    computed_total += computed()
    st.finish(stage_names[2], computed())

    # 3. single-residual ROCs
    st.start(stage_names[3])
    rrocs = {}
    done = 0
    for r in ("Rx3", "Rx1"):
        rrocs[r] = session.residual_roc(r, f1, runs=runs)
        done += computed()
        st.base += computed()
    st.base -= done
    computed_total += done
    st.finish(stage_names[3], done)

    # 4-6. DH1 and its variants, the Table 6 set-up
    st.start(stage_names[4])
    dh1 = session.roc(hyps["dh1"], RocOptions(runs=runs))
    computed_total += computed()
    st.finish(stage_names[4], computed())
    st.start(stage_names[5])
    dh1_mean = session.roc(hyps["dh1_mean"], RocOptions(runs=runs))
    computed_total += computed()
    st.finish(stage_names[5], computed())
    st.start(stage_names[6])
    t6_opts = RocOptions(
        faults=(FaultCase("F1", 0.09),),
        fas=(NF, TABLE6_FAS),
        runs=runs,
        sweeps={
            "Tx3": sorted({k[0] for k in TABLE6}),
            "Tp1": sorted({k[1] for k in TABLE6}),
        },
    )
    table6 = session.roc(hyps["dh1"], t6_opts)
    c6 = computed()
    table6_abs = session.roc(hyps["dh1_abs"], t6_opts)
    computed_total += c6 + computed()
    st.finish(stage_names[6], c6 + computed())

    # 7. DH2
    st.start(stage_names[7])
    d2_opts = RocOptions(faults=DH2_TARGETS, runs=runs)
    dh2 = session.roc(hyps["dh2"], d2_opts)
    c7 = computed()
    dh2_abs = session.roc(hyps["dh2_abs"], d2_opts)
    computed_total += c7 + computed()
    st.finish(stage_names[7], c7 + computed())

    # 8. K3 under a negative F2 bias, by the D-matrix's own statistic (Δ of window means,
    # paired by run, over the NF run-to-run sd)
    st.start(stage_names[8])
    k3 = [by_res["K3"]]
    nf_k3, neg_k3 = session.compute(
        [Request(scenario, NF, dm_runs, k3), Request(scenario, K3_SIGN_CASE, dm_runs, k3)]
    )
    w = nf_k3.window(t.steady_start, t.t_end)
    m_nf = window_means(nf_k3.values, w)[:, nf_k3.names.index("K3")]
    m_f = window_means(neg_k3.values, w)[:, neg_k3.names.index("K3")]
    delta = float(np.mean(m_f - m_nf))
    sd_rr = float(np.std(m_nf, ddof=1))
    k3_sign = {"delta": delta, "sd_rr": sd_rr, "z_rr": delta / sd_rr if sd_rr > 0 else np.nan}
    computed_total += computed()
    st.finish(stage_names[8], computed())

    timings = dict(st.timings)
    timings["total_s"] = time.perf_counter() - t_start
    study = PaperStudy(
        scenario=scenario,
        runs=runs,
        dmatrix_runs=dm_runs,
        figures=tuple(figures),
        dmatrix=dm,
        paper_logic=paper_logic,
        residual_rocs=rrocs,
        dh1=dh1,
        dh1_mean=dh1_mean,
        table6=table6,
        table6_abs=table6_abs,
        dh2=dh2,
        dh2_abs=dh2_abs,
        k3_sign=k3_sign,
        hyp_paths={k: str(p) for k, p in hyp_paths.items()},
        timings=timings,
        runs_computed=computed_total,
        stage_runs=dict(st.runs),
        git_commit=commit,
    )
    return dataclasses.replace(study, meta=study_meta(study))


# --- metadata --------------------------------------------------------------------------------


def _git_commit() -> str | None:
    import ehafdi

    root = Path(ehafdi.__file__).resolve().parent.parent
    if not (root / ".git").exists():
        return None
    try:
        head = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return head + ("+dirty" if dirty else "")


def study_meta(study: PaperStudy) -> dict[str, Any]:
    """Scenario fingerprint, seeds, run ranges, versions, commit, machine, timings."""
    from importlib.metadata import PackageNotFoundError, version

    from ehafdi.bank.bank import scenario_fingerprint
    from ehafdi.study.dmatrix import reference_seed

    fp = scenario_fingerprint(study.scenario)
    sha = hashlib.sha256(json.dumps(fp, sort_keys=True).encode()).hexdigest()
    versions = {"python": platform.python_version()}
    for pkg in ("ehafdi", "numpy", "numba", "scipy", "matplotlib"):
        try:
            versions[pkg] = version(pkg)
        except PackageNotFoundError:
            versions[pkg] = "not installed"
    seed = study.scenario.monte_carlo.seed
    fig_runs = sorted({f.study.runs[0] for f in study.figures})
    return {
        "scenario": fp,
        "scenario_sha256": sha,
        "seed": seed,
        "reference_seed": reference_seed(seed),
        "run_ranges": {
            "ROC cases (Figures 5-9, 12, 13; Tables 4-6)": f"0..{study.runs - 1}",
            "D-matrix cases and K3 sign": f"0..{study.dmatrix_runs - 1}",
            "NF reference block (seed + 1000003)": f"0..{study.dmatrix_runs - 1}",
            "residual figures": ", ".join(str(r) for r in fig_runs),
        },
        "hypotheses": dict(study.hyp_paths),
        "estimators": list(study.dh1.estimators),
        "versions": versions,
        "git_commit": study.git_commit,
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, {platform.system()}",
        "timings": {k: round(float(v), 3) for k, v in study.timings.items()},
        "runs_computed": int(study.runs_computed),
        "stage_runs": dict(study.stage_runs),
        "argv": list(sys.argv),
    }
