"""``ehafdi roc``: P_D and P_FA of a hypothesis over its threshold grid, from the residual bank.

:func:`roc_study` loads a ``.hyp`` file, builds (or reuses) the bank for the target fault at each
magnitude and for every false-alarm-set (FAS) case on the same runs (common random numbers),
evaluates the hypothesis over its whole sweep grid in one pass per case and window, and returns a
:class:`RocStudy` holding both rates (per sample and per run), their intervals, the detection
delays and, where the hypothesis is a consecutive-sample test on one residual, the analytical
white-Gaussian ceiling at the measured residual shift.

:func:`residual_roc` is the single-residual ROC (one threshold on one residual, a curve per
magnitude, AUC), the paper's Figures 5 and 6.

Defaults come from the ``.hyp`` file, then from the paper: FAS = NF, ``scenario.monte_carlo.runs``
(400) runs per case, per-sample rate over the steady window ``[8 s, 12 s)``, fault onset 6 s,
per-run deadline to the end of the run.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ehafdi.analysis.intervals import BINOMIAL_METHODS, RUN_MEAN_METHODS
from ehafdi.analysis.roc import (
    RATES,
    Acceptance,
    GridRoc,
    auc,
    case_rates,
    consec_gaussian_roc,
    per_run_rate,
    per_sample_rate,
    shift_and_sigma,
    sorted_quantiles,
    sweep_counts,
)
from ehafdi.errors import ConfigError, HypothesisError
from ehafdi.hypotheses import query
from ehafdi.hypotheses.files import MAX_SWEEP_VALUES
from ehafdi.hypotheses.sweep import Sweep
from ehafdi.paper import ROC_MAGNITUDES
from ehafdi.scenario import FAULTS, NF, FaultCase, Scenario
from ehafdi.signals import SignalSet

if TYPE_CHECKING:
    from ehafdi.session import Session

__all__ = [
    "BINOMIAL_METHODS",
    "MAX_SWEEP_VALUES",
    "PAPER_MAGNITUDES",
    "RATES",
    "RUN_MEAN_METHODS",
    "Acceptance",
    "Ceiling",
    "ResidualRoc",
    "RocOptions",
    "RocStudy",
    "default_magnitudes",
    "expand_fas",
    "residual_roc_of",
    "residual_sweep_counts",
    "roc_of",
]

PAPER_MAGNITUDES = ROC_MAGNITUDES  # ehafdi.paper holds the paper's numbers
"""The magnitudes the paper's joint ROCs use; other faults default to their smallest Table 1 one."""


def default_magnitudes(fault: str) -> tuple[float, ...]:
    """The paper's ROC magnitudes for ``fault``, else its smallest Table 1 magnitude."""
    if fault in PAPER_MAGNITUDES:
        return PAPER_MAGNITUDES[fault]
    return (min(FAULTS[fault].magnitudes, key=abs),)


def expand_fas(fas: Sequence[FaultCase | str], targets: Sequence[str]) -> tuple[FaultCase, ...]:
    """Resolve a FAS list: ``"all"`` is the paper's F − {targets}, every other fault at its largest
    Table 1 magnitude, plus NF. Duplicates are dropped, order kept.

    Raises
    ------
    ConfigError
        A FAS case is one of the hypothesis's targets.
    """
    out: list[FaultCase] = []
    for item in fas:
        if isinstance(item, str):
            if item.strip().lower() != "all":
                raise ConfigError(f"fas {item!r}: expected NF, CODE=MAGNITUDE or all", param="fas")
            cases = [NF] + [FaultCase(c, FAULTS[c].largest) for c in FAULTS if c not in targets]
        else:
            cases = [item]
        for c in cases:
            if c.fault in targets:
                raise ConfigError(
                    f"fas {c.label}: {c.fault} is a target of the hypothesis "
                    f"(targets: {', '.join(targets)}); a false-alarm case must be another fault or NF",
                    param="fas",
                )
            if c not in out:
                out.append(c)
    if not out:
        raise ConfigError(
            "fas: the false-alarm set is empty; expected NF, CODE=MAGNITUDE or all", param="fas"
        )
    return tuple(out)


