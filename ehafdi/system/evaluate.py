"""A system on residual arrays: per-mode outcomes, figures, and the whole evaluation's summary.

:func:`mode_outcomes` runs every detector on one mode's residuals and turns the decisions into
per-run outcomes; :func:`evaluation` gathers the modes' figures with the minimum detectable and
isolable magnitudes and the false-alarm rate per hour into an :class:`Evaluation`. Nothing here
knows where the residuals come from (``ehafdi.study.evaluate`` reads them through the bank).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ehafdi.errors import ConfigError
from ehafdi.system.diagnosis import RunOutcomes, detector_decisions, diagnose, run_outcomes
from ehafdi.system.metrics import MinMagnitude, ModeResult, false_alarms_per_hour, min_magnitude
from ehafdi.system.spec import DesignRuns, System

__all__ = ["Evaluation", "evaluation", "mode_outcomes"]


def mode_outcomes(
    system: System,
    signals: Mapping[str, np.ndarray],
    *,
    fault: str | None,
    window: slice,
    steady: slice,
    rate: float | None = None,
    persistence: int | None = None,
    offset: int = 0,
    threads: int | None = None,
) -> RunOutcomes:
    """Per-run outcomes of one mode's runs.

    Parameters
    ----------
    system
        The system.
    signals
        Residual name → ``(runs, n_samples)`` for the system's residuals; sample 0 of these
        arrays is absolute sample ``offset`` of the run.
    fault
        The runs' true fault code (``None`` for NF): its groups are the correct decisions.
    window, steady
        W = [onset, t_end) and the steady window, absolute sample slices.
    rate
        Samples per second (duration windows of the hypotheses).
    persistence
        p; default the system's.
    offset
        Absolute index of the arrays' first sample. A decision at k reads samples
        k − warm-up .. k, so ``offset <= window.start - system.warmup(rate)`` gives the same
        decisions in W as the whole run would.
    threads
        Threads per hypothesis evaluation (the result does not depend on it).

    Returns
    -------
    RunOutcomes
        With absolute sample indices.
    """
    p = system.persistence if persistence is None else persistence
    w = slice(window.start - offset, window.stop - offset)
    s = slice(steady.start - offset, steady.stop - offset)
    if w.start < 0 or s.start < 0:
        raise ConfigError(
            f"the residual arrays start at sample {offset}, after the window start "
            f"{min(window.start, steady.start)}"
        )
    dec = detector_decisions(system, signals, rate, threads=threads)
    diag = diagnose(dec, system.group_index(), len(system.groups))
    if diag.ndim != 2:
        raise ConfigError(f"residuals must be (runs, samples), got a diagnosis of {diag.shape}")
    out = run_outcomes(diag, len(system.groups), system.correct_columns(fault), w, s, p)
    shift = lambda a: np.where(a >= 0, a + offset, -1)  # noqa: E731
    return RunOutcomes(
        decision=out.decision,
        t_d=shift(out.t_d),
        t_i=shift(out.t_i),
        t_dp=shift(out.t_dp),
        window_counts=out.window_counts,
        steady_counts=out.steady_counts,
        correct=out.correct,
        window=slice(window.start, window.stop),
        steady=slice(steady.start, steady.stop),
    )


@dataclass(frozen=True, eq=False)
class Evaluation:
    """A system's figures over its modes (notes/fdi-system-evaluation.md §4).

    Attributes
    ----------
    system
        The system's name.
    columns
        The decisions: ``NF``, each group, ``ambiguous``.
    modes
        One :class:`ModeResult` per mode, NF first when evaluated.
    min_detectable, min_isolable
        Per fault: the smallest evaluated magnitude with P_D (resp. correct isolation) ≥ 0.9 on
        its lower Wilson bound.
    false_alarms_per_hour
        From the NF mode's per-run false-alarm rate (``None`` without an NF mode).
    runs
        ``(first run index, runs per mode)`` of these figures.
    design
        The system's design runs (``None`` if not stated).
    in_sample
        Whether ``runs`` overlap the design runs (the figures are then optimistic).
    persistence
        p used.
    windows
        ``{"window": (onset, t_end), "steady": (t0, t1)}`` [s].
    level
        Confidence level of every interval.
    """

    system: str
    columns: tuple[str, ...]
    modes: tuple[ModeResult, ...]
    min_detectable: Mapping[str, MinMagnitude]
    min_isolable: Mapping[str, MinMagnitude]
    false_alarms_per_hour: Mapping[str, float] | None
    runs: tuple[int, int]
    design: DesignRuns | None
    in_sample: bool
    persistence: int
    windows: Mapping[str, tuple[float, float]]
    level: float
    extra: Mapping[str, Any] = field(default_factory=dict)

    def mode(self, label: str) -> ModeResult:
        for m in self.modes:
            if m.label == label:
                return m
        raise KeyError(label)

    @property
    def nf(self) -> ModeResult | None:
        return next((m for m in self.modes if m.is_nominal), None)

    def run_matrix(self) -> np.ndarray:
        """The run confusion matrix's estimates, shape ``(n_modes, n_columns)``."""
        return np.stack([m.run.estimate for m in self.modes])

    def sample_matrix(self) -> np.ndarray:
        """The sample confusion matrix's estimates, shape ``(n_modes, n_columns)``."""
        return np.stack([m.sample.estimate for m in self.modes])

    def as_dict(self) -> dict[str, Any]:
        nf = self.nf
        label = "in-sample (design runs)" if self.in_sample else "held-out"
        return {
            "system": self.system,
            "columns": list(self.columns),
            "runs": {
                "first": self.runs[0],
                "last": self.runs[0] + self.runs[1] - 1,
                "per_mode": self.runs[1],
                "kind": label,
            },
            "design_runs": None
            if self.design is None
            else {
                "first": self.design.runs_from,
                "last": self.design.stop - 1,
                "runs": self.design.runs,
            },
            "in_sample": self.in_sample,
            "persistence": self.persistence,
            "windows": {k: list(v) for k, v in self.windows.items()},
            "level": self.level,
            "false_alarm_per_run": None if nf is None else nf.as_dict()["false_alarm"],
            "false_alarms_per_hour": self.false_alarms_per_hour,
            "min_detectable": {k: v.as_dict() for k, v in self.min_detectable.items()},
            "min_isolable": {k: v.as_dict() for k, v in self.min_isolable.items()},
            "modes": [m.as_dict() for m in self.modes],
            **dict(self.extra),
        }


