"""P_D and P_FA over a threshold grid, from one-pass sweep counts; acceptance, recommendation, AUC.

The input is what :meth:`Hypothesis.sweep` returns for one fault case — per run and per grid
point, the number of alarm samples inside a window and the index of the first alarm — wrapped
with its window in a :class:`~ehafdi.hypotheses.sweep.Sweep` (the one sweep-result type). Two rates come out of it, always named:

* **per-sample** (the paper's): each run's fraction of the window's samples on which the
  hypothesis holds, averaged over runs; its interval is computed over runs
  (:func:`~ehafdi.analysis.intervals.run_mean_interval`), because the samples of one run are
  strongly correlated;
* **per-run**: the fraction of runs with at least one alarm in a window; for the target fault
  that is a *detection* in ``[onset, onset + deadline)``, for a false-alarm-set (FAS) case a
  *false alarm* in a window of the same length. Runs are independent Bernoulli trials, so its
  interval is Wilson or Clopper–Pearson
  (:func:`~ehafdi.analysis.intervals.binomial_interval`).

P_FA over several FAS cases is kept per case and as their maximum (:func:`max_rate`). A grid
point is *acceptable* when P_D > 0.9 and P_FA < 0.1 (:class:`Acceptance`, configurable, on the
estimates or on the confidence bounds); :func:`recommend` picks the acceptable point with the
largest P_D and :func:`pareto_front` lists the non-dominated points.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from ehafdi.analysis.delays import DelayStats, delay_stats, sorted_linear_quantile
from ehafdi.analysis.intervals import Interval, binomial_interval, run_mean_interval
from ehafdi.errors import ConfigError

if TYPE_CHECKING:
    from ehafdi.hypotheses.sweep import Sweep

__all__ = [
    "RATES",
    "Acceptance",
    "CaseRates",
    "GridRoc",
    "Recommendation",
    "auc",
    "best_point",
    "case_rates",
    "check_sweep",
    "consec_gaussian_roc",
    "max_rate",
    "monotonicity",
    "pareto_front",
    "per_run_rate",
    "per_sample_rate",
    "recommend",
    "shift_and_sigma",
    "sorted_quantiles",
    "sweep_counts",
]

RATES = ("sample", "run")
"""The two rate definitions: ``"sample"`` (time fraction) and ``"run"`` (≥ 1 alarm per run)."""


def sweep_counts(
    axes: Sequence[str],
    values: Sequence[np.ndarray],
    alarms: np.ndarray,
    first: np.ndarray,
    window: slice | tuple[int, int],
    dt: float,
) -> Sweep:
    """A :class:`~ehafdi.hypotheses.sweep.Sweep` from counts made elsewhere (e.g. a sort of one
    residual), checked like every sweep the rates read.

    Parameters
    ----------
    axes, values
        Swept threshold names and one ascending array of values each.
    alarms
        Int array ``(n_runs, *grid)``: alarm samples inside ``window``.
    first
        Int array ``(n_runs, *grid)``: absolute index of the first alarm in ``window``, -1 if none.
    window
        Absolute sample range ``[start, stop)`` the counts cover.
    dt
        Sample period [s].
    """
    from ehafdi.hypotheses.sweep import Sweep

    start, stop = (window.start, window.stop) if isinstance(window, slice) else window
    alarms = np.asarray(alarms)
    n = 0 if start is None or stop is None else int(stop) - int(start)
    out = Sweep(
        axes=tuple(axes),
        values=tuple(np.asarray(v, float) for v in values),
        alarms=alarms,
        defined=np.full(alarms.shape, max(n, 0), dtype=np.int64),  # every sample is defined
        first=np.asarray(first),
        direct=(),
        window=(start, stop),  # type: ignore[arg-type]
        dt=float(dt),
    )
    check_sweep(out)
    return out


def check_sweep(sweep: Sweep) -> tuple[int, int]:
    """The sweep's window ``(start, stop)``; ConfigError when its shapes or window are wrong."""
    grid = tuple(len(v) for v in sweep.values)
    if len(sweep.axes) != len(sweep.values):
        raise ConfigError(f"sweep has {len(sweep.axes)} axes but {len(sweep.values)} value arrays")
    for name in ("alarms", "first"):
        arr = np.asarray(getattr(sweep, name))
        if arr.ndim != 1 + len(grid) or arr.shape[1:] != grid:
            raise ConfigError(
                f"sweep {name} has shape {arr.shape}, expected (runs, {', '.join(map(str, grid))})"
            )
    start, stop = sweep.window
    if start is None or stop is None or stop <= start:
        raise ConfigError(
            f"sweep window must be a non-empty range [start, stop), got {sweep.window}"
        )
    return int(start), int(stop)


