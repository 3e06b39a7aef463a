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
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ehafdi.errors import ConfigError
from ehafdi.scenario import FAULTS, NF, FaultCase, Scenario

__all__ = [
    "DH1_ABS_TEXT",
    "FIGURE_CASES",
    "K3_SIGN_CASE",
    "RESIDUAL_ROC_MAGNITUDES",
    "TABLE4",
    "TABLE5",
    "TABLE6",
    "TABLE6_FAS",
    "LocalSession",
    "PaperOptions",
    "PaperStudy",
    "ResidualFigure",
    "hypotheses_dir",
    "paper_cases",
    "paper_study",
]

# --- the paper's numbers that the report sets beside ours --------------------------------------

FIGURE_CASES: dict[str, FaultCase] = {
    # the paper's own magnitudes for its residual figures (F4 = +150 is beyond Table 1's +100)
    "fig3": FaultCase("F1", 0.09),
    "fig4": FaultCase("F5", -1200.0),
    "fig10": FaultCase("F2", 5.0),
    "fig11": FaultCase("F4", 150.0),
}
"""Figures 3, 4, 10, 11: the fault case whose residuals each shows."""

RESIDUAL_ROC_MAGNITUDES: tuple[float, ...] = (0.03, 0.05, 0.07, 0.09, 0.11)
"""Figures 5 and 6: F1 magnitudes of the single-residual ROCs of Rx3 and Rx1 [V]."""

K3_SIGN_CASE = FaultCase("F2", -5.0)
"""§4.3: "for negative bias in fault F2 the K_SD estimate decreases (K3 positive)"; −5 ksc is
the mirror of Table 1's largest F2 (outside its 0 ... +5 range, marked so)."""

# (Tx3, Tp1) → (P_D, P_FA) as printed; rows Tx3, columns Tp1 in the paper's order
TABLE4: dict[tuple[float, float], tuple[float, float]] = {
    (0.06, 2.4): (0.91, 0.08),
    (0.06, 2.1): (0.898, 0.105),
    (0.06, 1.8): (0.895, 0.095),
    (0.06, 1.5): (0.913, 0.103),
    (0.06, 1.2): (0.853, 0.098),
    (0.055, 2.4): (0.975, 0.193),
    (0.055, 2.1): (0.978, 0.17),
    (0.055, 1.8): (0.968, 0.195),
    (0.055, 1.5): (0.958, 0.173),
    (0.055, 1.2): (0.928, 0.148),
}
"""Table 4: DH1 at F1 = +0.07 V, FAS {NF}."""

TABLE5: dict[tuple[float, float], tuple[float, float]] = {
    (0.065, 3.0): (0.94, 0.03),
    (0.065, 2.7): (0.925, 0.018),
    (0.065, 2.1): (0.955, 0.033),
    (0.065, 1.8): (0.955, 0.045),
    (0.065, 1.5): (0.95, 0.043),
    (0.06, 3.0): (0.99, 0.093),
    (0.06, 2.7): (0.983, 0.09),
    (0.06, 2.1): (0.975, 0.098),
    (0.06, 1.8): (0.988, 0.06),
    (0.06, 1.5): (0.988, 0.123),
}
"""Table 5: DH1 at F1 = +0.09 V, FAS {NF}."""

TABLE6: dict[tuple[float, float], tuple[float, float]] = {
    # the paper's header names the columns "Thresholds for Rp2"; DH1 reads Rp1
    (0.065, 1.1): (0.843, 0.095),
    (0.065, 1.0): (0.803, 0.038),
    (0.06, 1.1): (0.88, 0.093),
    (0.06, 1.0): (0.843, 0.045),
    (0.055, 1.1): (0.915, 0.075),
    (0.055, 1.0): (0.855, 0.055),
    (0.05, 1.1): (0.91, 0.09),
    (0.05, 1.0): (0.845, 0.063),
    (0.025, 1.1): (0.923, 0.088),
    (0.025, 1.0): (0.855, 0.035),
    (0.01, 1.1): (0.933, 0.093),
    (0.01, 1.0): (0.86, 0.058),
}
"""Table 6: DH1 at F1 = +0.09 V with F2 = +5 ksc the only FAS case."""