@dataclass(frozen=True)
class RocOptions:
    """What ``ehafdi roc --hyp`` may override; ``None`` means the .hyp file's value, then the paper's.

    Attributes
    ----------
    faults
        Target cases (a fault of the hypothesis's targets at one magnitude each).
    fas
        False-alarm set: :class:`FaultCase` items and/or the string ``"all"``.
    runs
        Runs per case (the same run indices under every case).
    window
        Per-sample window ``(t0, t1)`` [s], half-open.
    deadline
        Per-run detection window length from the onset [s].
    sweeps
        Threshold name → ascending values, replacing the file's sweep for that threshold.
    level
        Confidence level of every interval.
    acceptance
        The acceptance rule.
    sample_method, run_method
        Interval methods (``"t"``/``"bootstrap"``; ``"wilson"``/``"exact"``).
    """

    faults: tuple[FaultCase, ...] | None = None
    fas: tuple[FaultCase | str, ...] | None = None
    runs: int | None = None
    window: tuple[float, float] | None = None
    deadline: float | None = None
    sweeps: Mapping[str, Sequence[float]] = field(default_factory=dict)
    level: float = 0.95
    acceptance: Acceptance = field(default_factory=Acceptance)
    sample_method: str = "t"
    run_method: str = "wilson"


@dataclass(frozen=True, eq=False)
class Ceiling:
    """The white-Gaussian ROC of ``consec(residual > T, n)`` at the measured shift and noise.

    ``shifts`` are quantiles of the fault's per-sample shift of the residual over the per-sample
    window (fault − NF on the same runs); ``pd(pfa)`` is the largest per-sample P_D white Gaussian
    noise of the NF σ plus that shift allows; added gates only lower it (see
    :func:`~ehafdi.analysis.roc.consec_gaussian_roc`).
    """

    residual: str
    threshold: str
    n: int
    shifts: np.ndarray
    sigma: float

    @property
    def shift(self) -> float:
        """Mean shift."""
        return float(np.mean(self.shifts))

    def pd(self, pfa: np.ndarray | float) -> np.ndarray:
        return consec_gaussian_roc(pfa, self.shifts, self.sigma, self.n)

    def as_dict(self) -> dict[str, Any]:
        return {
            "residual": self.residual,
            "threshold": self.threshold,
            "n": self.n,
            "shift": self.shift,
            "shift_sd": float(np.std(self.shifts)),
            "sigma": self.sigma,
            "shift_over_sigma": self.shift / self.sigma,
        }


@dataclass(frozen=True, eq=False)
class RocStudy:
    """Everything ``ehafdi roc --hyp`` reports.

    Attributes
    ----------
    name, expression, path, targets
        The hypothesis.
    grids
        One :class:`GridRoc` per target case, in order.
    ceilings
        Per target label, the per-sample analytical ceiling (absent when the hypothesis has no
        ``consec(R > T, n)`` / ``R > T`` test on the first swept threshold's residual).
    fas
        The FAS cases.
    runs
        Runs per case.
    onset
        Fault onset [s] (delay origin, start of the per-run windows).
    windows
        ``{"sample": (t0, t1), "run": (t0, t1)}`` [s].
    estimators
        Fingerprint (name, class, config) of each estimator used: the tunings.
    acceptance, level
        The rule and the confidence level.
    timings
        Seconds spent per stage (``"residuals"``, ``"sweep"``, ``"rates"``).
    """

    name: str
    expression: str
    path: str
    targets: tuple[str, ...]
    grids: tuple[GridRoc, ...]
    ceilings: Mapping[str, Ceiling]
    fas: tuple[FaultCase, ...]
    runs: int
    onset: float
    windows: Mapping[str, tuple[float, float]]
    estimators: tuple[dict[str, Any], ...]
    acceptance: Acceptance
    level: float
    timings: Mapping[str, float]
    fixed: Mapping[str, float] = field(default_factory=dict)