def per_sample_rate(
    counts: Sweep, *, level: float = 0.95, method: str = "t", seed: int = 0
) -> Interval:
    """Per-sample rate: mean over runs of each run's alarm fraction of the window's samples.

    The denominator is the window length: an undefined decision (a window not yet full) is no
    alarm, as the hypothesis language defines. The interval is over runs (``"t"`` or
    ``"bootstrap"``), never over samples as if they were independent.
    """
    start, stop = check_sweep(counts)
    fractions = np.asarray(counts.alarms) / (stop - start)
    return run_mean_interval(fractions, level=level, method=method, seed=seed)


def per_run_rate(
    counts: Sweep, stop: int | None = None, *, level: float = 0.95, method: str = "wilson"
) -> Interval:
    """Per-run rate: fraction of runs with a first alarm in ``[counts.window[0], stop)``.

    ``stop`` defaults to the window's end; a smaller ``stop`` gives the rate for a shorter
    window from the same sweep (first alarms are monotone in the window end).
    """
    start, end = check_sweep(counts)
    stop = end if stop is None else int(stop)
    if not (start < stop <= end):
        raise ConfigError(
            f"per-run window end {stop} must lie in ({start}, {end}] (sample indices)"
        )
    first = np.asarray(counts.first)
    hit = (first >= start) & (first < stop)
    return binomial_interval(hit.sum(axis=0), first.shape[0], level=level, method=method)


@dataclass(frozen=True, eq=False)
class CaseRates:
    """Both rates of one fault case (a target magnitude or a FAS case) over the grid.

    ``delays`` is set for target cases (delay from the onset of the first alarm in the
    detection window), ``None`` for FAS cases.
    """

    label: str
    sample: Interval
    run: Interval
    delays: DelayStats | None = None

    def rate(self, kind: str) -> Interval:
        if kind not in RATES:
            raise ConfigError(f"rate must be one of {RATES}, got {kind!r}")
        return self.sample if kind == "sample" else self.run


def case_rates(
    label: str,
    sample_counts: Sweep,
    run_counts: Sweep,
    *,
    onset_index: int | None = None,
    run_stop: int | None = None,
    level: float = 0.95,
    sample_method: str = "t",
    run_method: str = "wilson",
) -> CaseRates:
    """Both rates of one case; detection delays when ``onset_index`` is given (target cases).

    Parameters
    ----------
    sample_counts
        Sweep over the per-sample window (default ``[8 s, 12 s)``).
    run_counts
        Sweep over the per-run window, starting at the onset (detection or false-alarm window).
    onset_index
        Sample index of the fault onset: delays are measured from it.
    run_stop
        End of the per-run window (exclusive); defaults to the end of ``run_counts.window``.
    """
    stop = check_sweep(run_counts)[1] if run_stop is None else run_stop
    delays = None
    if onset_index is not None:
        if run_counts.dt is None:
            raise ConfigError("run_counts: a sweep without its sample period dt gives no delays")
        delays = delay_stats(run_counts.first, onset_index, stop, run_counts.dt)
    return CaseRates(
        label=label,
        sample=per_sample_rate(sample_counts, level=level, method=sample_method),
        run=per_run_rate(run_counts, stop, level=level, method=run_method),
        delays=delays,
    )


def max_rate(rates: Sequence[Interval]) -> Interval:
    """The maximum of several P_FA over the FAS cases, cell by cell.

    ``estimate`` is the largest estimate; ``hi`` the largest upper bound (an upper bound on the
    maximum when each case's bound holds); ``lo`` the largest lower bound.
    """
    if not rates:
        raise ConfigError("a maximum over FAS cases needs at least one case")
    if len(rates) == 1:
        return rates[0]
    stack = lambda name: np.stack([getattr(r, name) for r in rates])  # noqa: E731
    return Interval(
        estimate=stack("estimate").max(axis=0),
        lo=stack("lo").max(axis=0),
        hi=stack("hi").max(axis=0),
        n=min(r.n for r in rates),
        level=rates[0].level,
        method=f"max of {len(rates)} cases ({rates[0].method})",
    )