TABLE6_FAS = FaultCase("F2", 5.0)

DH1_ABS_TEXT = """\
# DH1 with |Rx3| (a variant, not the paper's form): the paper's Table 6 remark
# "Rx3 is highly affected by fault F2" holds for |Rx3|, not for the signed Rx3 of Eq. 3.
hypothesis DH1_abs targets F1
  consec(abs(Rx3) > Tx3, 2) & abs(mean(Rp1, 30)) < Tp1 & abs(B1) < 200
note variant of DH1: abs(Rx3) replaces the signed Rx3 (not the paper's form)
sweep Tx3 = 0.01, 0.025, 0.05, 0.055, 0.06, 0.065
sweep Tp1 = 1.0, 1.1
"""
"""The ``|Rx3|`` form of DH1 used for Table 6's variant (built here, not shipped as a file)."""

DH2_TARGETS = (FaultCase("F2", 2.0), FaultCase("F4", 60.0))
"""Figures 12 and 13."""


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
    one = ["Rx3"]  # read back one row per request: the call is for computing, not reading
    plan = [Request(scenario, c, runs, e13, residuals=one) for c in roc_cases]
    dm_cases = [NF, *(FaultCase(c, FAULTS[c].largest) for c in FAULTS)]
    plan += [Request(scenario, c, dm_runs, ests, residuals=one) for c in dm_cases]
    plan.append(Request(ref_sc, NF, dm_runs, ests, residuals=one))
    plan += [Request(scenario, c, fig_run + 1, ests, residuals=one) for c in FIGURE_CASES.values()]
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

    def computed() -> int:
        return int(getattr(bank, "last_runs_computed", 0))

    st.start(stage_names[0])
    session.compute(plan, progress=st.bank)
    computed_total += computed()
    st.finish(stage_names[0], computed())

    # 1. residual figures: one run of each case and of NF, every estimator
    st.start(stage_names[1])
    n_fig = fig_run + 1
    reqs = [Request(scenario, NF, n_fig, ests)]
    reqs += [Request(scenario, c, n_fig, ests) for c in FIGURE_CASES.values()]
    sets = session.compute(reqs, progress=st.bank)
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
    dm = session.dmatrix(runs=dm_runs, progress=st.bank)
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
        rrocs[r] = session.residual_roc(r, f1, runs=runs, progress=st.bank)
        done += computed()
        st.base += computed()
    st.base -= done
    computed_total += done
    st.finish(stage_names[3], done)

    # 4-6. DH1 and its variants, the Table 6 set-up
    st.start(stage_names[4])
    dh1 = session.roc(hyps["dh1"], RocOptions(runs=runs), progress=st.bank)
    computed_total += computed()
    st.finish(stage_names[4], computed())
    st.start(stage_names[5])
    dh1_mean = session.roc(hyps["dh1_mean"], RocOptions(runs=runs), progress=st.bank)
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
    table6 = session.roc(hyps["dh1"], t6_opts, progress=st.bank)
    c6 = computed()
    table6_abs = session.roc(hyps["dh1_abs"], t6_opts, progress=st.bank)
    computed_total += c6 + computed()
    st.finish(stage_names[6], c6 + computed())

    # 7. DH2
    st.start(stage_names[7])
    d2_opts = RocOptions(faults=DH2_TARGETS, runs=runs)
    dh2 = session.roc(hyps["dh2"], d2_opts, progress=st.bank)
    c7 = computed()
    dh2_abs = session.roc(hyps["dh2_abs"], d2_opts, progress=st.bank)
    computed_total += c7 + computed()
    st.finish(stage_names[7], c7 + computed())

    # 8. K3 under a negative F2 bias, by the D-matrix's own statistic (Δ of window means,
    # paired by run, over the NF run-to-run sd)
    st.start(stage_names[8])
    k3 = [by_res["K3"]]
    nf_k3, neg_k3 = session.compute(
        [Request(scenario, NF, dm_runs, k3), Request(scenario, K3_SIGN_CASE, dm_runs, k3)],
        progress=st.bank,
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
    return PaperStudy(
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
    )


# --- a stand-in for the session, on today's study functions ------------------------------------


class LocalSession:
    """Scenario, registry, bank and executor, with the methods :func:`paper_study` calls.

    Each method calls the study function the matching command calls (``run_dmatrix``,
    ``roc_study``, ``residual_roc``), on this object's one bank and one executor, so the
    report's numbers are those commands' numbers.

    Parameters
    ----------
    scenario
        The study (default: the paper's scenario).
    cache_dir
        Bank root (default ``$EHAFDI_CACHE`` or the user cache directory).
    jobs, scheduler
        Where missing chunks run (:func:`ehafdi.bank.make_executor`); a local pool is started
        on the first computation that misses a chunk and kept until :meth:`close`.
    registry
        Estimator registry (default: the installed estimators).
    """

    def __init__(
        self,
        scenario: Scenario | None = None,
        *,
        cache_dir: str | Path | None = None,
        jobs: int | None = None,
        scheduler: str | None = None,
        registry: Any = None,
    ) -> None:
        from ehafdi.bank import ResidualBank, make_executor

        self.scenario = scenario or Scenario()
        if registry is None:
            from ehafdi.estimators.registry import load_registry

            registry = load_registry()
        self.registry = registry
        self.bank = ResidualBank(cache_dir)
        self.cache_dir = self.bank.root
        self.jobs, self.scheduler = jobs, scheduler
        self._executor = make_executor(None, scheduler) if scheduler is not None else None
        if jobs is not None:
            make_executor(jobs, None).shutdown()  # validates jobs now (a pool is made lazily)

    def executor(self) -> Any:
        """The session's executor, started on first need (``None``: compute in this process)."""
        from ehafdi.bank import make_executor

        if self._executor is None:
            self._executor = make_executor(self.jobs, None)
        return self._executor

    def _executor_if_missing(self, requests: Sequence[Any]) -> Any:
        if self._executor is None and self.bank.missing_runs(requests) == 0:
            return None
        return self.executor()

    def close(self) -> None:
        if self._executor is not None:
            self._executor.shutdown()
            self._executor = None

    def __enter__(self) -> LocalSession:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def compute(self, requests: Sequence[Any], progress: Any = None) -> list[Any]:
        self.bank.last_runs_computed = 0
        ex = self._executor_if_missing(requests)
        return self.bank.residuals_many(requests, executor=ex, progress=progress)

    def dmatrix(self, *, runs: int, progress: Any = None) -> Any:
        from ehafdi.study.dmatrix import run_dmatrix

        self.bank.last_runs_computed = 0
        study = run_dmatrix(
            self.scenario,
            runs=runs,
            cache_dir=self.cache_dir,
            executor=self._executor_or_lazy(),
            registry=self.registry,
            progress=progress,
            chunk_runs=self.bank.chunk_runs,
        )
        self.bank.last_runs_computed = int(study.timings.get("runs_computed", 0))
        return study

    def _executor_or_lazy(self) -> Any:
        from ehafdi.bank import InlineExecutor

        if self._executor is not None:
            return self._executor
        if self.scheduler is None and self.jobs == 1:
            return InlineExecutor()
        return self.executor()

    def roc(self, hyp: Any, options: Any, progress: Any = None) -> Any:
        from ehafdi.study.roc import roc_study

        self.bank.last_runs_computed = 0
        return roc_study(
            hyp,
            scenario=self.scenario,
            options=options,
            registry=self.registry,
            bank=self.bank,
            executor=self._executor_or_lazy(),
            progress=progress,
        )

    def residual_roc(
        self, residual: str, faults: Sequence[FaultCase], *, runs: int, progress: Any = None
    ) -> Any:
        from ehafdi.study.roc import residual_roc

        self.bank.last_runs_computed = 0
        return residual_roc(
            residual,
            list(faults),
            scenario=self.scenario,
            runs=runs,
            registry=self.registry,
            bank=self.bank,
            executor=self._executor_or_lazy(),
            progress=progress,
        )