def _validate_window(window: tuple[float, float], t_end: float, what: str) -> None:
    t0, t1 = window
    if not (math.isfinite(t0) and math.isfinite(t1)) or not (0.0 <= t0 < t1 <= t_end + 1e-12):
        raise ConfigError(
            f"{what} [{t0:g} s, {t1:g} s) lies outside the run [0 s, {t_end:g} s]; "
            f"expected 0 ≤ start < end ≤ {t_end:g} s",
            param=what,
        )


def _augment_unknown_residual(exc: HypothesisError, registry: Any) -> HypothesisError:
    """Add the registered estimators and what each produces to an unknown-residual error."""
    if "residual" not in exc.message:
        return exc
    listing = "; ".join(
        f"{info.cls.name} produces {', '.join(info.cls.residuals)}" for info in registry.entries()
    )
    return HypothesisError(
        f"{exc.message}; no registered estimator produces it (registered: {listing or 'none'})",
        span=exc.span,
        source=exc.source,
        filename=exc.filename,
    )


def _compile_sweep_meanwhile(
    compiled: Any, grid: Mapping[str, Any], scenario: Scenario, parallel: bool
) -> threading.Thread | None:
    """Compile the sweep's kernels in a thread of this process while worker processes build the
    bank (on a cold numba cache about 1.5 s, otherwise spent after the bank; on a warm one the
    thread only loads them, which the sweep would do anyway). ``None`` when the bank is
    computed in this process (``parallel`` false)."""
    if not parallel:
        return None
    rate = scenario.timing.output_rate

    def run() -> None:
        n = compiled.warmup(rate) + 8
        # the layout the real sweep gets: rows of a (runs, residuals, samples) array, sliced
        base = np.zeros((2, len(compiled.residuals), n + 1))
        data = {name: base[:, i, :][:, 1:] for i, name in enumerate(compiled.residuals)}
        try:
            compiled.sweep(data, grid, window=slice(n - 4, n), rate=rate)
        except Exception:  # only a head start: the real sweep reports any error
            pass

    thread = threading.Thread(target=run, name="ehafdi-sweep-compile", daemon=True)
    thread.start()
    return thread


def first_needed_sample(
    window: tuple[float, float], onset: float, rate: float, back: int | None
) -> int:
    """The first residual sample a study of the per-sample ``window`` and the per-run window
    from ``onset`` reads: the earlier start less ``back`` samples of warm-up (``None``: a
    decision depends on every earlier sample, read from 0) and a two-sample margin (the first
    residual sample may lie at t = 0 or one period later). Indices into the residuals read
    from it are relative to it: rates and delays are differences of indices, unchanged."""
    if back is None:
        return 0
    return max(0, math.floor(min(window[0], onset) * rate) - back - 2)


def _window_slices(
    sig: SignalSet, window: tuple[float, float], onset: float, deadline: float
) -> tuple[slice, slice, int]:
    sample_win = sig.window(*window)
    onset_idx = sig.index_of(onset)
    run_win = slice(onset_idx, min(sig.index_of(onset + deadline), sig.n_samples))
    if sample_win.stop <= sample_win.start or run_win.stop <= run_win.start:
        raise ConfigError(
            f"window {window} or deadline {deadline:g} s covers no residual sample "
            f"(residual rate {sig.rate:g} Hz, {sig.n_samples} samples)"
        )
    return sample_win, run_win, onset_idx


def _check_rate_options(options: RocOptions, overrides: Mapping[str, Any]) -> None:
    """Level and interval methods, checked before any run (they are used after the bank)."""
    level = overrides.get("level", options.level)
    if not (isinstance(level, int | float) and math.isfinite(level) and 0.0 < level < 1.0):
        raise ConfigError(f"level {level!r}: expected a confidence level in (0, 1)", param="level")
    for key, methods in (("sample_method", RUN_MEAN_METHODS), ("run_method", BINOMIAL_METHODS)):
        value = overrides.get(key, getattr(options, key))
        if value not in methods:
            raise ConfigError(f"{key} {value!r}: expected one of {', '.join(methods)}", param=key)