@dataclass(frozen=True)
class Acceptance:
    """The acceptance rule: P_D > ``pd_min`` and P_FA < ``pfa_max`` (strict, as in the paper).

    ``on="estimate"`` compares the point estimates; ``on="bounds"`` asks it of the confidence
    bounds (lower bound of P_D, upper bound of the maximum P_FA), for claims near the boundary.
    """

    pd_min: float = 0.9
    pfa_max: float = 0.1
    on: str = "estimate"

    def __post_init__(self) -> None:
        if self.on not in ("estimate", "bounds"):
            raise ConfigError(f"acceptance must be on 'estimate' or 'bounds', got {self.on!r}")
        if not (0.0 <= self.pd_min <= 1.0 and 0.0 <= self.pfa_max <= 1.0):
            raise ConfigError(
                f"acceptance limits must lie in [0, 1], got P_D > {self.pd_min}, P_FA < {self.pfa_max}"
            )

    def mask(self, pd: Interval, pfa: Interval) -> np.ndarray:
        """Boolean array of the grid shape: which cells meet the rule."""
        if self.on == "estimate":
            return (pd.estimate > self.pd_min) & (pfa.estimate < self.pfa_max)
        return (pd.lo > self.pd_min) & (pfa.hi < self.pfa_max)

    def describe(self) -> str:
        """``"P_D > 0.9 and P_FA < 0.1"``, with ``" (on the confidence bounds)"`` if so."""
        where = "" if self.on == "estimate" else " (on the confidence bounds)"
        return f"P_D > {self.pd_min:g} and P_FA < {self.pfa_max:g}{where}"


@dataclass(frozen=True)
class Recommendation:
    """One grid point with its rates: the recommended (or best available) thresholds."""

    index: tuple[int, ...]
    thresholds: dict[str, float]
    pd: float
    pd_lo: float
    pd_hi: float
    pfa: float
    pfa_lo: float
    pfa_hi: float
    acceptable: bool

    def paper_label(self) -> str:
        """The paper's annotation format: (thresholds..., P_FA, P_D)."""
        th = ", ".join(f"{v:g}" for v in self.thresholds.values())
        return f"({th}, {self.pfa:.3f}, {self.pd:.3f})"

    def as_dict(self) -> dict[str, Any]:
        return {
            "index": list(self.index),
            "thresholds": dict(self.thresholds),
            "pd": self.pd,
            "pd_ci": [self.pd_lo, self.pd_hi],
            "pfa": self.pfa,
            "pfa_ci": [self.pfa_lo, self.pfa_hi],
            "acceptable": self.acceptable,
        }


def _point(
    idx: tuple[int, ...],
    axes: Sequence[str],
    values: Sequence[np.ndarray],
    pd: Interval,
    pfa: Interval,
    acceptable: bool,
) -> Recommendation:
    return Recommendation(
        index=tuple(int(i) for i in idx),
        thresholds={a: float(v[i]) for a, v, i in zip(axes, values, idx, strict=True)},
        pd=float(pd.estimate[idx]),
        pd_lo=float(pd.lo[idx]),
        pd_hi=float(pd.hi[idx]),
        pfa=float(pfa.estimate[idx]),
        pfa_lo=float(pfa.lo[idx]),
        pfa_hi=float(pfa.hi[idx]),
        acceptable=acceptable,
    )


def _argbest(pd: np.ndarray, pfa: np.ndarray, mask: np.ndarray) -> tuple[int, ...] | None:
    """Largest P_D inside ``mask``; ties → smallest P_FA; then the first cell in C order."""
    flat = np.flatnonzero(mask.ravel())
    if flat.size == 0:
        return None
    # lexsort sorts by the last key first: -pd, then pfa, then grid order
    order = np.lexsort((flat, pfa.ravel()[flat], -pd.ravel()[flat]))
    return tuple(int(i) for i in np.unravel_index(flat[order[0]], pd.shape))


def recommend(
    axes: Sequence[str],
    values: Sequence[np.ndarray],
    pd: Interval,
    pfa: Interval,
    acceptance: Acceptance | None = None,
) -> Recommendation | None:
    """The acceptable grid point with the largest P_D (ties: smallest P_FA), or ``None``."""
    acceptance = acceptance or Acceptance()
    idx = _argbest(pd.estimate, pfa.estimate, acceptance.mask(pd, pfa))
    return None if idx is None else _point(idx, axes, values, pd, pfa, True)


def best_point(
    axes: Sequence[str],
    values: Sequence[np.ndarray],
    pd: Interval,
    pfa: Interval,
    pfa_max: float = 0.1,
) -> Recommendation | None:
    """Neyman–Pearson best: the largest P_D with P_FA < ``pfa_max`` (estimates), or ``None``."""
    idx = _argbest(pd.estimate, pfa.estimate, pfa.estimate < pfa_max)
    return None if idx is None else _point(idx, axes, values, pd, pfa, False)


