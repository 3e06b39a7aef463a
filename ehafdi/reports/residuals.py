"""Reports of ``ehafdi residuals`` and ``ehafdi estimators``: the residual grid plot (like the
paper's Figures 3 and 4, fault ramp marked) and the rows of their tables.

matplotlib is imported only when a plot is drawn, through its object API (no pyplot state), with
the Agg canvas, so it works without a display.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from ehafdi.errors import ConfigError

if TYPE_CHECKING:  # types only: reports draw what a study returned, they run no study
    from ehafdi.estimators.registry import Registry
    from ehafdi.study.residuals import ResidualStudy

__all__ = ["check_plot_path", "estimator_rows", "plot_residual_grid", "stats_rows"]

STATS_HEADERS = (
    "residual",
    "est.",
    "NF mean",
    "NF σ",
    "fault mean",
    "fault σ",
    "shift",
    "± se",
    "shift/σ",
)
ESTIMATOR_HEADERS = ("name", "origin", "consumes", "residuals")


def _g(v: float, digits: int = 3) -> str:
    return "nan" if not math.isfinite(v) else f"{v:.{digits}g}"


def stats_rows(study: ResidualStudy) -> tuple[tuple[str, ...], list[tuple[str, ...]]]:
    """Headers and one row of strings per residual: NF and fault mean/σ over the steady window,
    the paired shift with its standard error, and the shift in no-fault σ (``=`` marks a residual
    bit-identical to its no-fault run)."""
    rows = []
    for s in study.stats:
        rows.append(
            (
                s.name,
                s.estimator,
                _g(s.nominal_mean),
                _g(s.nominal_std),
                _g(s.fault_mean),
                _g(s.fault_std),
                "= NF" if s.identical and not study.case.is_nominal else _g(s.shift),
                # one run has no run-to-run spread: say so rather than print nan
                _g(s.shift_se, 2) if math.isfinite(s.shift_se) else "– (1 run)",
                _g(s.effect, 3),
            )
        )
    return STATS_HEADERS, rows


def estimator_rows(registry: Registry) -> tuple[tuple[str, ...], list[tuple[str, ...]]]:
    """Headers and one row of strings per registered estimator."""
    rows = [
        (e.name, e.origin, ", ".join(e.cls.consumes), ", ".join(e.cls.residuals))
        for e in registry.entries()
    ]
    return ESTIMATOR_HEADERS, rows


def check_plot_path(path: str | Path, what: str = "path") -> Path:
    """The plot file name as a Path; ConfigError unless it ends in .png, .svg or .pdf."""
    p = Path(path)
    if p.suffix.lower() not in (".png", ".svg", ".pdf"):
        raise ConfigError(
            f"{what} {str(path)!r}: expected a .png, .svg or .pdf file name", param=what
        )
    return p


def plot_residual_grid(
    study: ResidualStudy,
    path: str | Path,
    *,
    run: int = 0,
    residuals: Sequence[str] | None = None,
    dpi: int = 120,
    what: str = "path",
) -> Path:
    """Plot every residual against time in a grid, one row per estimator, like Figures 3 and 4.

    Each panel shows run ``run`` without fault (grey) and with the fault (colour); the fault ramp
    (onset → full size) is shaded and the steady window is bracketed by dashed lines.

    Parameters
    ----------
    study
        What :meth:`ehafdi.Session.residuals` returned.
    path
        Output image (``.png``, ``.svg``, ``.pdf``).
    run
        Position on the runs axis to draw.
    residuals
        Residuals to draw (default: all).

    Raises
    ------
    ConfigError
        Unknown residual, run out of range, or the file cannot be written.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    p = check_plot_path(path, what)
    names = list(residuals) if residuals is not None else list(study.fault.names)
    for n in names:
        if n not in study.fault:
            raise ConfigError(f"plot: no residual {n!r}; residuals are {list(study.fault.names)}")
    if not 0 <= run < study.fault.n_runs:
        raise ConfigError(f"plot: run {run} out of range 0..{study.fault.n_runs - 1}")
    rows: list[list[str]] = []
    for est in study.estimators:
        mine = [n for n in names if study.stat(n).estimator == est]
        if mine:
            rows.append(mine)
    ncols = max(len(r) for r in rows)
    fig = Figure(figsize=(3.2 * ncols, 2.3 * len(rows)), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(rows), ncols, squeeze=False, sharex=True)
    t = study.fault.time
    ft = study.scenario.faults
    for i, row in enumerate(rows):
        for j in range(ncols):
            ax = axes[i][j]
            if j >= len(row):
                ax.set_axis_off()
                continue
            name = row[j]
            ax.plot(t, study.nominal[name][run], color="0.6", lw=0.6, label="NF")
            if not study.case.is_nominal:
                ax.plot(t, study.fault[name][run], color="C3", lw=0.6, label=study.case.label)
                # The ramp: the fault grows linearly from onset to full size (Section 3.1).
                ax.axvspan(ft.onset, ft.full, color="C1", alpha=0.15, lw=0)
            for edge in study.window:
                ax.axvline(edge, color="k", ls="--", lw=0.5)
            ax.set_title(f"{name} ({study.stat(name).estimator})", fontsize=9)
            ax.tick_params(labelsize=7, labelbottom=True)
            ax.set_xlabel("t [s]", fontsize=7)
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside upper right", fontsize=8, ncols=2)
    title = f"Effect of {study.case.label} on residuals (run {study.runs[run]}, seed {study.seed})"
    fig.suptitle(title, fontsize=10)
    try:
        fig.savefig(p, dpi=dpi)
    except OSError as exc:
        raise ConfigError(
            f"{what} {str(path)!r}: cannot write: {exc.strerror or exc}", param=what
        ) from None
    return p
