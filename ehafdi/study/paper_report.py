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
import math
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
    """The shipped ``hypotheses/`` folder: beside the package (a source checkout or sdist), else
    ``./hypotheses`` in the current folder (an installed wheel run from a checkout)."""
    import ehafdi

    beside = Path(ehafdi.__file__).resolve().parent.parent / "hypotheses"
    if beside.is_dir():
        return beside
    here = Path.cwd() / "hypotheses"
    return here if here.is_dir() else beside


SYSTEM_FILE = "systems/paper.toml"
"""The paper's assembled system (relative to the hypotheses folder): DH1, DH2, F3, F5."""

EVAL_RUNS = 200
"""Held-out runs per mode of the system evaluation (at most ``runs``): NF and each fault's largest
Table 1 magnitude. 200 runs give Wilson half-widths of at most ±0.07 and keep the cold report
inside its budget (the full ``ehafdi evaluate`` is NF + 25 cases × 400 runs)."""

SMALL_F1: tuple[float, ...] = (0.03, 0.05, 0.07)
"""F1 magnitudes of the small-fault comparison (DH1 against the sequential detectors): the two
smallest of Table 1 and +0.07 V, where the paper's Table 4 puts DH1 (its sweep is DH1's stage's
own). The larger ones are left out: GLR's sweep (200 additions per sample) is the report's
costliest, and at +0.09 V and above every detector here detects nearly every run."""

SMALL_PFA = 0.05
"""The per-run false-alarm rate the small-fault comparison matches: each detector at its one
threshold point with per-run P_FA (NF) ≤ this (paper.toml's design budget per run)."""

