"""Detection delays from first-alarm indices: median and 90th percentile over detected runs."""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from ehafdi.errors import ConfigError

__all__ = ["DelayStats", "delay_stats", "sorted_linear_quantile"]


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


def sorted_linear_quantile(
    xs: np.ndarray, m: np.ndarray | int, q: np.ndarray | float
) -> np.ndarray:
    """numpy's default (linear) quantile ``q`` of the first ``m`` values of ``xs``, sorted along
    axis 0, bit for bit ``np.quantile``: the virtual index ``v = (m − 1)·q`` between two order
    statistics, interpolated as numpy's ``_lerp`` does (from the upper one when the weight is
    ≥ 0.5). With the sort done once, it costs one gather.

    Parameters
    ----------
    xs
        Sorted along axis 0 (NaN last, as ``np.sort`` puts them): shape ``(n,)``, or
        ``(n, *grid)`` with one column per grid cell.
    m
        How many leading values count, ``1 ≤ m ≤ n``: an int, or an int array of the grid
        shape (a column's non-NaN count).
    q
        Levels in ``[0, 1]``: a float, or an array (with ``xs`` 1-D, any shape; else the grid
        shape).

    Returns
    -------
    ndarray
        Shape of ``m`` and ``q`` broadcast.
    """
    m = np.asarray(m, dtype=np.intp)
    v = (m - 1) * np.asarray(q, dtype=float)
    below = np.floor(v)
    top = v >= m - 1  # the last value (and m = 1)
    prev = np.maximum(np.where(top, m - 1, below), 0).astype(np.intp)
    nxt = np.maximum(np.where(top, m - 1, below + 1), 0).astype(np.intp)
    gamma = v - np.where(top, -1.0, below)
    if xs.ndim == 1:
        a, b = xs[prev], xs[nxt]
    else:
        a = np.take_along_axis(xs, prev[None], axis=0)[0]
        b = np.take_along_axis(xs, nxt[None], axis=0)[0]
    diff = b - a
    return np.where(gamma >= 0.5, b - diff * (1 - gamma), a + diff * gamma)


def _nan_p90(delay: np.ndarray, m: np.ndarray) -> np.ndarray:
    """``np.nanpercentile(delay, 90, axis=0)`` (``m``: the non-NaN count of each column), bit for
    bit, on the whole array at once: numpy runs its 1-D routine per grid cell (9740 calls, 1 s
    of a warm paper report); ``tests/analysis`` compares the two."""
    xs = np.sort(delay, axis=0)  # NaN last: a column's m values come first
    return np.where(m > 0, sorted_linear_quantile(xs, m, 0.9), np.nan)
