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
        p90 = np.nanpercentile(delay, 90.0, axis=0)
    return DelayStats(
        median=np.asarray(median), p90=np.asarray(p90), n_detected=detected.sum(axis=0)
    )
