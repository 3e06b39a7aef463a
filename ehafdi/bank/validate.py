"""What an estimator must hand the bank before anything is cached, and what a chunk must hold.

An estimator's residuals are checked where a chunk is finished, before it is written: the
declared names in order, the shape ``(runs, len(residuals), n_out)`` on the estimator's time base
(:func:`expected_time_base`, the contract of :meth:`ehafdi.estimators.Estimator.run`), and every
value finite. A NaN or an infinity in a residual has no meaning downstream (a D-matrix cell of
NaN compares false with every threshold, a ROC rate of NaN counts as no detection), so it is an
error of the estimator, named with the residual and the first run and sample where it occurs,
and nothing of that chunk reaches the cache. The same expectations, as a
:class:`Expected`, describe what an entry holds (:func:`expected_chunk`); the store's entries
are checked against their full metadata (:mod:`ehafdi.bank.store`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ehafdi.errors import ConfigError, PluginError
from ehafdi.estimators.base import Estimator, decimation_factor
from ehafdi.scenario import Scenario

__all__ = ["Expected", "check_residuals", "expected_chunk", "expected_time_base"]


@dataclass(frozen=True)
class Expected:
    """What a reader knows an entry's chunks must hold (``None``: not checked): residual
    ``names`` in order, ``n_samples`` per row, sample period ``dt`` and first sample time ``t0``."""

    names: tuple[str, ...] | None = None
    n_samples: int | None = None
    dt: float | None = None
    t0: float | None = None


def expected_time_base(scenario: Scenario, estimator: Estimator) -> tuple[int, float, float]:
    """``(n_out, dt, t0)`` of ``estimator``'s residuals under ``scenario``.

    The plant writes ``n = round(t_end · output_rate)`` samples at ``1 / output_rate`` from
    ``t0 = 0`` (:func:`ehafdi.plant.timing_grid`); an estimator at ``rate`` keeps every ``q``-th
    (``q = output_rate / rate``), so ``n_out = ceil(n / q)`` and ``dt = q / output_rate``.

    Raises
    ------
    ConfigError
        The estimator's rate does not divide the output rate.
    """
    from ehafdi.plant import timing_grid

    n, _, _ = timing_grid(scenario)
    out_rate = float(scenario.timing.output_rate)
    q = decimation_factor(out_rate, estimator.rate, who=f"estimator {estimator.name}")
    return -(-n // q), (1.0 / out_rate) * q, 0.0


def expected_chunk(scenario: Scenario, estimator: Estimator) -> Expected:
    """What a cached chunk of ``estimator``'s residuals under ``scenario`` must hold.

    The names always; the time base when the estimator's rate is valid (else only the names,
    and computing a chunk reports the rate).
    """
    try:
        n_out, dt, t0 = expected_time_base(scenario, estimator)
    except ConfigError:
        return Expected(names=tuple(estimator.residuals))
    return Expected(names=tuple(estimator.residuals), n_samples=n_out, dt=dt, t0=t0)


def check_residuals(
    estimator: Estimator,
    names: Sequence[str],
    values: np.ndarray,
    dt: float,
    t0: float,
    runs: int | Sequence[int],
    scenario: Scenario | None = None,
) -> None:
    """Raise :class:`PluginError` unless ``values`` are valid residuals of ``estimator``.

    Parameters
    ----------
    estimator
        Who computed them (named in the error, with the residual).
    names
        The names the estimator returned; must be its declared :attr:`residuals`, in order.
    values
        Shape ``(n_runs, len(residuals), n_out)``, every value finite.
    dt, t0
        The residuals' time base; with ``scenario``, equal to :func:`expected_time_base`'s
        (``dt`` to a relative 1e-9: ``q / rate`` and ``q · (1 / rate)`` differ by a few ulp).
    runs
        The chunk's run indices (or their count).
    scenario
        The scenario the chunk was computed under (``None``: the time base is not checked).

    Raises
    ------
    PluginError
        Naming the estimator, the residual and what was wrong (first run and sample of a
        non-finite value).
    """
    who = f"estimator {estimator.name}"
    runs = range(runs) if isinstance(runs, int) else tuple(runs)
    n_runs = len(runs)
    declared = tuple(estimator.residuals)
    if tuple(names) != declared:
        raise PluginError(f"{who} produced residuals {list(names)}, declared {list(declared)}")
    arr = np.asarray(values)
    if arr.dtype.kind != "f":
        raise PluginError(f"{who} returned {arr.dtype} residuals, expected floating point")
    if arr.ndim != 3 or arr.shape[:2] != (n_runs, len(declared)):
        raise PluginError(
            f"{who} returned residuals of shape {arr.shape}, expected ({n_runs}, "
            f"{len(declared)}, samples)"
        )
    if not (isinstance(dt, int | float) and math.isfinite(dt) and dt > 0):
        raise PluginError(f"{who} returned a sample period dt={dt!r}, expected a positive number")
    if not (isinstance(t0, int | float) and math.isfinite(t0)):
        raise PluginError(f"{who} returned a start time t0={t0!r}, expected a finite number")
    if scenario is not None:
        n_out, dt_exp, t0_exp = expected_time_base(scenario, estimator)
        if arr.shape[2] != n_out:
            raise PluginError(
                f"{who} returned {arr.shape[2]} samples per residual ({', '.join(declared)}), "
                f"expected {n_out} (t_end × rate)"
            )
        if not math.isclose(dt, dt_exp, rel_tol=1e-9) or not math.isclose(
            t0, t0_exp, rel_tol=1e-9, abs_tol=1e-9 * dt_exp
        ):
            raise PluginError(
                f"{who} returned residuals at dt={dt!r}, t0={t0!r}; expected its time base "
                f"dt={dt_exp!r}, t0={t0_exp!r}"
            )
    finite = np.isfinite(arr)
    if not finite.all():
        run, sig, k = (int(i[0]) for i in np.nonzero(~finite))
        bad = arr[run, sig, k]
        count = int(arr[:, sig].size - np.count_nonzero(finite[:, sig]))
        raise PluginError(
            f"{who}: residual {declared[sig]} is {bad} at run {runs[run]}, sample {k} "
            f"({count} non-finite values in this chunk); nothing was cached"
        )
