"""Per-sample diagnosis and per-run outcomes of a system (notes/fdi-system-evaluation.md §1, §3).

Everything works on plain arrays. A diagnosis is an integer code per sample: ``0`` is NF,
``1..G`` the system's groups (:attr:`System.groups` order) and ``G + 1`` is ``ambiguous``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ehafdi.errors import ConfigError

__all__ = [
    "RunOutcomes",
    "detector_decisions",
    "diagnose",
    "first_permanent",
    "persistent_first",
    "run_outcomes",
]


def detector_decisions(
    system: Any,
    signals: Mapping[str, np.ndarray],
    rate: float | None = None,
    *,
    threads: int | None = None,
) -> np.ndarray:
    """Every detector's decision at every sample (an undefined decision is 0, as everywhere).

    Parameters
    ----------
    system
        A :class:`~ehafdi.system.spec.System`.
    signals
        Residual name → array ``(..., n_samples)`` for every residual the detectors read.
    rate
        Samples per second (for duration windows).

    Returns
    -------
    numpy.ndarray of bool, shape ``(n_detectors, ..., n_samples)``
    """
    out = [
        d.hypothesis.evaluate(signals, d.thresholds, rate, threads=threads)
        for d in system.detectors
    ]
    return np.stack(out)


def diagnose(decisions: np.ndarray, detector_groups: Sequence[int], n_groups: int) -> np.ndarray:
    """The diagnosis at every sample: NF, one group, or ambiguous (§1).

    Parameters
    ----------
    decisions
        Bool ``(n_detectors, ..., n_samples)``.
    detector_groups
        For each detector, its group's code in ``1..n_groups``.
    n_groups
        G, the number of distinct groups.

    Returns
    -------
    numpy.ndarray of int8, shape ``(..., n_samples)``
        ``0`` where no detector fires, ``g`` where every firing detector declares group g,
        ``n_groups + 1`` (ambiguous) where firing detectors declare different groups.
    """
    dec = np.asarray(decisions, dtype=bool)
    groups = np.asarray(detector_groups, dtype=np.int64)
    if dec.ndim < 1 or dec.shape[0] != groups.size:
        raise ConfigError(
            f"decisions have {dec.shape[0] if dec.ndim else 0} detectors, "
            f"detector_groups {groups.size}"
        )
    if groups.size and (groups.min() < 1 or groups.max() > n_groups):
        raise ConfigError(f"detector groups must lie in 1..{n_groups}, got {groups.tolist()}")
    if n_groups + 1 > np.iinfo(np.int8).max:
        raise ConfigError(f"at most {np.iinfo(np.int8).max - 1} groups, got {n_groups}")
    shape = dec.shape[1:]
    n_firing = np.zeros(shape, dtype=np.int8)  # distinct groups firing at each sample
    diag = np.zeros(shape, dtype=np.int8)
    for g in range(1, n_groups + 1):
        fires = np.any(dec[groups == g], axis=0)
        n_firing += fires
        diag[fires] = g
    diag[n_firing > 1] = n_groups + 1
    return diag


def _window(n: int, window: slice) -> tuple[int, int]:
    w0, w1 = window.start, window.stop
    if w0 is None or w1 is None or not 0 <= w0 < w1 <= n:
        raise ConfigError(f"window {window} must be a non-empty slice inside [0, {n})")
    return int(w0), int(w1)


def persistent_first(diag: np.ndarray, window: slice, persistence: int = 1) -> np.ndarray:
    """Where the first diagnosis other than NF that holds ``persistence`` samples starts (§3).

    Parameters
    ----------
    diag
        Int codes ``(runs, n_samples)``.
    window
        Absolute sample slice W; the stretch must start and end inside it.
    persistence
        p ≥ 1: the same non-NF code on p consecutive samples.

    Returns
    -------
    numpy.ndarray of int64, shape ``(runs,)``
        Absolute sample index of the stretch's start (t_d), ``-1`` if none.
    """
    if isinstance(persistence, bool) or not isinstance(persistence, int) or persistence < 1:
        raise ConfigError(f"persistence must be a whole number of samples ≥ 1, got {persistence!r}")
    d = np.asarray(diag)
    w0, w1 = _window(d.shape[-1], window)
    x = d[:, w0:w1]
    m = x.shape[1]
    idx = np.arange(m)
    if persistence == 1:
        ok = x != 0
    else:
        # length of the constant stretch starting at each sample: the index of the stretch's
        # last sample (first change at or after k) minus k, plus 1 — O(n) for any p
        change = np.empty(x.shape, dtype=bool)
        change[:, :-1] = x[:, 1:] != x[:, :-1]
        change[:, -1] = True
        last = np.where(change, idx, m - 1)
        last = np.minimum.accumulate(last[:, ::-1], axis=1)[:, ::-1]
        ok = (x != 0) & (last - idx + 1 >= persistence)
    hit = ok.any(axis=1)
    return np.where(hit, ok.argmax(axis=1) + w0, -1).astype(np.int64)


def first_permanent(held: np.ndarray, window: slice) -> np.ndarray:
    """The first sample from which ``held`` stays true to the end of the window.

    Parameters
    ----------
    held
        Bool ``(runs, n_samples)``.
    window
        Absolute sample slice W.

    Returns
    -------
    numpy.ndarray of int64, shape ``(runs,)``
        Absolute index, ``-1`` where ``held`` is false at the window's last sample.
    """
    h = np.asarray(held, dtype=bool)
    w0, w1 = _window(h.shape[-1], window)
    x = h[:, w0:w1]
    m = x.shape[1]
    # one past the last sample where it does not hold (0 when it holds throughout)
    rev = ~x[:, ::-1]
    any_off = rev.any(axis=1)
    last_off = m - 1 - rev.argmax(axis=1)
    start = np.where(any_off, last_off + 1, 0)
    return np.where(start < m, start + w0, -1).astype(np.int64)


@dataclass(frozen=True, eq=False)
class RunOutcomes:
    """Per-run outcomes of one mode (§3), the unit of every rate.

    Attributes
    ----------
    decision
        Int ``(runs,)``: the run's decision code (0 = NF when nothing persisted).
    t_d
        Int ``(runs,)``: detection time index (start of the first persistent non-NF stretch), -1.
    t_i
        Int ``(runs,)``: first permanent correct isolation index, -1 if never (or no correct group).
    t_dp
        Int ``(runs,)``: first permanent detection index (never NF again), -1 if never.
    window_counts
        Int ``(runs, G + 2)``: samples of W diagnosed with each code.
    steady_counts
        Int ``(runs, G + 2)``: samples of the steady window diagnosed with each code.
    correct
        The codes of the correct groups (empty for NF).
    window, steady
        The absolute sample slices W and the steady window.
    """

    decision: np.ndarray
    t_d: np.ndarray
    t_i: np.ndarray
    t_dp: np.ndarray
    window_counts: np.ndarray
    steady_counts: np.ndarray
    correct: tuple[int, ...]
    window: slice
    steady: slice

    @property
    def n_runs(self) -> int:
        return int(self.decision.shape[0])

    @staticmethod
    def concatenate(parts: Sequence[RunOutcomes]) -> RunOutcomes:
        """The outcomes of blocks of runs of one mode, joined in order."""
        first = parts[0]
        cat = lambda name: np.concatenate([getattr(p, name) for p in parts])  # noqa: E731
        return RunOutcomes(
            decision=cat("decision"),
            t_d=cat("t_d"),
            t_i=cat("t_i"),
            t_dp=cat("t_dp"),
            window_counts=cat("window_counts"),
            steady_counts=cat("steady_counts"),
            correct=first.correct,
            window=first.window,
            steady=first.steady,
        )


def _code_counts(x: np.ndarray, n_codes: int) -> np.ndarray:
    return np.stack([(x == c).sum(axis=1) for c in range(n_codes)], axis=1).astype(np.int64)


def run_outcomes(
    diag: np.ndarray,
    n_groups: int,
    correct: Sequence[int],
    window: slice,
    steady: slice,
    persistence: int = 1,
) -> RunOutcomes:
    """Per-run decision, t_d, t_i, t_dp and code counts from a diagnosis (§3).

    Parameters
    ----------
    diag
        Int codes ``(runs, n_samples)`` from :func:`diagnose`.
    n_groups
        G.
    correct
        Codes of the groups that contain the run's true fault (empty for NF runs).
    window
        W = [onset, t_end) as an absolute sample slice.
    steady
        The steady window [8 s, 12 s) as an absolute sample slice.
    persistence
        p (samples).
    """
    d = np.asarray(diag)
    if d.ndim != 2:
        raise ConfigError(f"a diagnosis must be (runs, samples), got shape {d.shape}")
    w0, w1 = _window(d.shape[1], window)
    s0, s1 = _window(d.shape[1], steady)
    t_d = persistent_first(d, window, persistence)
    rows = np.arange(d.shape[0])
    decision = np.where(t_d >= 0, d[rows, np.maximum(t_d, 0)], 0).astype(np.int64)
    t_dp = first_permanent(d != 0, window)
    if correct:
        t_i = first_permanent(np.isin(d, np.asarray(correct)), window)
    else:
        t_i = np.full(d.shape[0], -1, dtype=np.int64)
    return RunOutcomes(
        decision=decision,
        t_d=t_d,
        t_i=t_i,
        t_dp=t_dp,
        window_counts=_code_counts(d[:, w0:w1], n_groups + 2),
        steady_counts=_code_counts(d[:, s0:s1], n_groups + 2),
        correct=tuple(int(c) for c in correct),
        window=slice(w0, w1),
        steady=slice(s0, s1),
    )