def _hyp_line(hyp: Any, keyword: str, code: str | None) -> str:
    """``"FILE:LINE"`` of the ``keyword`` line (``fas``, ``magnitudes``) naming ``code``, or the
    file alone: where a case that came from the .hyp file is written."""
    path = str(getattr(hyp, "path", "") or hyp.name)
    for i, line in enumerate(str(getattr(hyp, "source", "")).splitlines(), 1):
        words = line.replace(",", " ").replace("=", " ").split()
        if words[:1] == [keyword] and (code is None or code in words or (code == "NF")):
            return f"{path}:{i}"
    return path


def _validate_from_hyp(case: FaultCase, scenario: Scenario, hyp: Any, keyword: str) -> None:
    """``validate_fault`` for a case the .hyp file gave, the error naming its file and line."""
    from ehafdi.scenario import validate_fault

    try:
        validate_fault(case, scenario)
    except ConfigError as exc:
        where = _hyp_line(hyp, keyword, case.fault)
        raise ConfigError(f"{where}: {keyword} {exc}") from None


def roc_of(
    session: Session, hyp: Any, options: RocOptions | None = None, **overrides: Any
) -> RocStudy:
    """Joint ROC of a hypothesis over its sweep grid, at each target magnitude, against the FAS.

    Parameters
    ----------
    session
        Scenario, registry, bank, executor and progress (``progress(stage, done, total)``:
        ``"residuals"`` while the bank builds, then ``"sweep"`` per case, then ``"done"``).
    hyp
        A ``.hyp`` path or a loaded ``HypFile`` (:func:`ehafdi.hypotheses.load_hyp`).
    options
        Overrides (:class:`RocOptions`).
    **overrides
        :class:`RocOptions` fields replacing those of ``options`` (``runs=100``).

    Returns
    -------
    RocStudy

    Raises
    ------
    ConfigError, HypothesisError, PluginError
        Bad options (a magnitude for a fault the hypothesis does not target, a window outside
        the run, a sweep with no values), a residual no registered estimator produces.
    """
    options = options or RocOptions()
    _check_rate_options(options, overrides)
    if overrides:
        known = {f.name for f in fields(RocOptions)}
        bad = sorted(set(overrides) - known)
        if bad:
            raise ConfigError(
                f"{bad[0]}: not a ROC option; expected one of {', '.join(sorted(known))}",
                param=bad[0],
            )
        options = replace(options, **overrides)
    if options.faults is not None:
        options = replace(options, faults=tuple(session.fault(c, "faults") for c in options.faults))
    if options.fas is not None:
        options = replace(
            options,
            fas=tuple(
                c if isinstance(c, str) and c.strip().lower() == "all" else session.fault(c, "fas")
                for c in options.fas
            ),
        )
    scenario = session.scenario
    if isinstance(hyp, str | Path):
        from ehafdi.hypotheses import load_hyp

        hyp = load_hyp(hyp)
    registry = session.registry
    from ehafdi.scenario import validate_fault

    targets = tuple(hyp.targets)
    path = str(getattr(hyp, "path", "") or "")
    try:
        compiled = hyp.compile(list(registry.residual_names()))
    except HypothesisError as exc:
        raise _augment_unknown_residual(exc, registry) from None

    # --- grid ------------------------------------------------------------------------------
    sweeps = {k: tuple(v) for k, v in dict(hyp.sweeps).items()}
    for name, vals in options.sweeps.items():
        if name not in compiled.thresholds:
            raise ConfigError(
                f"sweeps {name}: the hypothesis has no threshold {name!r} "
                f"(thresholds: {', '.join(compiled.thresholds) or 'none'})",
                param="sweeps",
            )
        sweeps[name] = tuple(vals)
    grid: dict[str, np.ndarray] = {}
    for name in compiled.thresholds:
        if name not in sweeps:
            raise ConfigError(
                f"{path or hyp.name}: threshold {name} has no sweep values; "
                f"expected a line 'sweep {name} = ...' or sweep values for {name} in the options"
            )
        vals = np.asarray(sweeps[name], float)
        if vals.size == 0:
            raise ConfigError(
                f"{path or hyp.name}: sweep {name} has no values; expected at least one"
            )
        if not np.all(np.isfinite(vals)) or np.any(np.diff(vals) <= 0):
            raise ConfigError(
                f"{path or hyp.name}: sweep {name} must be finite and strictly ascending, "
                f"got {list(vals)}"
            )
        grid[name] = vals
    if not grid:
        raise ConfigError(f"{path or hyp.name}: the hypothesis has no threshold to sweep")

    # --- cases -----------------------------------------------------------------------------
    from_hyp_cases = options.faults is None and bool(getattr(hyp, "magnitudes", None))
    if options.faults is not None:
        cases = tuple(options.faults)
    elif from_hyp_cases:
        cases = tuple(FaultCase(f, m) for f, mags in hyp.magnitudes.items() for m in mags)
        for c in cases:
            _validate_from_hyp(c, scenario, hyp, "magnitudes")
    else:
        cases = tuple(FaultCase(f, m) for f in targets for m in default_magnitudes(f))
    if not cases:
        raise ConfigError(
            "faults: no target magnitude given; expected cases such as F1=0.07", param="faults"
        )
    for c in cases:
        if c.fault not in targets:
            raise ConfigError(
                f"faults {c.label}: hypothesis {hyp.name} does not target "
                f"{c.fault or 'NF'} (targets: {', '.join(targets)})",
                param="faults",
            )
        validate_fault(c, scenario)
    fas_in = options.fas if options.fas is not None else (getattr(hyp, "fas", None) or (NF,))
    if options.fas is None and getattr(hyp, "fas", None):
        for c in hyp.fas:
            _validate_from_hyp(c, scenario, hyp, "fas")
        try:
            fas = expand_fas(fas_in, targets)
        except ConfigError as exc:
            raise ConfigError(f"{_hyp_line(hyp, 'fas', None)}: {exc}") from None
    else:
        fas = expand_fas(fas_in, targets)
    for c in fas:
        validate_fault(c, scenario)

    runs = options.runs if options.runs is not None else scenario.monte_carlo.runs
    if not isinstance(runs, int) or isinstance(runs, bool) or runs < 2:
        raise ConfigError(
            f"runs must be an integer ≥ 2 (intervals need two runs), got {runs!r}", param="runs"
        )
    t_end = scenario.timing.t_end
    onset = scenario.faults.onset
    window = options.window or (scenario.timing.steady_start, t_end)
    _validate_window(window, t_end, "window")
    deadline = options.deadline if options.deadline is not None else t_end - onset
    if not (math.isfinite(deadline) and deadline > 0 and onset + deadline <= t_end + 1e-12):
        raise ConfigError(
            f"deadline {deadline:g} s: the detection window [{onset:g} s, {onset + deadline:g} s) "
            f"must be non-empty and end by the end of the run ({t_end:g} s)",
            param="deadline",
        )

    # windows longer than the run (n_out of plant/simulate.py) are rejected before any simulation
    compiled.check_windows(round(t_end * scenario.timing.output_rate), scenario.timing.output_rate)

    # --- residuals -------------------------------------------------------------------------
    classes = registry.for_residuals(compiled.residuals)
    estimators = [cls(scenario) for cls in classes]
    from ehafdi.bank import Request

    all_cases = list(cases) + [c for c in fas if c not in cases]
    # only the rows the hypothesis reads are read from the bank (and verified)
    wanted = list(compiled.residuals)
    rate = scenario.timing.output_rate
    # the samples before the earlier window less the hypothesis's warm-up are never read (a
    # quarter of every run in the default scenario); a recursion (cusum) reads them all
    back = None if compiled.lookback(rate) is None else compiled.warmup(rate)
    cut = first_needed_sample(window, onset, rate, back)
    requests = [
        Request(scenario, c, runs, estimators, residuals=wanted, samples=slice(cut, None))
        for c in all_cases
    ]
    n_grid = math.prod(len(v) for v in grid.values())
    # every case's residuals at once, plus its sweep counts: alarms and first alarm (int64) per
    # run and grid point, for two windows
    need = session.requests_bytes(requests) + len(all_cases) * 2 * 2 * 8.0 * runs * n_grid
    session.check_memory(
        need, f"{len(all_cases)} cases × {runs} runs × a grid of {n_grid} points", "runs"
    )
    t0 = time.perf_counter()
    warm = _compile_sweep_meanwhile(compiled, grid, scenario, session.parallel)
    sets = session.compute(requests)
    if warm is not None:
        warm.join()
    t_res = time.perf_counter() - t0

    # --- sweeps (one pass per case and window) ---------------------------------------------
    t0 = time.perf_counter()
    sample_win, run_win, onset_idx = _window_slices(sets[0], window, onset, deadline)
    axes = tuple(grid)
    # the ceiling: a top-level consec(R > T, n) (or R > T) test on the residual the first swept
    # threshold is compared with (asked of the checked tree, not of the text)
    residual = query.residual_of(compiled, axes[0])
    n_consec = None
    if residual is not None:
        n_consec = query.consec_length(compiled, residual, axes[0], sets[0].rate)
    counts: dict[str, tuple[Sweep, Sweep]] = {}
    ceiling_data: dict[str, np.ndarray] = {}
    progress = session.progress
    for i, case in enumerate(all_cases):
        progress("sweep", i, len(all_cases))
        sig = sets[i]
        data = {name: sig[name] for name in compiled.residuals}
        warm = compiled.warmup(sig.rate)
        per = []
        for win in (sample_win, run_win):
            # a decision at sample k reads samples k - warmup .. k only (trailing windows), so
            # sweeping the slice from win.start - warmup gives the same decisions in the window
            # (a recursion such as cusum depends on every earlier sample: no slicing then)
            lo = 0 if compiled.lookback(sig.rate) is None else max(0, win.start - warm)
            part = {k: v[:, lo : win.stop] for k, v in data.items()}
            sw = compiled.sweep(
                part, grid, window=slice(win.start - lo, win.stop - lo), rate=sig.rate
            )
            first = np.where(np.asarray(sw.first) >= 0, np.asarray(sw.first) + lo, -1)
            # the same Sweep, its indices absolute in the case's residuals, with their period
            per.append(replace(sw, first=first, window=(win.start, win.stop), dt=sig.dt))
        counts[case.label] = (per[0], per[1])
        if n_consec is not None:
            ceiling_data[case.label] = np.array(sig[residual][:, sample_win])
        sets[i] = None  # release this case's residuals before the next one
    t_sweep = time.perf_counter() - t0

    # --- rates -----------------------------------------------------------------------------
    t0 = time.perf_counter()
    kw = {"level": options.level, "sample_method": options.sample_method}
    kw["run_method"] = options.run_method
    fa_rates = {c.label: case_rates(c.label, *counts[c.label], **kw) for c in fas}
    windows = {"sample": (float(window[0]), float(window[1])), "run": (onset, onset + deadline)}
    values = tuple(grid[a] for a in axes)
    grids = []
    for c in cases:
        det = case_rates(c.label, *counts[c.label], onset_index=onset_idx, **kw)
        grids.append(GridRoc(c.label, axes, values, det, fa_rates, windows))

    ceilings: dict[str, Ceiling] = {}
    if n_consec is not None and NF.label in ceiling_data:
        for c in cases:
            shifts, sigma = shift_and_sigma(ceiling_data[c.label], ceiling_data[NF.label])
            if sigma > 0:
                ceilings[c.label] = Ceiling(residual, axes[0], n_consec, shifts, sigma)
    t_rates = time.perf_counter() - t0
    progress("done", 1, 1)

    return RocStudy(
        name=hyp.name,
        expression=hyp.expression,
        path=path,
        targets=targets,
        grids=tuple(grids),
        ceilings=ceilings,
        fas=fas,
        runs=runs,
        onset=onset,
        windows=windows,
        estimators=tuple(e.fingerprint() for e in estimators),
        acceptance=options.acceptance,
        level=options.level,
        timings={"residuals": t_res, "sweep": t_sweep, "rates": t_rates},
    )


