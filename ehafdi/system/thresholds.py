"""Choosing a system's thresholds from its detectors' ROC grids (notes/fdi-system-evaluation.md §5).

A system's per-run false-alarm rate on NF is at most the sum of its detectors' rates (union
bound). The designer gives a budget and a split (equal shares by default); each detector's
thresholds are the ROC grid point with the largest P_D at the smallest magnitude of interest
among the points whose P_FA **upper confidence bound** is within its share, on design runs.

Ties (typical when the smallest magnitude is out of reach and every admissible point has the
same P_D there, often 0) are broken by P_D at the next magnitude, and so on up the magnitudes,
then by the smaller P_FA estimate, then by any further tie-break arrays given (smaller first),
then by grid (C) order.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ehafdi.analysis.intervals import Interval
from ehafdi.errors import ConfigError

__all__ = ["SPLITS", "Choice", "choose_point", "split_budget"]

SPLITS = ("equal",)
"""How a system budget is shared among detectors: ``"equal"``, budget / n each."""


def split_budget(budget: float, names: Sequence[str], split: str = "equal") -> dict[str, float]:
    """Each detector's share of the system's false-alarm budget.

    Raises
    ------
    ConfigError
        A budget outside (0, 1), an unknown split, no detector.
    """
    if not (isinstance(budget, int | float) and 0.0 < float(budget) < 1.0):
        raise ConfigError(f"budget = {budget!r}: expected a false-alarm rate in (0, 1)")
    if split not in SPLITS:
        raise ConfigError(f"split = {split!r}: expected one of {', '.join(SPLITS)}")
    if not names:
        raise ConfigError("a budget split needs at least one detector")
    return {n: float(budget) / len(names) for n in names}


@dataclass(frozen=True)
class Choice:
    """The grid point chosen for one detector, with the figures that justify it.

    Attributes
    ----------
    index
        Grid index of the point (``None`` when no point is within the share).
    thresholds
        Threshold name → value at the point (empty when none).
    share
        The detector's false-alarm share.
    pfa, pfa_lo, pfa_hi
        P_FA at the point (estimate, Wilson bounds), on the design runs.
    pd
        Magnitude label → (estimate, lo, hi) of P_D at the point, ascending magnitude.
    admissible
        Grid points whose P_FA upper bound is within the share.
    grid_size
        Points in the grid.
    """

    index: tuple[int, ...] | None
    thresholds: Mapping[str, float]
    share: float
    pfa: float
    pfa_lo: float
    pfa_hi: float
    pd: Mapping[str, tuple[float, float, float]]
    admissible: int
    grid_size: int
    focus: str | None = None

    def as_dict(self) -> dict[str, Any]:
        return {
            "index": None if self.index is None else list(self.index),
            "thresholds": dict(self.thresholds),
            "share": self.share,
            "pfa": {"estimate": self.pfa, "lo": self.pfa_lo, "hi": self.pfa_hi},
            "pd": {k: {"estimate": v[0], "lo": v[1], "hi": v[2]} for k, v in self.pd.items()},
            "admissible": self.admissible,
            "grid_size": self.grid_size,
            "focus": self.focus,
        }

    def reason(self) -> str:
        """One line: why this point."""
        if self.index is None:
            return (
                f"no grid point has a P_FA upper bound ≤ {self.share:.4g} "
                f"(of {self.grid_size}); widen the sweep or raise the budget"
            )
        labels = [x for x in (self.focus or "").split("/") if x in self.pd]
        first = self.focus if labels else next(iter(self.pd))
        est = min(self.pd[x][0] for x in labels or [first])
        return (
            f"largest P_D at {first} ({est:.3f}) among {self.admissible} of {self.grid_size} "
            f"points with P_FA upper bound ≤ {self.share:.4g} (this one: {self.pfa_hi:.4f})"
        )


def choose_point(
    axes: Sequence[str],
    values: Sequence[np.ndarray],
    pd: Mapping[str, Interval],
    pfa: Interval,
    share: float,
    rank: Sequence[np.ndarray] | None = None,
    tie: Sequence[np.ndarray] = (),
    focus: str | None = None,
) -> Choice:
    """The §5 choice on one detector's grid.

    Parameters
    ----------
    axes, values
        Swept threshold names and their ascending values (grid shape ``tuple(len(v))``).
    pd
        Magnitude label → P_D over the grid, **in ascending magnitude** (the first is the
        smallest magnitude of interest; later ones only break ties).
    pfa
        P_FA over the grid (the maximum over the false-alarm set), with its upper bound.
    share
        This detector's budget share: admissible points have ``pfa.hi <= share``.
    rank
        The P_D arrays to rank by, primary first (default: the estimates of ``pd`` in order).
        A detector of a group of several faults ranks by the smallest P_D over its faults at
        each magnitude rank.
    tie
        Further arrays to minimise, in order, after the P_FA estimate (``ehafdi design`` passes
        the per-sample P_FA when it chooses per run: among points that tie per run, the one with
        the most margin against false alarms); grid order decides last.
    focus
        The label of the magnitude the ranking starts from (named in :meth:`Choice.reason`;
        default the first of ``pd``).
    """
    shape = tuple(len(v) for v in values)
    if not pd:
        raise ConfigError("choosing thresholds needs P_D at one magnitude at least")
    for lab, iv in pd.items():
        if np.shape(iv.estimate) != shape:
            raise ConfigError(f"P_D at {lab} has shape {np.shape(iv.estimate)}, grid {shape}")
    if np.shape(pfa.hi) != shape:
        raise ConfigError(f"P_FA has shape {np.shape(pfa.hi)}, grid {shape}")
    ok = np.asarray(pfa.hi).ravel() <= share
    flat = np.flatnonzero(ok)
    size = int(np.prod(shape))
    if flat.size == 0:
        return Choice(None, {}, share, np.nan, np.nan, np.nan, {}, 0, size, focus)
    # lexsort: the last key is the primary one — P_D at the smallest magnitude (descending),
    # then at the next magnitudes, then the smaller P_FA, then grid order
    ranking = [iv.estimate for iv in pd.values()] if rank is None else list(rank)
    for r in ranking:
        if np.shape(r) != shape:
            raise ConfigError(f"a ranking array has shape {np.shape(r)}, grid {shape}")
    keys = [flat]
    for t in reversed(list(tie)):
        if np.shape(t) != shape:
            raise ConfigError(f"a tie-break array has shape {np.shape(t)}, grid {shape}")
        keys.append(np.asarray(t, float).ravel()[flat])
    keys.append(np.asarray(pfa.estimate).ravel()[flat])
    for r in reversed(ranking):
        keys.append(-np.asarray(r, float).ravel()[flat])
    best = int(flat[np.lexsort(keys)[0]])
    idx = tuple(int(i) for i in np.unravel_index(best, shape))
    return Choice(
        index=idx,
        thresholds={a: float(v[i]) for a, v, i in zip(axes, values, idx, strict=True)},
        share=float(share),
        pfa=float(pfa.estimate[idx]),
        pfa_lo=float(pfa.lo[idx]),
        pfa_hi=float(pfa.hi[idx]),
        pd={
            lab: (float(iv.estimate[idx]), float(iv.lo[idx]), float(iv.hi[idx]))
            for lab, iv in pd.items()
        },
        admissible=int(flat.size),
        grid_size=size,
        focus=focus,
    )
