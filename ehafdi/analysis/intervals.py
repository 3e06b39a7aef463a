"""Confidence intervals for detection and false-alarm rates, computed over runs.

Two kinds of rate need two kinds of interval:

* **per-run rates** (a run alarms or not) are counts of independent Bernoulli trials, one per
  Monte Carlo run: :func:`binomial_interval` gives the Wilson score or the Clopper–Pearson
  ("exact") interval, both from :meth:`scipy.stats.binomtest`'s ``proportion_ci``;
* **per-sample rates** (the fraction of window samples on which a hypothesis holds) average
  strongly autocorrelated indicators, so the samples of one run are *not* independent trials.
  The run is the unit: :func:`run_mean_interval` takes one fraction per run and gives a Student-t
  interval on their mean (or a seeded percentile bootstrap over runs).

Every function is vectorised over a grid of thresholds: counts and fractions carry the runs axis
first and any grid shape after it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ehafdi.errors import ConfigError

__all__ = [
    "BINOMIAL_METHODS",
    "RUN_MEAN_METHODS",
    "Interval",
    "binomial_interval",
    "run_mean_interval",
]

BINOMIAL_METHODS = ("wilson", "exact")
"""``"wilson"``: Wilson score interval; ``"exact"``: Clopper–Pearson (coverage ≥ level)."""

RUN_MEAN_METHODS = ("t", "bootstrap")
"""``"t"``: Student-t on the per-run fractions; ``"bootstrap"``: percentile bootstrap over runs."""


@dataclass(frozen=True, eq=False)
class Interval:
    """A rate estimate with its two-sided confidence interval, over a grid.

    Attributes
    ----------
    estimate, lo, hi
        Arrays of the grid's shape (``()`` for a single rate).
    n
        Number of runs the rate was computed from.
    level
        Confidence level, e.g. ``0.95``.
    method
        How ``lo``/``hi`` were computed (one of :data:`BINOMIAL_METHODS` or
        :data:`RUN_MEAN_METHODS`).
    """

    estimate: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    n: int
    level: float
    method: str


def _check_level(level: float) -> None:
    if not (0.0 < level < 1.0):
        raise ConfigError(f"confidence level must lie in (0, 1), got {level!r}")


def binomial_interval(
    k: np.ndarray | int, n: int, *, level: float = 0.95, method: str = "wilson"
) -> Interval:
    """Interval for a binomial proportion ``k / n`` (independent trials: one per run).

    Parameters
    ----------
    k
        Success counts, any shape (e.g. the grid shape), integers in ``[0, n]``.
    n
        Number of trials (runs), the same for every cell.
    level
        Two-sided confidence level.
    method
        ``"wilson"`` (score interval; close to nominal on average, can dip below it for some p)
        or ``"exact"`` (Clopper–Pearson: never below nominal, conservative).

    Returns
    -------
    Interval
        ``estimate = k / n`` and the bounds, arrays of ``k``'s shape.
    """
    _check_level(level)
    if method not in BINOMIAL_METHODS:
        raise ConfigError(
            f"binomial interval method must be one of {BINOMIAL_METHODS}, got {method!r}"
        )
    k = np.asarray(k)
    if n <= 0:
        raise ConfigError(f"a binomial interval needs at least one trial, got n = {n}")
    if k.size and (k.min() < 0 or k.max() > n):
        raise ConfigError(f"binomial counts must lie in [0, {n}], got [{k.min()}, {k.max()}]")
    ki = k.astype(np.int64)
    # each distinct count once (a grid holds at most n + 1 distinct counts)
    uniq, inverse = np.unique(ki, return_inverse=True)
    if method == "wilson":
        lo_u, hi_u = _wilson_scipy(uniq, int(n), level)
    else:
        from scipy.stats import binomtest  # only here: importing scipy.stats takes 0.7 s

        lo_u = np.empty(uniq.shape, float)
        hi_u = np.empty(uniq.shape, float)
        for i, kk in enumerate(uniq):
            ci = binomtest(int(kk), n).proportion_ci(confidence_level=level, method=method)
            lo_u[i], hi_u[i] = ci.low, ci.high
    shape = ki.shape
    return Interval(
        estimate=ki / n,
        lo=lo_u[inverse].reshape(shape),
        hi=hi_u[inverse].reshape(shape),
        n=int(n),
        level=level,
        method=method,
    )


def _wilson_scipy(k: np.ndarray, n: int, level: float) -> tuple[np.ndarray, np.ndarray]:
    """Two-sided Wilson score bounds for counts ``k`` (1-D) of ``n`` trials: scipy's
    ``binomtest(k, n).proportion_ci(method="wilson")``, the same operations in the same order
    on arrays (bit for bit: ``tests/analysis`` compares every count), without constructing a
    test per count (its p-value alone, a sum of binomial pmfs, was 4.7 s of a warm report)."""
    from scipy.special import ndtri

    p = k / n
    z = float(ndtri(0.5 + 0.5 * level))
    denom = 2 * (n + z**2)
    center = (2 * n * p + z**2) / denom
    q = 1 - p
    delta = z / denom * np.sqrt(4 * n * p * q + z**2)
    lo = np.where(k == 0, 0.0, center - delta)
    hi = np.where(k == n, 1.0, center + delta)
    return lo, hi


def _wilson(p: np.ndarray, n: int, level: float) -> tuple[np.ndarray, np.ndarray]:
    """Wilson score bounds for proportions ``p`` of ``n`` trials (closed form, vectorised)."""
    from scipy.special import ndtri

    z = -ndtri((1.0 - level) / 2.0)  # norm.isf, without importing scipy.stats (about 1 s)
    centre = (p + z**2 / (2 * n)) / (1 + z**2 / n)
    half = z * np.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / (1 + z**2 / n)
    return np.clip(centre - half, 0.0, 1.0), np.clip(centre + half, 0.0, 1.0)


def run_mean_interval(
    fractions: np.ndarray,
    *,
    level: float = 0.95,
    method: str = "t",
    n_boot: int = 2000,
    seed: int = 0,
) -> Interval:
    """Interval for the mean over runs of one value per run (a per-sample rate's run fractions).

    Parameters
    ----------
    fractions
        Shape ``(n_runs, *grid)``: each run's fraction of window samples with an alarm.
    level
        Two-sided confidence level.
    method
        ``"t"``: mean ± t_{R-1, (1+level)/2} · sd / √R, clipped to [0, 1] (the runs are
        independent, so the CLT applies to their mean whatever the correlation inside a run);
        where every run has the same fraction (sd = 0) the Wilson interval over the R runs;
        ``"bootstrap"``: percentile bootstrap over runs with ``n_boot`` resamples from ``seed``.
    n_boot, seed
        Bootstrap resamples and their seed (``"bootstrap"`` only; same seed → same bounds).

    Returns
    -------
    Interval
        Arrays of the grid shape; ``n`` is the number of runs.
    """
    from scipy.special import stdtrit  # t.ppf(q, df) = stdtrit(df, q), as scipy.stats defines it

    _check_level(level)
    if method not in RUN_MEAN_METHODS:
        raise ConfigError(
            f"per-sample interval method must be one of {RUN_MEAN_METHODS}, got {method!r}"
        )
    f = np.asarray(fractions, dtype=float)
    if f.ndim < 1 or f.shape[0] < 2:
        raise ConfigError(f"a run-level interval needs at least 2 runs, got shape {f.shape}")
    n_runs = f.shape[0]
    mean = f.mean(axis=0)
    if method == "t":
        sd = f.std(axis=0, ddof=1)
        half = stdtrit(n_runs - 1, 0.5 + level / 2.0) * sd / np.sqrt(n_runs)
        lo, hi = np.clip(mean - half, 0.0, 1.0), np.clip(mean + half, 0.0, 1.0)
        # All runs equal (typically all 0 or all 1): the t-interval collapses to a point. Fall
        # back to the Wilson score interval with the R runs as trials, the bound a Bernoulli run
        # (the widest [0, 1] variable of that mean) would give: never a zero-width claim.
        flat = sd == 0
        if np.any(flat):
            wlo, whi = _wilson(mean, n_runs, level)
            lo, hi = np.where(flat, wlo, lo), np.where(flat, whi, hi)
    else:
        rng = np.random.default_rng(seed)
        # A resample is a multinomial count per run; weights @ fractions gives every mean at once.
        weights = rng.multinomial(n_runs, np.full(n_runs, 1.0 / n_runs), size=n_boot)
        boot = (weights @ f.reshape(n_runs, -1)) / n_runs
        alpha = 1.0 - level
        lo = np.quantile(boot, alpha / 2.0, axis=0).reshape(mean.shape)
        hi = np.quantile(boot, 1.0 - alpha / 2.0, axis=0).reshape(mean.shape)
    return Interval(
        estimate=mean, lo=np.asarray(lo), hi=np.asarray(hi), n=n_runs, level=level, method=method
    )