def pareto_front(pd: np.ndarray, pfa: np.ndarray) -> list[tuple[int, ...]]:
    """Grid cells no other cell dominates (P_D ≥ and P_FA ≤, one of them strictly).

    Cells with identical (P_D, P_FA) are represented once, by the first in grid (C) order.
    Returned in ascending P_FA.
    """
    pd = np.asarray(pd, float)
    pfa = np.asarray(pfa, float)
    flat_pd, flat_fa = pd.ravel(), pfa.ravel()
    # ascending P_FA, then descending P_D, then grid order: a cell is on the front iff its P_D
    # beats every cell sorted before it (those have lower P_FA, or equal P_FA and higher P_D)
    order = np.lexsort((np.arange(flat_pd.size), -flat_pd, flat_fa))
    front: list[tuple[int, ...]] = []
    best = -np.inf
    for i in order:
        if flat_pd[i] > best:
            best = flat_pd[i]
            front.append(tuple(int(j) for j in np.unravel_index(i, pd.shape)))
    return front


def monotonicity(values: np.ndarray) -> list[str]:
    """For each axis of a grid array: ``"increasing"``, ``"decreasing"``, ``"constant"`` or ``"none"``.

    Under common random numbers a rate is monotone in every threshold that enters with one
    polarity (non-increasing for ``x > T``, non-decreasing for ``x < T``).
    """
    a = np.asarray(values, float)
    out = []
    for ax in range(a.ndim):
        d = np.diff(a, axis=ax)
        up, down = bool((d >= 0).all()), bool((d <= 0).all())
        out.append(
            "constant" if up and down else "increasing" if up else "decreasing" if down else "none"
        )
    return out


def auc(pfa: np.ndarray, pd: np.ndarray) -> float:
    """Area under an ROC given by points (P_FA, P_D), closed with (0, 0) and (1, 1).

    Trapezoids between the points sorted by P_FA (then P_D): the empirical ROC of a threshold
    sweep on one statistic, whose area tends to P(X_fault > X_NF) as the grid is refined.
    """
    x = np.concatenate([[0.0], np.ravel(pfa), [1.0]])
    y = np.concatenate([[0.0], np.ravel(pd), [1.0]])
    order = np.lexsort((y, x))
    x, y = x[order], y[order]
    return float(np.sum(np.diff(x) * (y[1:] + y[:-1]) / 2.0))


def consec_gaussian_roc(
    pfa: np.ndarray | float, shift: np.ndarray | float, sigma: float, n: int = 2
) -> np.ndarray:
    """Analytical ROC of ``consec(r > T, n)`` on white Gaussian noise plus a mean shift.

    Under NF ``r ~ N(μ, σ²)`` i.i.d., under the fault ``N(μ + δ, σ²)``; then per sample
    ``P_FA = Q(z)^n`` and ``P_D = Q(z - δ/σ)^n`` with ``z = (T - μ)/σ``, so
    ``P_D = Q(Q⁻¹(P_FA^{1/n}) - δ/σ)^n``. For a white innovation this is the ceiling of any
    hypothesis that adds gates (a conjunction only lowers both rates along a concave ROC).

    A shift that varies slowly over time (δ_k ≈ δ_{k-1}) is given as an array of its values
    (e.g. quantiles of its distribution over the window): ``P_D`` is then the mean of
    ``Q(z - δ_k/σ)^n`` over them, the same noise model with the measured shift at each sample.

    Parameters
    ----------
    pfa
        Per-sample false-alarm rates in [0, 1], any shape.
    shift
        Mean shift under the fault (a scalar), or shift values to average over, shape ``(m,)``.
    sigma
        NF standard deviation (same units).
    n
        Consecutive samples required.

    Returns
    -------
    ndarray
        P_D of ``pfa``'s shape.
    """
    # scipy.special, not scipy.stats (whose import is about 1 s): norm.isf(q) is -ndtri(q)
    # and norm.sf(x) is ndtr(-x) in scipy's own definitions
    from scipy.special import ndtr, ndtri

    if sigma <= 0 or n < 1:
        raise ConfigError(f"Gaussian ROC needs sigma > 0 and n ≥ 1, got sigma={sigma}, n={n}")
    p = np.clip(np.asarray(pfa, float), 0.0, 1.0)
    z = -ndtri(p ** (1.0 / n))
    d = np.atleast_1d(np.asarray(shift, float)).reshape((-1,) + (1,) * p.ndim)
    return np.mean(ndtr(-(z[None, ...] - d / sigma)) ** n, axis=0)