# --- single-residual ROC ------------------------------------------------------------------------


def residual_sweep_counts(
    values: np.ndarray, thresholds: np.ndarray, window: slice, dt: float, threshold: str = "T"
) -> Sweep:
    """Sweep counts of ``values > T`` for every ``T`` at once (one sort per run).

    Parameters
    ----------
    values
        One residual, shape ``(n_runs, n_samples)``.
    thresholds
        Ascending thresholds, shape ``(n_T,)``.
    window
        Absolute sample slice the counts cover.

    Returns
    -------
    Sweep
        One axis named ``threshold``.
    """
    x = np.asarray(values, float)[:, window]
    t = np.asarray(thresholds, float)
    from ehafdi.hypotheses._kernels import sorted_exceedances

    n_runs = x.shape[0]

    if t.size > 1 and np.any(t[1:] < t[:-1]):  # (a NaN threshold, np.unique's last, passes)
        raise ConfigError("residual_sweep_counts: thresholds must be ascending")
    # count of samples > T = n − #(samples ≤ T) from each run's sorted window, and the first
    # sample with x > T = the first index where the running max > T: numpy's SIMD sort (3×
    # faster here than binning every sample among the thresholds), then one merge of each
    # sorted row with the thresholds (a binary search per threshold and run cost 1.2 s of the
    # paper's warm report)
    xs = np.sort(x, axis=1)
    runmax = np.maximum.accumulate(x, axis=1)
    alarms = np.empty((n_runs, t.size), np.int64)
    first = np.empty((n_runs, t.size), np.int64)
    sorted_exceedances(xs, runmax, t, int(window.start), alarms, first)
    return sweep_counts((threshold,), (t,), alarms, first, window, dt)