def evaluation(
    system: System,
    results: Sequence[ModeResult],
    *,
    runs: tuple[int, int],
    windows: Mapping[str, tuple[float, float]],
    level: float = 0.95,
    persistence: int | None = None,
    target: float = 0.9,
    extra: Mapping[str, Any] | None = None,
) -> Evaluation:
    """Gather mode results into an :class:`Evaluation` with the per-fault summaries.

    Parameters
    ----------
    results
        One per mode (from :func:`~ehafdi.system.metrics.mode_result`).
    runs
        ``(first run index, runs per mode)``.
    windows
        ``{"window": (onset, t_end), "steady": (t0, t1)}`` [s].
    target
        The rate the minimum magnitudes must reach on their lower bound.
    """
    by_fault: dict[str, list[ModeResult]] = {}
    for r in results:
        if r.fault is not None:
            by_fault.setdefault(r.fault, []).append(r)
    det = {
        f: min_magnitude(f, [r.magnitude for r in rs], [float(r.detected.lo) for r in rs], target)
        for f, rs in by_fault.items()
    }
    iso = {
        f: min_magnitude(f, [r.magnitude for r in rs], [float(r.correct.lo) for r in rs], target)
        for f, rs in by_fault.items()
    }
    nf = next((r for r in results if r.fault is None), None)
    t0, t1 = windows["window"]
    fah = None if nf is None else false_alarms_per_hour(nf.detected, t1 - t0)
    in_sample = system.design is not None and system.design.overlaps(*runs)
    return Evaluation(
        system=system.name,
        columns=system.columns,
        modes=tuple(results),
        min_detectable=det,
        min_isolable=iso,
        false_alarms_per_hour=fah,
        runs=(int(runs[0]), int(runs[1])),
        design=system.design,
        in_sample=bool(in_sample),
        persistence=system.persistence if persistence is None else persistence,
        windows={k: (float(a), float(b)) for k, (a, b) in windows.items()},
        level=level,
        extra=dict(extra or {}),
    )
