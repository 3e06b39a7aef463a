"""Detection delays from first-alarm indices: median and 90th percentile over detected runs."""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from ehafdi.errors import ConfigError

__all__ = ["DelayStats", "delay_stats"]


@dataclass(frozen=True, eq=False)
class DelayStats:
    """Detection delays over a grid of thresholds.

    Attributes
    ----------
    median, p90
        Delay from the fault onset to the first alarm [s], over the runs that detected; NaN
        where no run detected. Arrays of the grid shape.
    n_detected
        Number of detecting runs per grid cell (int array of the grid shape).
    """

    median: np.ndarray
    p90: np.ndarray
    n_detected: np.ndarray


def delay_stats(first: np.ndarray, onset_index: int, stop_index: int, dt: float) -> DelayStats:
    """Delays of the first alarms in ``[onset_index, stop_index)``.

    Parameters
    ----------
    first
        Shape ``(n_runs, *grid)``: absolute sample index of each run's first alarm in the
        detection window, ``-1`` if none (as :attr:`Sweep.first`).
    onset_index
        Sample index of the fault onset (the delay origin).
    stop_index
        End of the detection window (exclusive): alarms at or after it do not count.
    dt
        Sample period [s].

    Returns
    -------
    DelayStats
        Median and 90th percentile (numpy's linear interpolation between order statistics) of
        ``(first - onset_index) * dt`` over the detecting runs.
    """
    first = np.asarray(first)
    if first.ndim < 1:
        raise ConfigError(f"first-alarm indices need a runs axis, got shape {first.shape}")
    if dt <= 0:
        raise ConfigError(f"sample period must be positive, got {dt!r}")
    detected = (first >= onset_index) & (first < stop_index)
    delay = np.where(detected, (first - onset_index) * dt, np.nan)
    with warnings.catch_warnings():
        # a cell where no run detected has an all-NaN column: its delay is NaN, by design
        warnings.simplefilter("ignore", RuntimeWarning)
        median = np.nanmedian(delay, axis=0)
    p90 = _nan_p90(delay, detected.sum(axis=0))
    return DelayStats(
        median=np.asarray(median), p90=np.asarray(p90), n_detected=detected.sum(axis=0)
    )


def _nan_p90(delay: np.ndarray, m: np.ndarray) -> np.ndarray:
    """``np.nanpercentile(delay, 90, axis=0)`` (``m``: the non-NaN count of each column), bit for
    bit, on the whole array at once: numpy runs its 1-D routine per grid cell (9740 calls, 1 s
    of a warm paper report). Its linear method: virtual index ``v = (m - 1) · 0.9`` into the
    column's sorted values, interpolated between its neighbours as numpy's ``_lerp`` does
    (from the upper one when the weight is ≥ 0.5); ``tests/analysis`` compares the two."""
    xs = np.sort(delay, axis=0)  # NaN last: a column's m values come first
    m = np.asarray(m, dtype=np.intp)
    v = (m - 1) * 0.9
    below = np.floor(v)
    top = v >= m - 1  # the last value (and m = 1)
    prev = np.where(top, m - 1, below).astype(np.intp)
    nxt = np.where(top, m - 1, below + 1).astype(np.intp)
    gamma = v - np.where(top, -1.0, below)
    a = np.take_along_axis(xs, np.maximum(prev, 0)[None], axis=0)[0]
    b = np.take_along_axis(xs, np.maximum(nxt, 0)[None], axis=0)[0]
    diff = b - a
    out = np.where(gamma >= 0.5, b - diff * (1 - gamma), a + diff * gamma)
    return np.where(m > 0, out, np.nan)
