"""Reports of ``ehafdi residuals`` and ``ehafdi estimators``: the residual grid plot (like the
paper's Figures 3 and 4, fault ramp marked) and the rows of their tables.

matplotlib is imported only when a plot is drawn, through its object API (no pyplot state), with
the Agg canvas, so it works without a display.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ehafdi.errors import ConfigError

if TYPE_CHECKING:  # types only: reports draw what a study returned, they run no study
    from ehafdi.estimators.registry import Registry
    from ehafdi.study.residuals import ResidualStudy

__all__ = [
    "RESIDUAL_UNITS",
    "check_plot_path",
    "estimator_rows",
    "plot_residual_grid",
    "residual_unit",
    "stats_rows",
]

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


RESIDUAL_UNITS = {"Rx": "V", "Rp": "ksc", "K": "kgf·m/deg", "B": "kgf/cm²"}
"""Units of the paper's residuals by their prefix: measurement residuals (measured − predicted
x_m, P_mm) and parameter residuals (nominal − estimated K_SD, β)."""


def residual_unit(name: str, registry: Any = None) -> str:
    """The unit of a residual: the estimator's ``units`` (a plugin's), else the paper's by the
    name's prefix (``Rx3`` → V), else ``-``."""
    if registry is not None:
        try:
            unit = registry.get(registry.owner_of(name)).unit_of(name)
        except Exception:  # an unknown name: fall back to the prefix
            unit = "-"
        if unit != "-":
            return unit
    import re

    m = re.fullmatch(r"(Rx|Rp|K|B)[0-9]+", name)
    return RESIDUAL_UNITS[m.group(1)] if m else "-"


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
    # estimator by estimator, filled row-major: no empty panel but the ones the legend uses
    names = [n for est in study.estimators for n in names if study.stat(n).estimator == est]
    ncols = min(4, len(names))
    nrows = -(-len(names) // ncols)
    fig = Figure(figsize=(3.3 * ncols, 2.4 * nrows + 0.6), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False, sharex=True)
    t = study.fault.time
    ft = study.scenario.faults
    # a 0.1 s centred moving mean shows the shift under the per-sample noise
    width = max(1, round(0.1 * study.fault.rate))
    kernel = np.ones(width) / width

    counts = np.convolve(np.ones(len(study.fault.time)), kernel, mode="same")

    def smooth(x: np.ndarray) -> np.ndarray:  # the mean of the samples inside, at the ends too
        return np.convolve(x, kernel, mode="same") / counts

    for k, name in enumerate(names):
        ax = axes[k // ncols][k % ncols]
        nf = study.nominal[name][run]
        if not study.case.is_nominal:
            fx = study.fault[name][run]
            ax.plot(t, fx, color="C3", lw=0.5, alpha=0.45)
            # The ramp: the fault grows linearly from onset to full size (Section 3.1).
            ax.axvspan(ft.onset, ft.full, color="C1", alpha=0.15, lw=0)
        ax.plot(t, nf, color="0.35", lw=0.5, alpha=0.45)  # NF drawn over the fault
        if not study.case.is_nominal:
            ax.plot(t, smooth(fx), color="C3", lw=1.4)
        ax.plot(t, smooth(nf), color="k", lw=1.1)
        for edge in study.window:
            ax.axvline(edge, color="k", ls="--", lw=0.6)
        ax.set_title(f"{name} ({study.stat(name).estimator})", fontsize=9)
        ax.set_ylabel(f"{name} [{residual_unit(name)}]", fontsize=7)
        ax.tick_params(labelsize=7, labelbottom=True)
        ax.set_xlabel("t [s]", fontsize=7)
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles = [
        Line2D([], [], color="0.35", lw=0.8, label="NF (same run), per sample"),
        Line2D([], [], color="k", lw=1.1, label="NF, 0.1 s moving mean"),
    ]
    if not study.case.is_nominal:
        handles += [
            Line2D([], [], color="C3", lw=0.8, alpha=0.6, label=f"{study.case.label}, per sample"),
            Line2D([], [], color="C3", lw=1.4, label=f"{study.case.label}, 0.1 s moving mean"),
            Patch(color="C1", alpha=0.3, label=f"fault ramp {ft.onset:g}–{ft.full:g} s"),
        ]
    handles.append(
        Line2D(
            [], [], color="k", ls="--", lw=0.6,
            label=f"steady window {study.window[0]:g}–{study.window[1]:g} s (statistics)",
        )
    )  # fmt: skip
    spare = [axes[k // ncols][k % ncols] for k in range(len(names), nrows * ncols)]
    for ax in spare:
        ax.set_axis_off()
    if spare:  # the legend fills the empty panels
        spare[0].legend(handles=handles, loc="center left", fontsize=7, frameon=False)
    else:
        fig.legend(handles=handles, loc="outside lower center", fontsize=7, ncols=3)
    title = f"Effect of {study.case.label} on residuals (run {study.runs[run]}, seed {study.seed})"
    fig.suptitle(title, fontsize=10)
    try:
        fig.savefig(p, dpi=dpi)
    except OSError as exc:
        raise ConfigError(
            f"{what} {str(path)!r}: cannot write: {exc.strerror or exc}", param=what
        ) from None
    return p