@dataclass(frozen=True, eq=False)
class ResidualRoc:
    """Single-residual ROC: ``residual > T`` over a threshold grid, a curve per magnitude.

    Attributes
    ----------
    residual, threshold
        The residual and the swept threshold's name (``Tx3`` for ``Rx3``).
    thresholds
        Ascending threshold values.
    pfa
        Per-sample and per-run P_FA against NF (``{"sample": Interval, "run": Interval}``).
    curves
        Target label → ``{"sample": Interval, "run": Interval}`` P_D.
    auc
        Target label → area under the per-sample ROC.
    """

    residual: str
    threshold: str
    thresholds: np.ndarray
    pfa: Mapping[str, Any]
    curves: Mapping[str, Mapping[str, Any]]
    auc: Mapping[str, float]
    runs: int
    windows: Mapping[str, tuple[float, float]]
    estimator: dict[str, Any]
    timings: Mapping[str, float]


def residual_roc_of(
    session: Session,
    residual: str,
    faults: Sequence[FaultCase | str],
    *,
    runs: int | None = None,
    window: tuple[float, float] | None = None,
    deadline: float | None = None,
    n_thresholds: int = 201,
    level: float = 0.95,
) -> ResidualRoc:
    """The ROC of one residual against NF (``residual > T``), a curve per fault magnitude.

    The threshold grid is ``n_thresholds`` quantiles of the pooled window samples of every case
    (resolving the per-sample curves) and as many of the per-run maxima over the per-run window
    (resolving the per-run curves); the AUC is the trapezoid area of the
    per-sample curve closed with (0, 0) and (1, 1).
    """
    scenario = session.scenario
    registry = session.registry
    from ehafdi.bank import Request
    from ehafdi.errors import PluginError
    from ehafdi.scenario import validate_fault

    faults = [session.fault(c, "faults") for c in faults]
    try:
        cls = registry.get(registry.owner_of(residual))
    except PluginError as exc:
        listing = "; ".join(
            f"{i.cls.name} produces {', '.join(i.cls.residuals)}" for i in registry.entries()
        )
        raise ConfigError(
            f"residual {residual}: no registered estimator produces it ({listing or 'none'})",
            param="residual",
        ) from exc
    if not faults:
        raise ConfigError(
            "faults: the single-residual ROC needs fault cases such as F1=0.07 (the magnitudes "
            "to plot)",
            param="faults",
        )
    for c in faults:
        if c.is_nominal:
            raise ConfigError(
                "faults NF: the single-residual ROC plots faults against NF", param="faults"
            )
        validate_fault(c, scenario)
    if n_thresholds < 2:
        raise ConfigError(
            f"n_thresholds {n_thresholds}: expected at least 2 thresholds", param="n_thresholds"
        )
    runs = runs if runs is not None else scenario.monte_carlo.runs
    if not isinstance(runs, int) or runs < 2:
        raise ConfigError(f"runs must be an integer ≥ 2, got {runs!r}", param="runs")
    t_end, onset = scenario.timing.t_end, scenario.faults.onset
    window = window or (scenario.timing.steady_start, t_end)
    _validate_window(window, t_end, "window")
    deadline = deadline if deadline is not None else t_end - onset
    if not (deadline > 0 and onset + deadline <= t_end + 1e-12):
        raise ConfigError(
            f"deadline {deadline:g} s must end by the end of the run ({t_end:g} s)",
            param="deadline",
        )

    est = cls(scenario)
    cases = [NF, *faults]
    t0 = time.perf_counter()
    cut = first_needed_sample(window, onset, scenario.timing.output_rate, 0)
    sets = session.compute(
        [
            Request(scenario, c, runs, [est], residuals=[residual], samples=slice(cut, None))
            for c in cases
        ]
    )
    t_res = time.perf_counter() - t0
    t0 = time.perf_counter()
    sample_win, run_win, _ = _window_slices(sets[0], window, onset, deadline)
    pooled = np.concatenate([np.ravel(s[residual][:, sample_win]) for s in sets])
    # per-run maxima over the per-run window: the thresholds where per-run rates change
    maxima = np.concatenate([s[residual][:, run_win].max(axis=1) for s in sets])
    q = np.linspace(0.0, 1.0, n_thresholds)
    # np.quantile's values, from one sort of each (sorted_quantiles: the same bits)
    grid = np.unique(
        np.concatenate([sorted_quantiles(np.sort(pooled), q), sorted_quantiles(np.sort(maxima), q)])
    )
    name = query.threshold_name(residual)
    rates: dict[str, dict[str, Any]] = {}
    for c, s in zip(cases, sets, strict=True):
        sc = residual_sweep_counts(s[residual], grid, sample_win, s.dt, name)
        rc = residual_sweep_counts(s[residual], grid, run_win, s.dt, name)
        rates[c.label] = {
            "sample": per_sample_rate(sc, level=level),
            "run": per_run_rate(rc, level=level),
        }
    pfa = rates.pop(NF.label)
    areas = {lab: auc(pfa["sample"].estimate, r["sample"].estimate) for lab, r in rates.items()}
    return ResidualRoc(
        residual=residual,
        threshold=name,
        thresholds=grid,
        pfa=pfa,
        curves=rates,
        auc=areas,
        runs=runs,
        windows={"sample": tuple(window), "run": (onset, onset + deadline)},
        estimator=est.fingerprint(),
        timings={"residuals": t_res, "rates": time.perf_counter() - t0},
    )