SMALL_HYPS = ("dh1", "cusum_f1", "glr_f1")
"""The detectors of the small-fault comparison (the paper's DH1, our CUSUM and GLR)."""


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
        Where ``dh1.hyp``, ``dh1_mean.hyp``, ``dh2.hyp``, ``dh2_abs.hyp``, ``cusum_f1.hyp``,
        ``glr_f1.hyp`` and ``systems/paper.toml`` are read from.
    eval_runs
        Held-out runs per mode of the system evaluation (default ``min(EVAL_RUNS, runs)``).
    eval_runs_from
        Their first run index (default :data:`ehafdi.study.evaluate.EVALUATION_RUNS_FROM`).
    """

    runs: int | None = None
    dmatrix_runs: int | None = None
    figure_run: int = 0
    hyp_dir: Path | None = None
    eval_runs: int | None = None
    eval_runs_from: int | None = None


@dataclass(frozen=True, eq=False)
class ResidualFigure:
    """One residual grid: the residual study of one run under the fault and NF."""

    key: str
    case: FaultCase
    study: Any  # ehafdi.study.residuals.ResidualStudy
    in_table1: bool


@dataclass(frozen=True, eq=False)
class MatchedPoint:
    """One detector at the threshold point the small-fault comparison picks for it.

    Attributes
    ----------
    name
        The hypothesis (``DH1``, ``CUSUM_F1``, ``GLR_F1``).
    thresholds
        The point (threshold name → value); empty when no point meets ``pfa_max``.
    pfa, pfa_lo, pfa_hi
        Per-run false-alarm rate under NF with its Wilson interval.
    pd
        Target label → (P_D, lo, hi) per run (Wilson).
    delay
        Target label → (median, p90) detection delay [s] from the onset, over detected runs.
    pfa_max
        The cap on the per-run P_FA estimate.
    candidates
        Grid points under the cap.
    """

    name: str
    thresholds: Mapping[str, float]
    pfa: float
    pfa_lo: float
    pfa_hi: float
    pd: Mapping[str, tuple[float, float, float]]
    delay: Mapping[str, tuple[float, float]]
    pfa_max: float
    candidates: int


def matched_point(study: Any, pfa_max: float, small: Sequence[str]) -> MatchedPoint:
    """The one grid point of ``study`` (a per-run ROC over F1 magnitudes against NF; its grids
    on one threshold grid) whose per-run P_FA estimate is ≤ ``pfa_max`` and whose summed
    per-run P_D over the ``small`` targets is largest (ties: the larger P_D summed over every
    target, then the smaller P_FA, then the first in grid order).

    One point for every magnitude, as a deployed detector has one threshold.
    """
    g0 = study.grids[0]
    pfa = g0.pfa("run")
    ok = pfa.estimate <= pfa_max + 1e-12
    n_ok = int(np.count_nonzero(ok))
    if n_ok == 0:
        nan = float("nan")
        return MatchedPoint(study.name, {}, nan, nan, nan, {}, {}, pfa_max, 0)
    s_small = np.zeros(pfa.estimate.shape)
    s_all = np.zeros(pfa.estimate.shape)
    for g in study.grids:
        s_all = s_all + g.pd("run").estimate
        if g.target in small:
            s_small = s_small + g.pd("run").estimate
    flat = np.flatnonzero(ok.ravel())
    # lexicographic: largest small-fault P_D, then all-target P_D, then smallest P_FA
    keys = np.lexsort(
        (flat, pfa.estimate.ravel()[flat], -s_all.ravel()[flat], -s_small.ravel()[flat])
    )
    idx = np.unravel_index(int(flat[keys[0]]), pfa.estimate.shape)
    th = {a: float(v[i]) for a, v, i in zip(g0.axes, g0.values, idx, strict=True)}
    pd, delay = {}, {}
    for g in study.grids:
        iv = g.pd("run")
        pd[g.target] = (float(iv.estimate[idx]), float(iv.lo[idx]), float(iv.hi[idx]))
        d = g.detection.delays
        delay[g.target] = (
            (float(d.median[idx]), float(d.p90[idx])) if d is not None else (np.nan, np.nan)
        )
    return MatchedPoint(
        study.name,
        th,
        float(pfa.estimate[idx]),
        float(pfa.lo[idx]),
        float(pfa.hi[idx]),
        pd,
        delay,
        pfa_max,
        n_ok,
    )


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
    small_faults: Mapping[str, Any] = field(default_factory=dict)  # name → RocStudy over SMALL_F1
    matched: Mapping[str, MatchedPoint] = field(default_factory=dict)
    system_eval: Any = None  # ehafdi.study.evaluate.EvaluateStudy (held-out runs)
    timings: Mapping[str, float] = field(default_factory=dict)
    cpu_timings: Mapping[str, float] = field(default_factory=dict)  # this process's CPU s
    runs_computed: int = 0
    stage_runs: Mapping[str, int] = field(default_factory=dict)  # case-runs computed per stage
    memo: Mapping[str, Any] = field(default_factory=dict)  # residual reads served / made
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


def eval_cases() -> tuple[FaultCase, ...]:
    """The system evaluation's fault modes: each fault's largest Table 1 magnitude."""
    return tuple(FaultCase(c, FAULTS[c].largest) for c in FAULTS)


class _Stages:
    """Progress over the whole report: ``progress(stage, runs_done, runs_total)``, where the
    runs are case-runs the bank computes (0 of 0 on a warm bank: every run the report reads is
    computed in its first bank call, whose total the bank reports) and ``stage`` reads
    ``"k/n name"``."""

    def __init__(self, progress: Progress | None, names: Sequence[str]):
        self.progress, self.names, self.total = progress, list(names), 0
        self.base = 0  # runs done by the finished stages
        self.current = ""
        self.timings: dict[str, float] = {}
        self.cpu: dict[str, float] = {}  # this process's CPU seconds per stage (not workers')
        self.runs: dict[str, int] = {}  # case-runs the bank computed in each stage
        self._t0 = 0.0
        self._c0 = 0.0
        self._last = 0
        self.known = False  # the total is known once the bank reported it or a stage finished

    def start(self, name: str) -> None:
        self.current = f"{self.names.index(name) + 1}/{len(self.names)} {name}"
        self._t0 = time.perf_counter()
        self._c0 = time.process_time()
        self._last = 0
        if self.known:
            self.emit(0)

    def emit(self, done: int) -> None:
        if self.progress is not None:
            self.progress(self.current, min(self.base + done, self.total), self.total)

    def bank(self, *args: Any) -> None:
        """The bank's ``(done, total)`` or a study's ``(what, done, total)`` callback."""
        done, total = args[-2], args[-1]
        if len(args) == 3 and args[0] != "residuals":
            return  # a study's later stages (sweep, rates) are not bank runs
        self.total = max(self.total, self.base + int(total))
        self.known = True
        self._last = int(done)
        self.emit(self._last)

    def finish(self, name: str, computed: int) -> None:
        self.timings[name] = time.perf_counter() - self._t0
        self.cpu[name] = time.process_time() - self._c0
        self.runs[name] = int(computed)
        if not self.known:  # nothing was missing: say so once, for this stage
            self.known = True
            self.emit(0)
        self.base += computed


class _ResidualMemo:
    """The report's residuals, read once: ``compute(requests)`` answers a request from what an
    earlier request of the report read (same scenario, case, estimator, residual; its runs a
    subset), and asks the session's bank only for what none did.

    The entries are views of the SignalSets the bank returned (read-only arrays), kept until
    :meth:`clear`. ``hits`` / ``reads`` count the residual rows served from memory / read.
    """

    def __init__(self, compute: Callable[[Sequence[Any]], list[Any]], bank: Any):
        self._compute, self._bank = compute, bank
        self._rows: dict[tuple, list[tuple[dict[int, int], np.ndarray, float, float]]] = {}
        self._scen: dict[int, tuple[Any, str]] = {}
        self.hits = 0
        self.reads = 0

    def _sfp(self, scenario: Any) -> str:
        got = self._scen.get(id(scenario))
        if got is None or got[0] is not scenario:
            got = (scenario, scenario.fingerprint())
            self._scen[id(scenario)] = got
        return got[1]

    @staticmethod
    def _names(req: Any) -> list[tuple[str, str]]:
        """(residual, estimator fingerprint) in the order the bank returns them."""
        out = []
        for e in req.estimators:
            efp = json.dumps(e.fingerprint(), sort_keys=True, default=str)
            for r in e.residuals:
                if req.residuals is None or r in req.residuals:
                    out.append((r, f"{type(e).__module__}.{type(e).__qualname__}:{efp}"))
        return out

    @staticmethod
    def _runs(runs: Any) -> list[int]:
        if isinstance(runs, int | np.integer) and not isinstance(runs, bool):
            return list(range(int(runs)))
        return [int(r) for r in runs]

    @staticmethod
    def _start(req: Any) -> int | None:
        """The first sample a request asks for (``None``: a window with an end, which the memo
        leaves to the bank)."""
        win = req.samples
        if win is None:
            return 0
        if win.stop is not None:
            return None
        return int(win.start or 0)

    def _lookup(self, req: Any) -> Any:
        from ehafdi.signals import SignalSet

        sfp = self._sfp(req.scenario)
        runs = self._runs(req.runs)
        names = self._names(req)
        lo = self._start(req)
        if lo is None:
            return None
        if not names or (req.residuals is not None and len(names) != len(set(req.residuals))):
            return None  # a residual the estimators do not produce: the bank says so
        arrays, base = [], None
        for r, efp in names:
            found = None
            for where, arr, dt, t0, first in self._rows.get((sfp, req.case, efp, r), ()):
                # rows read from sample `first` serve any request from `first` on
                if first <= lo and all(k in where for k in runs):
                    found = (where, arr[:, lo - first :], dt, t0 + (lo - first) * dt)
                    break
            if found is None:
                return None
            where, arr, dt, t0 = found
            # the time base of rows read from different samples agrees to rounding (index_of
            # is tolerant to it); the first row's is the set's
            if base is not None and (base[0] != dt or not math.isclose(base[1], t0, abs_tol=1e-9)):
                return None
            base = base or (dt, t0)
            pick = [where[k] for k in runs]
            same = pick == list(range(arr.shape[0]))
            arrays.append(arr if same else arr[pick])
        if len(arrays) == 1:
            values = arrays[0][:, None, :]
        else:
            values = np.stack(arrays, axis=1)
        return SignalSet(tuple(n for n, _ in names), values, base[0], base[1])

    def _store(self, req: Any, sig: Any) -> None:
        sfp = self._sfp(req.scenario)
        first = self._start(req)
        if first is None:
            return
        where = {k: i for i, k in enumerate(self._runs(req.runs))}
        for j, (r, efp) in enumerate(self._names(req)):
            if sig.names[j] != r:  # not the order expected: keep nothing rather than guess
                return
            self._rows.setdefault((sfp, req.case, efp, r), []).append(
                (where, sig.values[:, j, :], sig.dt, sig.t0, first)
            )

    def compute(self, requests: Sequence[Any], *, keep: Sequence[bool] | None = None) -> list:
        """The residuals of ``requests``; ``keep[i]`` False: read request ``i`` but do not keep
        it."""
        out: list[Any] = [None] * len(requests)
        todo = []
        for i, req in enumerate(requests):
            got = self._lookup(req)
            if got is None:
                todo.append(i)
            else:
                out[i] = got
                self.hits += len(got.names)
        if todo:
            sets = self._compute([requests[i] for i in todo])
            for i, sig in zip(todo, sets, strict=True):
                out[i] = sig
                self.reads += len(sig.names)
                if keep is None or keep[i]:
                    self._store(requests[i], sig)
        else:
            self._bank.last_runs_computed = 0  # nothing asked of the bank: nothing computed
        return out

    def clear(self) -> None:
        self._rows.clear()


def _hyp_residuals(hyp: Any, names: Sequence[str]) -> tuple[str, ...]:
    return tuple(hyp.compile(list(names)).residuals)


def _grid_points(hyp: Any, names: Sequence[str], sweeps: Mapping[str, Any] | None = None) -> int:
    compiled = hyp.compile(list(names))
    sw = {**dict(hyp.sweeps), **dict(sweeps or {})}
    return math.prod(len(sw.get(t, ())) or 1 for t in compiled.thresholds)


def paper_study(
    session: Any,
    options: PaperOptions | None = None,
    *,
    progress: Progress | None = None,
    ready: Callable[[], Any] | None = None,
    on_figures: Callable[[tuple[ResidualFigure, ...]], Any] | None = None,
) -> PaperStudy:
    """Compute the whole paper on ``session`` (scenario, registry, bank, executor).

    Parameters
    ----------
    session
        The composition root: ``scenario``, ``registry``, ``bank``, ``executor()``,
        ``check_memory``.
    options
        :class:`PaperOptions`.
    progress
        ``progress(stage, runs_done, runs_total)``: the stage (``"3/11 DH1 (Tables 4, 5)"``)
        and the case-runs computed so far of those the bank is missing.
    ready
        Called once every input and the size are checked, before the bank is touched (the
        command checks its output folder there, so that a refused report writes nothing).
    on_figures
        Called with the residual figures' studies (Figures 3, 4, 10, 11) as soon as they are
        computed, while the rest of the study goes on (the command starts drawing them).

    Raises
    ------
    ConfigError
        A fault case the scenario rejects, a bad run count, a missing ``.hyp`` or system file,
        a report larger than the session's memory limit — all before the bank is touched.
    """
    from ehafdi.analysis.dmatrix import PAPER_RESIDUALS, PAPER_TABLE2, window_means
    from ehafdi.analysis.isolation import derive_logic
    from ehafdi.bank import Request
    from ehafdi.hypotheses import load_hyp, parse_hyp
    from ehafdi.signals import SignalSet
    from ehafdi.study.dmatrix import DMATRIX_RUNS, reference_seed
    from ehafdi.study.evaluate import (
        EVALUATION_RUNS_FROM,
        EvaluateOptions,
        check_system,
        evaluate_study,
    )
    from ehafdi.study.residuals import ResidualStudy, residual_stats
    from ehafdi.study.roc import RocOptions, first_needed_sample

    options = options or PaperOptions()
    scenario = session.scenario
    t_start, c_start = time.perf_counter(), time.process_time()
    commit = _git_commit()  # the code that computes, read before it does
    paper_cases(scenario)
    runs = options.runs if options.runs is not None else scenario.monte_carlo.runs
    if isinstance(runs, bool) or not isinstance(runs, int) or runs < 2:
        raise ConfigError(f"runs {runs!r}: expected an integer >= 2 (intervals need two runs)")
    dm_runs = options.dmatrix_runs or min(DMATRIX_RUNS, runs)
    if isinstance(dm_runs, bool) or not isinstance(dm_runs, int) or dm_runs < 2:
        raise ConfigError(f"dmatrix_runs {dm_runs!r}: expected an integer >= 2")
    ev_runs = options.eval_runs if options.eval_runs is not None else min(EVAL_RUNS, runs)
    if isinstance(ev_runs, bool) or not isinstance(ev_runs, int) or ev_runs < 2:
        raise ConfigError(f"eval_runs {ev_runs!r}: expected an integer >= 2")
    ev_from = options.eval_runs_from
    ev_from = EVALUATION_RUNS_FROM if ev_from is None else ev_from
    if isinstance(ev_from, bool) or not isinstance(ev_from, int) or ev_from < 0:
        raise ConfigError(f"eval_runs_from {ev_from!r}: expected a run index >= 0")
    hyp_dir = Path(options.hyp_dir) if options.hyp_dir is not None else hypotheses_dir()
    hyp_names = ("dh1", "dh1_mean", "dh2", "dh2_abs", "cusum_f1", "glr_f1")
    hyp_paths = {k: hyp_dir / f"{k}.hyp" for k in hyp_names}
    for k, p in hyp_paths.items():
        if not p.is_file():
            raise ConfigError(f"hyp_dir: {p} not found (the paper report needs {k}.hyp)")
    system_path = hyp_dir / SYSTEM_FILE
    if not system_path.is_file():
        raise ConfigError(f"hyp_dir: {system_path} not found (the paper's assembled system)")
    hyps = {k: load_hyp(p) for k, p in hyp_paths.items()}
    hyps["dh1_abs"] = parse_hyp(DH1_ABS_TEXT, "<DH1_abs>")
    fig_run = options.figure_run
    if not isinstance(fig_run, int) or fig_run < 0:
        raise ConfigError(f"figure_run {fig_run!r}: expected a run index >= 0")
    system = check_system(session, system_path)
    design = system.design
    if design is not None and design.overlaps(ev_from, ev_runs):
        raise ConfigError(
            f"eval_runs_from {ev_from}: the held-out runs {ev_from}–{ev_from + ev_runs - 1} "
            f"overlap {system_path.name}'s design runs {design.describe()}"
        )

    registry = session.registry
    names = list(registry.residual_names())
    all_est = registry.for_residuals(list(PAPER_RESIDUALS))
    ests = [cls(scenario) for cls in all_est]

    # --- what each stage reads: (case, runs) → residuals ------------------------------------
    f1 = [FaultCase("F1", m) for m in RESIDUAL_ROC_MAGNITUDES]
    small = [FaultCase("F1", m) for m in SMALL_F1]
    res_of = {k: _hyp_residuals(h, names) for k, h in hyps.items()}
    t6_sweeps = {
        "Tx3": sorted({k[0] for k in TABLE6}),
        "Tp1": sorted({k[1] for k in TABLE6}),
    }
    # each ROC stage: (hyp key, options, its cases including the FAS)
    roc_plan: dict[str, tuple[str, Any, list[FaultCase]]] = {
        "dh1": ("dh1", RocOptions(runs=runs), []),
        "dh1_mean": ("dh1_mean", RocOptions(runs=runs), []),
        "table6": (
            "dh1",
            RocOptions(
                faults=(FaultCase("F1", 0.09),), fas=(NF, TABLE6_FAS), runs=runs, sweeps=t6_sweeps
            ),
            [FaultCase("F1", 0.09), NF, TABLE6_FAS],
        ),
        "table6_abs": (
            "dh1_abs",
            RocOptions(
                faults=(FaultCase("F1", 0.09),), fas=(NF, TABLE6_FAS), runs=runs, sweeps=t6_sweeps
            ),
            [FaultCase("F1", 0.09), NF, TABLE6_FAS],
        ),
        "dh2": ("dh2", RocOptions(faults=DH2_TARGETS, runs=runs), [NF, *DH2_TARGETS]),
        "dh2_abs": ("dh2_abs", RocOptions(faults=DH2_TARGETS, runs=runs), [NF, *DH2_TARGETS]),
    }
    for k in ("dh1", "dh1_mean"):
        h = hyps[k]
        cases = [FaultCase(f, m) for f, ms in h.magnitudes.items() for m in ms]
        roc_plan[k] = (k, roc_plan[k][1], [*cases, *(getattr(h, "fas", None) or (NF,))])
    dh1_cases = roc_plan["dh1"][2]
    t_end = scenario.timing.t_end
    for k in SMALL_HYPS:
        # DH1's magnitudes that its own stage computes are taken from it (same grid, same NF)
        mine = [c for c in small if k != "dh1" or c not in dh1_cases]
        # the comparison reads the per-run rates only: the per-sample window is cut to the
        # last ten samples, so that its sweep (the other half of the work) costs nothing
        last = (t_end - 10.0 / scenario.timing.output_rate, t_end)
        opts = RocOptions(faults=tuple(mine), runs=runs, window=last)
        roc_plan[f"small.{k}"] = (k, opts, [NF, *mine])
    # what each ROC stage reads: (case, residual) → the first sample it needs (the studies
    # read from the earlier of their windows less their hypothesis's warm-up, as roc.py's
    # first_needed_sample says; a recursion such as CUSUM from 0): the first bank call reads each row
    # from the earliest sample any stage needs, and the memo serves every later start
    rate, onset = scenario.timing.output_rate, scenario.faults.onset
    full = (scenario.timing.steady_start, scenario.timing.t_end)
    need: dict[FaultCase, dict[str, int]] = {}

    def want(case: FaultCase, residuals: Sequence[str], cut: int) -> None:
        got = need.setdefault(case, {})
        for r in residuals:
            got[r] = min(got.get(r, cut), cut)

    for c in [NF, *f1]:
        want(c, ("Rx3", "Rx1"), first_needed_sample(full, onset, rate, 0))
    for hk, opts, cases in roc_plan.values():
        comp = hyps[hk].compile(names)
        back = None if comp.lookback(rate) is None else comp.warmup(rate)
        cut = first_needed_sample(opts.window or full, onset, rate, back)
        for c in cases:
            want(c, res_of[hk], cut)

    def request(
        sc: Any, case: FaultCase, n: Any, residuals: Sequence[str] | None, cut: int = 0
    ) -> Any:
        win = slice(cut, None) if cut else None
        if residuals is None:
            return Request(sc, case, n, ests, samples=win)
        classes = registry.for_residuals(list(residuals))
        mine = [e for e in ests if type(e) in classes] + [
            cls(sc) for cls in classes if cls not in {type(e) for e in ests}
        ]
        order = [r for e in mine for r in e.residuals if r in residuals]
        return Request(sc, case, n, mine, residuals=order, samples=win)

    ref_sc = dataclasses.replace(
        scenario,
        monte_carlo=dataclasses.replace(
            scenario.monte_carlo, seed=reference_seed(scenario.monte_carlo.seed)
        ),
    )
    dm_cases = [NF, *(FaultCase(c, FAULTS[c].largest) for c in FAULTS)]
    # Everything the studies below read, in one bank call: one executor queue, one plant
    # simulation per chunk for NF and all sensor-bias cases; the memo then serves every stage
    plan = []
    for c, cuts in need.items():
        for cut in sorted(set(cuts.values())):
            plan.append(request(scenario, c, runs, [r for r in cuts if cuts[r] == cut], cut))
    plan += [request(scenario, c, dm_runs, None) for c in dm_cases]
    plan.append(request(ref_sc, NF, dm_runs, None))
    plan += [request(scenario, c, fig_run + 1, None) for c in FIGURE_CASES.values()]
    plan.append(request(scenario, NF, fig_run + 1, None))
    plan.append(request(scenario, K3_SIGN_CASE, dm_runs, ["K3"]))
    keep = [True] * len(plan)
    # the held-out block of the system evaluation: computed here (the same queue), read by
    # the evaluation itself block by block (one row per estimator read now, not kept)
    ev_modes = [NF, *eval_cases()]
    ev_range = range(ev_from, ev_from + ev_runs)
    ev_classes = registry.for_residuals(list(system.residuals))
    ev_ests = [cls(scenario) for cls in ev_classes]
    for c in ev_modes:
        plan.append(
            Request(scenario, c, ev_range, ev_ests, residuals=[e.residuals[0] for e in ev_ests])
        )
        keep.append(False)

    # --- the size, before the bank is touched ------------------------------------------------
    n_out = round(scenario.timing.t_end * scenario.timing.output_rate)
    held = session.requests_bytes([r for r, k in zip(plan, keep, strict=True) if k])
    peak_stage = 0.0
    for hk, opts, cases in roc_plan.values():
        pts = _grid_points(hyps[hk], names, opts.sweeps)
        # a stage's stacked copy of its residuals, and its sweep counts (2 windows × alarms and
        # first alarm, int64, per run and grid point)
        stack = len(cases) * float(runs) * len(res_of[hk]) * n_out * 8
        peak_stage = max(peak_stage, stack + len(cases) * 2 * 2 * 8.0 * runs * pts)
    ev_block = min(len(ev_modes) * ev_runs, 1600) * len(system.residuals) * n_out * 8.0
    peak_stage = max(peak_stage, ev_block)
    n_case_runs = sum(r.runs if isinstance(r.runs, int) else len(r.runs) for r in plan)
    session.check_memory(
        held + peak_stage,
        f"the paper report ({n_case_runs} case-runs; {runs} runs per ROC case, {ev_runs} "
        f"held-out runs per system mode)",
        "runs",
    )
    if ready is not None:
        ready()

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
        "small faults: DH1, CUSUM, GLR",
        "the assembled system (held-out runs)",
    ]
    bank = session.bank
    st = _Stages(progress, stage_names)
    computed_total = 0
    # a session sharing the caller's registry, bank and executor, whose studies' bank progress
    # is counted into the report's stages (the caller's session is left as it was), and a copy
    # of it whose studies read through the memo
    base = session.with_scenario(scenario)
    base.progress = st.bank
    memo = _ResidualMemo(base.compute, bank)
    session = base.with_scenario(scenario)
    session.compute = memo.compute  # every study below reads through the memo

    def computed() -> int:
        return int(getattr(bank, "last_runs_computed", 0))

    st.start(stage_names[0])
    memo.compute(plan, keep=keep)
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
    if on_figures is not None:
        on_figures(tuple(figures))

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

    def roc(key: str) -> Any:
        hk, opts, _ = roc_plan[key]
        out = session.roc(hyps[hk], opts)
        nonlocal computed_total
        computed_total += computed()
        return out

    # 4-7. DH1 and its variants, the Table 6 set-up, DH2
    studies: dict[str, Any] = {}
    for stage, keys in (
        (4, ("dh1",)),
        (5, ("dh1_mean",)),
        (6, ("table6", "table6_abs")),
        (7, ("dh2", "dh2_abs")),
    ):
        st.start(stage_names[stage])
        before = computed_total
        for k in keys:
            studies[k] = roc(k)
        st.finish(stage_names[stage], computed_total - before)

    # 8. K3 under a negative F2 bias, by the D-matrix's own statistic (Δ of window means,
    # paired by run, over the NF run-to-run sd)
    st.start(stage_names[8])
    nf_k3, neg_k3 = session.compute(
        [
            request(scenario, NF, dm_runs, ["K3"]),
            request(scenario, K3_SIGN_CASE, dm_runs, ["K3"]),
        ]
    )
    w = nf_k3.window(t.steady_start, t.t_end)
    m_nf = window_means(nf_k3.values, w)[:, nf_k3.names.index("K3")]
    m_f = window_means(neg_k3.values, w)[:, neg_k3.names.index("K3")]
    delta = float(np.mean(m_f - m_nf))
    sd_rr = float(np.std(m_nf, ddof=1))
    k3_sign = {"delta": delta, "sd_rr": sd_rr, "z_rr": delta / sd_rr if sd_rr > 0 else np.nan}
    computed_total += computed()
    st.finish(stage_names[8], computed())

    # 9. small faults: DH1 and the sequential detectors at every F1 magnitude, per run, each at
    # its one point under the matched per-run false-alarm rate
    st.start(stage_names[9])
    before = computed_total
    small_studies = {}
    for k in SMALL_HYPS:
        s = roc(f"small.{k}")
        grids = s.grids
        if k == "dh1":
            by_target = {g.target: g for g in (*s.grids, *studies["dh1"].grids)}
            grids = tuple(by_target[c.label] for c in small if c.label in by_target)
        # per run only: the per-sample rates and ceilings of a ten-sample window are dropped
        small_studies[s.name] = dataclasses.replace(s, grids=grids, ceilings={})
    small_labels = [c.label for c in small if c.magnitude <= 0.05 + 1e-12]
    matched = {n: matched_point(s, SMALL_PFA, small_labels) for n, s in small_studies.items()}
    st.finish(stage_names[9], computed_total - before)
    memo_counts = {"rows_read": memo.reads, "rows_served_from_memory": memo.hits}
    memo.clear()

    # 10. the assembled system on held-out runs (its own reads, block by block)
    st.start(stage_names[10])
    system_eval = evaluate_study(
        base,
        system,
        EvaluateOptions(faults=eval_cases(), runs=ev_runs, runs_from=ev_from),
    )
    computed_total += computed()
    st.finish(stage_names[10], computed())

    timings = dict(st.timings)
    timings["total_s"] = time.perf_counter() - t_start
    cpu = dict(st.cpu)
    cpu["total_s"] = time.process_time() - c_start
    study = PaperStudy(
        scenario=scenario,
        runs=runs,
        dmatrix_runs=dm_runs,
        figures=tuple(figures),
        dmatrix=dm,
        paper_logic=paper_logic,
        residual_rocs=rrocs,
        dh1=studies["dh1"],
        dh1_mean=studies["dh1_mean"],
        table6=studies["table6"],
        table6_abs=studies["table6_abs"],
        dh2=studies["dh2"],
        dh2_abs=studies["dh2_abs"],
        k3_sign=k3_sign,
        hyp_paths={**{k: str(p) for k, p in hyp_paths.items()}, "system": str(system_path)},
        small_faults=small_studies,
        matched=matched,
        system_eval=system_eval,
        timings=timings,
        cpu_timings=cpu,
        runs_computed=computed_total,
        stage_runs=dict(st.runs),
        memo=memo_counts,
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
    ev = study.system_eval.held_out.runs if study.system_eval is not None else None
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
            **(
                {
                    "system evaluation (held-out; NF and each fault's largest Table 1 "
                    "magnitude)": f"{ev[0]}..{ev[0] + ev[1] - 1}"
                }
                if ev is not None
                else {}
            ),
        },
        "hypotheses": dict(study.hyp_paths),
        "estimators": list(study.dh1.estimators),
        "versions": versions,
        "git_commit": study.git_commit,
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, {platform.system()}",
        "timings": {k: round(float(v), 3) for k, v in study.timings.items()},
        "cpu_timings": {k: round(float(v), 3) for k, v in study.cpu_timings.items()},
        "runs_computed": int(study.runs_computed),
        "stage_runs": dict(study.stage_runs),
        "residual_memo": dict(study.memo),
        "argv": list(sys.argv),
    }
