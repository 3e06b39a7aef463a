"""The figures of a system evaluation (notes/fdi-system-evaluation.md §4), from per-run outcomes.

* the **run confusion matrix**: per mode, the share of runs whose decision is each column, with
  Wilson intervals (runs are independent trials);
* the **sample confusion matrix**: per mode, the mean over runs of the share of steady-window
  samples diagnosed each column, with run-level t intervals as ``ehafdi roc`` gives per-sample
  rates (samples of one run are correlated; the run is the unit);
* **DAMADICS-style indices** (ours, after Bartyś et al. 2006, averaged over runs): r_td / r_fd, r_ti,
  r_fi and the times t_dt = t_dp − onset, t_it = t_i − onset;
* **delays** t_d − onset over detected runs, the **minimum detectable / isolable magnitude** and the
  **false-alarm rate per hour**.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ehafdi.analysis.delays import DelayStats, delay_stats
from ehafdi.analysis.intervals import Interval, binomial_interval, run_mean_interval
from ehafdi.errors import ConfigError
from ehafdi.system.diagnosis import RunOutcomes

__all__ = [
    "MinMagnitude",
    "ModeResult",
    "false_alarms_per_hour",
    "min_magnitude",
    "mode_result",
]


def _scalar(iv: Interval) -> dict[str, float]:
    return {"estimate": float(iv.estimate), "lo": float(iv.lo), "hi": float(iv.hi)}


def _delays(ds: DelayStats, n_runs: int) -> dict[str, Any]:
    med, p90 = float(ds.median), float(ds.p90)
    return {
        "median": None if math.isnan(med) else med,
        "p90": None if math.isnan(p90) else p90,
        "n": int(ds.n_detected),
        "share": int(ds.n_detected) / n_runs,
    }


@dataclass(frozen=True, eq=False)
class ModeResult:
    """Every figure of one mode (NF, or one fault at one magnitude).

    Attributes
    ----------
    label, fault, magnitude
        ``"F1=+0.09"``, ``"F1"``, ``0.09`` (``"NF"``, ``None``, ``0.0`` for NF).
    columns
        The decision labels (NF, each group, ambiguous).
    run
        Run confusion row: Interval of shape ``(n_columns,)`` (Wilson); estimates sum to 1.
    sample
        Sample confusion row over the steady window: Interval ``(n_columns,)`` (t over runs).
    detected
        Share of runs with a decision other than NF: P_D, or the per-run false-alarm rate on NF.
    correct, wrong
        Shares of runs decided for a correct group / for another group or ``ambiguous``
        (``None`` for NF).
    delay, t_dt, t_it
        Delays [s] from the onset: to detection (t_d), to first permanent detection (t_dp) and
        to first permanent correct isolation (t_i); median and p90 over the runs where they
        exist (``n_detected`` of them). ``t_it`` is ``None`` for NF.
    r_d, r_ti, r_fi
        Run-level t intervals of the mean share of W's samples with a detection (r_td; r_fd on
        NF), with the correct group (r_ti) and with a wrong group or ambiguous (r_fi); the last
        two ``None`` for NF.
    n_runs
        Runs of this mode.
    delays_s, t_it_s
        Per run: t_d − onset and t_i − onset [s], NaN where they do not exist (for plots).
    """

    label: str
    fault: str | None
    magnitude: float
    columns: tuple[str, ...]
    run: Interval
    sample: Interval
    detected: Interval
    correct: Interval | None
    wrong: Interval | None
    delay: DelayStats
    t_dt: DelayStats
    t_it: DelayStats | None
    r_d: Interval
    r_ti: Interval | None
    r_fi: Interval | None
    n_runs: int
    delays_s: np.ndarray | None = None
    t_it_s: np.ndarray | None = None

    @property
    def is_nominal(self) -> bool:
        return self.fault is None

    def as_dict(self) -> dict[str, Any]:
        """Plain JSON-ready values (``None`` for figures that do not exist)."""
        cols = self.columns
        out: dict[str, Any] = {
            "mode": self.label,
            "fault": self.fault,
            "magnitude": self.magnitude,
            "runs": self.n_runs,
            "run_confusion": {
                c: {
                    "rate": float(self.run.estimate[i]),
                    "lo": float(self.run.lo[i]),
                    "hi": float(self.run.hi[i]),
                }
                for i, c in enumerate(cols)
            },
            "sample_confusion": {
                c: {
                    "rate": float(self.sample.estimate[i]),
                    "lo": float(self.sample.lo[i]),
                    "hi": float(self.sample.hi[i]),
                }
                for i, c in enumerate(cols)
            },
            ("false_alarm" if self.is_nominal else "detected"): _scalar(self.detected),
            "delay": _delays(self.delay, self.n_runs),
            "t_dt": _delays(self.t_dt, self.n_runs),
            ("r_fd" if self.is_nominal else "r_td"): _scalar(self.r_d),
        }
        if not self.is_nominal:
            out["correct_isolation"] = _scalar(self.correct)
            out["wrong_isolation"] = _scalar(self.wrong)
            out["t_it"] = _delays(self.t_it, self.n_runs)
            out["r_ti"] = _scalar(self.r_ti)
            out["r_fi"] = _scalar(self.r_fi)
        return out


def mode_result(
    label: str,
    fault: str | None,
    magnitude: float,
    outcomes: RunOutcomes,
    columns: Sequence[str],
    dt: float,
    *,
    level: float = 0.95,
) -> ModeResult:
    """All figures of one mode from its per-run outcomes.

    Parameters
    ----------
    label, fault, magnitude
        The mode (``fault`` is ``None`` for NF).
    outcomes
        From :func:`~ehafdi.system.diagnosis.run_outcomes` (or several blocks joined).
    columns
        The decision labels, ``NF`` first and ``ambiguous`` last.
    dt
        Sample period [s].
    level
        Confidence level of every interval.

    Raises
    ------
    ConfigError
        Fewer than two runs (a run-level t interval needs two), or counts of a different width.
    """
    o = outcomes
    n = o.n_runs
    n_cols = len(columns)
    if n < 2:
        raise ConfigError(f"mode {label}: at least 2 runs are needed for intervals, got {n}")
    if o.window_counts.shape[1] != n_cols:
        raise ConfigError(
            f"mode {label}: outcomes have {o.window_counts.shape[1]} codes, columns {n_cols}"
        )
    counts = np.bincount(o.decision, minlength=n_cols)
    run = binomial_interval(counts, n, level=level, method="wilson")
    n_steady = o.steady.stop - o.steady.start
    sample = run_mean_interval(o.steady_counts / n_steady, level=level, method="t")
    detected = binomial_interval(int(np.count_nonzero(o.decision)), n, level=level)
    w0, w1 = o.window.start, o.window.stop
    n_w = w1 - w0
    # shares from integer counts (no 1 − x rounding below 0)
    flagged = n_w - o.window_counts[:, 0]
    r_d = run_mean_interval(flagged / n_w, level=level)
    delay = delay_stats(o.t_d, w0, w1, dt)
    t_dt = delay_stats(o.t_dp, w0, w1, dt)
    correct = wrong = t_it = r_ti = r_fi = None
    if fault is not None:
        ok = np.isin(o.decision, np.asarray(o.correct, dtype=np.int64))
        k_ok = int(np.count_nonzero(ok))
        correct = binomial_interval(k_ok, n, level=level)
        wrong = binomial_interval(int(np.count_nonzero(o.decision)) - k_ok, n, level=level)
        t_it = delay_stats(o.t_i, w0, w1, dt)
        right = o.window_counts[:, list(o.correct)].sum(axis=1) if o.correct else np.zeros(n)
        r_ti = run_mean_interval(right / n_w, level=level)
        r_fi = run_mean_interval((flagged - right) / n_w, level=level)
    return ModeResult(
        label=label,
        fault=fault,
        magnitude=float(magnitude),
        columns=tuple(columns),
        run=run,
        sample=sample,
        detected=detected,
        correct=correct,
        wrong=wrong,
        delay=delay,
        t_dt=t_dt,
        t_it=t_it,
        r_d=r_d,
        r_ti=r_ti,
        r_fi=r_fi,
        n_runs=n,
        delays_s=np.where(o.t_d >= 0, (o.t_d - w0) * dt, np.nan),
        t_it_s=None if fault is None else np.where(o.t_i >= 0, (o.t_i - w0) * dt, np.nan),
    )


@dataclass(frozen=True)
class MinMagnitude:
    """The smallest evaluated magnitude whose rate's lower bound reaches ``target``.

    ``magnitude`` is ``None`` when no evaluated magnitude reaches it. ``interpolated`` is the
    magnitude where the lower bound crosses ``target`` by linear interpolation between that grid
    point and the next smaller one (labelled as such; ``None`` when the smallest grid point
    already reaches it or none does).
    """

    fault: str
    magnitude: float | None
    interpolated: float | None
    target: float
    evaluated: tuple[float, ...]

    def as_dict(self) -> dict[str, Any]:
        return {
            "fault": self.fault,
            "magnitude": self.magnitude,
            "interpolated": self.interpolated,
            "criterion": f"lower Wilson bound >= {self.target:g}",
            "evaluated": list(self.evaluated),
        }


def min_magnitude(
    fault: str, magnitudes: Sequence[float], lower: Sequence[float], target: float = 0.9
) -> MinMagnitude:
    """The minimum detectable (or isolable) magnitude of ``fault`` on the evaluated grid (§4).

    Parameters
    ----------
    magnitudes
        The evaluated magnitudes of the fault (any order; compared by absolute size, so F5's
        negative magnitudes work).
    lower
        The lower confidence bound of P_D (or of the correct isolation rate) at each.
    target
        The level to reach (0.9).
    """
    mags = np.asarray(magnitudes, float)
    lo = np.asarray(lower, float)
    if mags.shape != lo.shape or mags.ndim != 1 or mags.size == 0:
        raise ConfigError(
            f"min_magnitude needs one bound per magnitude, got {mags.shape} and {lo.shape}"
        )
    order = np.argsort(np.abs(mags), kind="stable")
    mags, lo = mags[order], lo[order]
    hits = np.flatnonzero(lo >= target)
    if hits.size == 0:
        return MinMagnitude(fault, None, None, target, tuple(mags.tolist()))
    i = int(hits[0])
    interp = None
    if i > 0:
        a0, a1, l0, l1 = mags[i - 1], mags[i], lo[i - 1], lo[i]
        # linear in the magnitude between the last point below the target and the first at it
        interp = float(a0 + (target - l0) / (l1 - l0) * (a1 - a0))
    return MinMagnitude(fault, float(mags[i]), interp, target, tuple(mags.tolist()))


def false_alarms_per_hour(nf_detected: Interval, window_s: float) -> dict[str, float]:
    """False alarms per hour of NF operation from the per-run false-alarm rate (§4).

    A run counts at most one false alarm (its decision, the first-alarm policy), so the rate is
    (false alarms per run) / (window length) × 3600 s, with the Wilson bounds scaled alike.
    """
    if not window_s > 0:
        raise ConfigError(f"window length must be positive, got {window_s!r}")
    scale = 3600.0 / window_s
    return {
        "estimate": float(nf_detected.estimate) * scale,
        "lo": float(nf_detected.lo) * scale,
        "hi": float(nf_detected.hi) * scale,
        "window_s": float(window_s),
    }