def shift_and_sigma(
    fault: np.ndarray, nominal: np.ndarray, n_quantiles: int = 200
) -> tuple[np.ndarray, float]:
    """The shift of a residual under a fault against NF, sample by sample, and its NF σ.

    Under common random numbers run r sees the same noise under the fault and under NF, so the
    per-sample difference ``fault − nominal`` is the fault's shift at each sample (the noise
    cancels). Its distribution over the window is summarised by ``n_quantiles`` mid-quantiles.

    Parameters
    ----------
    fault, nominal
        Window samples of the residual, shape ``(n_runs, n_samples)`` each (CRN runs).

    Returns
    -------
    (shifts, sigma)
        Shift quantiles, shape ``(n_quantiles,)`` (their mean is the mean shift), and the NF
        standard deviation pooled over runs and samples (ddof 1).
    """
    f = np.asarray(fault, float)
    n = np.asarray(nominal, float)
    if f.shape != n.shape:
        raise ConfigError(f"fault and NF windows differ in shape: {f.shape} vs {n.shape}")
    q = np.quantile(f - n, (np.arange(n_quantiles) + 0.5) / n_quantiles)
    return q, float(n.std(ddof=1))


@dataclass(frozen=True, eq=False)
class GridRoc:
    """P_D and P_FA of one hypothesis at one target magnitude over its threshold grid.

    Attributes
    ----------
    target
        The target case's label (``"F1=+0.09"``).
    axes, values
        Swept threshold names and their ascending values.
    fixed
        Thresholds held at one value (not swept).
    detection
        Both rates and the delays of the target case.
    false_alarm
        Both rates of each FAS case, by label.
    windows
        ``{"sample": (t0, t1), "run": (t0, t1)}`` [s]: the per-sample window and the per-run
        detection / false-alarm window.
    """

    target: str
    axes: tuple[str, ...]
    values: tuple[np.ndarray, ...]
    detection: CaseRates
    false_alarm: Mapping[str, CaseRates]
    windows: Mapping[str, tuple[float, float]]
    fixed: Mapping[str, float] = field(default_factory=dict)

    def pd(self, rate: str) -> Interval:
        return self.detection.rate(rate)

    def pfa(self, rate: str) -> Interval:
        """P_FA maximised over the FAS cases."""
        return max_rate([c.rate(rate) for c in self.false_alarm.values()])

    def accepted(self, rate: str, acceptance: Acceptance) -> np.ndarray:
        return acceptance.mask(self.pd(rate), self.pfa(rate))

    def recommend(self, rate: str, acceptance: Acceptance) -> Recommendation | None:
        return recommend(self.axes, self.values, self.pd(rate), self.pfa(rate), acceptance)

    def best(self, rate: str, acceptance: Acceptance) -> Recommendation | None:
        return best_point(self.axes, self.values, self.pd(rate), self.pfa(rate), acceptance.pfa_max)

    def pareto(self, rate: str, acceptance: Acceptance | None = None) -> list[Recommendation]:
        """The Pareto front (ascending P_FA), each point flagged acceptable or not."""
        pd, pfa = self.pd(rate), self.pfa(rate)
        ok = (acceptance or Acceptance()).mask(pd, pfa)
        return [
            _point(i, self.axes, self.values, pd, pfa, bool(ok[i]))
            for i in pareto_front(pd.estimate, pfa.estimate)
        ]


def sorted_quantiles(xs: np.ndarray, q: np.ndarray) -> np.ndarray:
    """``np.quantile(x, q)`` (its default linear method) of the ascending ``xs = np.sort(x)``,
    bit for bit (:func:`~ehafdi.analysis.delays.sorted_linear_quantile`); all NaN when ``x``
    holds a NaN, as numpy. With the sort done once, it costs one gather: ``np.quantile`` with
    200 levels selects 400 order statistics of 9.6 million samples (half a second) each call.

    Parameters
    ----------
    xs
        Sorted samples, shape ``(n,)``, ``n ≥ 1`` (NaN last, as ``np.sort`` puts them).
    q
        Levels in ``[0, 1]``, shape ``(m,)``.

    Returns
    -------
    ndarray
        Shape ``(m,)``.
    """
    xs = np.asarray(xs, dtype=float)
    q = np.asarray(q, dtype=float)
    n = xs.shape[0]
    if n == 0:
        raise ConfigError("sorted_quantiles: no samples")
    if np.isnan(xs[-1]):
        return np.full(q.shape, np.nan)
    return sorted_linear_quantile(xs, n, q)
