"""Reports of ``ehafdi roc``: tables like the paper's Tables 4–6, JSON, CSV, plots like Figures 5–13.

Tables are built as plain data (:class:`RocTable`) and rendered with rich only on request
(:func:`rich_tables`, imports rich lazily); plots use matplotlib's Agg backend.
"""

from __future__ import annotations

import csv
import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ehafdi.analysis.intervals import Interval
from ehafdi.analysis.roc import RATES, GridRoc, Recommendation, monotonicity
from ehafdi.errors import ConfigError

__all__ = [
    "CEILING_MIN_PFA",
    "RATE_NAMES",
    "RocTable",
    "build_tables",
    "ceiling_excess",
    "plot_residual_roc",
    "plot_roc",
    "residual_roc_json",
    "rich_tables",
    "study_json",
    "summary_lines",
    "summary_renderables",
    "write_csv",
    "write_residual_csv",
]

RATE_NAMES = {
    "sample": "per-sample (fraction of window samples, mean over runs)",
    "run": "per-run (≥ 1 alarm in the window)",
}


@dataclass(frozen=True)
class RocTable:
    """One table: rows = first swept threshold, columns = second; cells ``"P_D, P_FA"``.

    ``accepted`` and ``recommended`` mark the cells meeting the acceptance rule and the
    recommended one; ``fixed`` names the values of any further swept thresholds (one table per
    combination).
    """

    title: str
    row_axis: str
    row_values: tuple[float, ...]
    col_axis: str | None
    col_values: tuple[float, ...]
    cells: tuple[tuple[str, ...], ...]
    accepted: tuple[tuple[bool, ...], ...]
    recommended: tuple[int, int] | None
    fixed: dict[str, float]


def _fmt(x: float) -> str:
    return "nan" if not math.isfinite(x) else f"{x:.3f}"


def _pfa_for(grid: GridRoc, rate: str, fas_case: str | None) -> Interval:
    if fas_case is None:
        return grid.pfa(rate)
    try:
        return grid.false_alarm[fas_case].rate(rate)
    except KeyError:
        raise ConfigError(
            f"no FAS case {fas_case!r}; cases: {', '.join(grid.false_alarm)}"
        ) from None


def build_tables(study: Any, rate: str = "sample", fas_case: str | None = None) -> list[RocTable]:
    """Tables of one study: one per target magnitude and per value of the third+ thresholds.

    ``fas_case`` selects one FAS case's P_FA; default the maximum over the FAS.
    """
    if rate not in RATES:
        raise ConfigError(f"rate must be one of {RATES}, got {rate!r}")
    tables = []
    fas_label = fas_case or ("{" + ", ".join(c.label for c in study.fas) + "}")
    for grid in study.grids:
        pd, pfa = grid.pd(rate), _pfa_for(grid, rate, fas_case)
        ok = study.acceptance.mask(pd, pfa)
        rec = study_recommendation(study, grid, rate, fas_case)
        axes, values = grid.axes, grid.values
        extra = [range(len(v)) for v in values[2:]]
        for combo in itertools.product(*extra) if extra else [()]:
            fixed = {
                a: float(values[2 + i][j])
                for i, (a, j) in enumerate(zip(axes[2:], combo, strict=True))
            }
            n_rows = len(values[0])
            n_cols = len(values[1]) if len(axes) > 1 else 1
            cells, acc = [], []
            for i in range(n_rows):
                row, arow = [], []
                for j in range(n_cols):
                    idx = (i, j, *combo) if len(axes) > 1 else (i,)
                    row.append(f"{_fmt(pd.estimate[idx])}, {_fmt(pfa.estimate[idx])}")
                    arow.append(bool(ok[idx]))
                cells.append(tuple(row))
                acc.append(tuple(arow))
            marked = None
            if rec is not None and tuple(rec.index[2:]) == tuple(combo):
                marked = (rec.index[0], rec.index[1] if len(axes) > 1 else 0)
            extra_txt = "".join(f", {a} = {v:g}" for a, v in fixed.items())
            title = (
                f"{study.name}: (P_D, P_FA) for {grid.target} vs FAS {fas_label}{extra_txt} — "
                f"{RATE_NAMES[rate]}"
            )
            tables.append(
                RocTable(
                    title=title,
                    row_axis=axes[0],
                    row_values=tuple(float(v) for v in values[0]),
                    col_axis=axes[1] if len(axes) > 1 else None,
                    col_values=tuple(float(v) for v in values[1]) if len(axes) > 1 else (),
                    cells=tuple(cells),
                    accepted=tuple(acc),
                    recommended=marked,
                    fixed=fixed,
                )
            )
    return tables


def study_recommendation(
    study: Any, grid: GridRoc, rate: str, fas_case: str | None = None
) -> Recommendation | None:
    """The recommended point of one grid (against the FAS maximum or one FAS case)."""
    from ehafdi.analysis.roc import recommend

    return recommend(
        grid.axes, grid.values, grid.pd(rate), _pfa_for(grid, rate, fas_case), study.acceptance
    )


def rich_tables(tables: Sequence[RocTable], width: int | None = None) -> list[Any]:
    """rich ``Table`` renderables; acceptable cells on green, the recommended one marked ★.

    With ``width``, a grid wider than that is split into column blocks (each repeating the row
    thresholds) so no cell is cut.
    """
    from rich.table import Table

    out = []
    for t in tables:
        corner = f"{t.row_axis} \\ {t.col_axis}" if t.col_axis else t.row_axis
        heads = [f"{v:g}" if isinstance(v, float) else str(v) for v in t.col_values] or [
            "P_D, P_FA"
        ]
        n_cols = len(heads)
        blocks = [range(n_cols)]
        if width is not None:
            cell = max(len(c) for row in t.cells for c in row) + 2  # "★ " on the recommended
            cell = max(cell, *(len(h) for h in heads))
            first = max(len(corner), *(len(f"{v:g}") for v in t.row_values))
            per = max(1, (width - first - 4) // (cell + 3))
            blocks = [range(i, min(i + per, n_cols)) for i in range(0, n_cols, per)]
        for b, cols in enumerate(blocks):
            part = f" (columns {b + 1} of {len(blocks)})" if len(blocks) > 1 else ""
            tab = Table(title=t.title + part, title_justify="left", show_lines=False)
            tab.add_column(corner, justify="right", style="bold", no_wrap=True)
            for j in cols:
                tab.add_column(heads[j], justify="center", no_wrap=True)
            for i, rv in enumerate(t.row_values):
                row = []
                for j in cols:
                    cell_text = t.cells[i][j]
                    text = f"★ {cell_text}" if t.recommended == (i, j) else cell_text
                    if t.accepted[i][j]:
                        text = f"[bold black on green]{text}[/]"
                    row.append(text)
                tab.add_row(f"{rv:g}", *row)
            out.append(tab)
    return out


CEILING_MIN_PFA = 1e-3
"""Cells below this per-sample P_FA are not checked against the ceiling: over 400 runs × 4000
samples that is under ~1600 alarm samples from a handful of runs, where a t-interval over runs
is not reliable (and the Gaussian tail is not what the check is about)."""


def ceiling_excess(
    study: Any, grid: GridRoc, min_pfa: float = CEILING_MIN_PFA
) -> np.ndarray | None:
    """``P_D lower bound − ceiling(P_FA upper bound)`` per cell (per sample, NF), or ``None``.

    Positive values are cells where the simulation beats the white-Gaussian ceiling beyond the
    confidence intervals of both rates. Cells with NF P_FA below ``min_pfa`` are NaN (unchecked).
    """
    ceiling = study.ceilings.get(grid.target)
    if ceiling is None or "NF" not in grid.false_alarm:
        return None
    pd = grid.pd("sample")
    pfa = grid.false_alarm["NF"].rate("sample")
    excess = pd.lo - ceiling.pd(pfa.hi)
    return np.where(pfa.estimate >= min_pfa, excess, np.nan)


def _rec_text(rec: Recommendation | None, grid: GridRoc, rate: str) -> str:
    if rec is None:
        return "none"
    ci = f"P_D {rec.pd:.3f} [{rec.pd_lo:.3f}, {rec.pd_hi:.3f}], P_FA {rec.pfa:.3f} [{rec.pfa_lo:.3f}, {rec.pfa_hi:.3f}]"
    th = ", ".join(f"{a} = {v:g}" for a, v in rec.thresholds.items())
    text = f"{th}: {ci}"
    if rate == "run" and grid.detection.delays is not None:
        d = grid.detection.delays
        text += f", delay median {d.median[rec.index]:.3f} s, p90 {d.p90[rec.index]:.3f} s"
    return text


def summary_lines(study: Any) -> list[str]:
    """Plain-text lines: set-up, tunings, and per target the recommendation for both rates."""
    w = study.windows
    lines = [
        f"{study.name} ({study.path or 'inline'}) targets {', '.join(study.targets)}: {study.expression}",
        f"{study.runs} runs per case, the same runs under every case (common random numbers); "
        f"FAS: {', '.join(c.label for c in study.fas)}",
        f"per-sample window [{w['sample'][0]:g} s, {w['sample'][1]:g} s); per-run window "
        f"[{w['run'][0]:g} s, {w['run'][1]:g} s) from the onset (detection under the fault, "
        f"false alarm under each FAS case)",
        f"{study.level:.0%} intervals over runs: per-sample {study.grids[0].detection.sample.method}, "
        f"per-run {study.grids[0].detection.run.method}; acceptable: {study.acceptance.describe()}",
        "tunings (estimator defaults): "
        + "; ".join(f"{e['estimator']} {_compact(e.get('config', {}))}" for e in study.estimators),
    ]
    for grid in study.grids:
        for rate in RATES:
            rec = grid.recommend(rate, study.acceptance)
            if rec is not None:
                lines.append(f"{grid.target}, {rate}: recommended {_rec_text(rec, grid, rate)}")
            else:
                best = grid.best(rate, study.acceptance)
                lines.append(
                    f"{grid.target}, {rate}: no acceptable point; best with P_FA < "
                    f"{study.acceptance.pfa_max:g}: "
                    + (_rec_text(best, grid, rate) if best else "none")
                )
            front = grid.pareto(rate, study.acceptance)
            lines.append(
                f"{grid.target}, {rate}: Pareto front ({len(front)} "
                f"point{'s' if len(front) != 1 else ''}, ascending P_FA; each (thresholds..., "
                f"P_FA, P_D)): "
                + ", ".join(p.paper_label() for p in front[:12])
                + (" ..." if len(front) > 12 else "")
            )
        ceiling = study.ceilings.get(grid.target)
        if ceiling is not None:
            ex = ceiling_excess(study, grid)
            lines.append(
                f"{grid.target}: white-Gaussian ceiling of consec({ceiling.residual} > "
                f"{ceiling.threshold}, {ceiling.n}) at the measured shift {ceiling.shift:.4g} "
                f"(sd {float(np.std(ceiling.shifts)):.2g} over the window) and NF σ "
                f"{ceiling.sigma:.4g} ({ceiling.shift / ceiling.sigma:.2f} σ): P_D ≤ "
                f"{float(ceiling.pd(study.acceptance.pfa_max)):.3f} at P_FA = "
                f"{study.acceptance.pfa_max:g}; cells above it beyond their intervals: "
                f"{int((ex > 0).sum())} of {int(np.isfinite(ex).sum())} checked "
                f"(P_FA ≥ {CEILING_MIN_PFA:g})"
            )
    return lines


SUMMARY_WIDTH = 100
"""Columns the default ``ehafdi roc`` summary is laid out to fit."""


def _ci(lo: float, hi: float) -> str:
    return f"{_fmt(lo)}–{_fmt(hi)}"


def _extent(grid: GridRoc, mask: np.ndarray) -> str:
    """``"12 of 574: Tx3 0.05–0.07, Tp1 1.2–4.2"``: how many grid points are acceptable and
    the range of each threshold over them."""
    n, total = int(mask.sum()), int(mask.size)
    if n == 0:
        return f"0 of {total} grid points"
    idx = np.nonzero(mask)
    parts = []
    for a, vals, ix in zip(grid.axes, grid.values, idx, strict=True):
        v = np.asarray(vals)[ix]
        lo, hi = float(v.min()), float(v.max())
        parts.append(f"{a} {lo:g}" if lo == hi else f"{a} {lo:g}–{hi:g}")
    point = "grid point" if total == 1 else "grid points"
    return f"{n} of {total} {point}: " + ", ".join(parts)


def _wrap(text: str, width: int, indent: str = "  ") -> list[str]:
    import textwrap

    return textwrap.wrap(text, width, subsequent_indent=indent, break_on_hyphens=False) or [""]


def summary_renderables(study: Any, width: int = SUMMARY_WIDTH) -> list[Any]:
    """The default ``ehafdi roc`` output, leading with the answer and fitting ``width`` columns.

    1. One table: per target case and rate, the recommended thresholds (or, where no point is
       acceptable, the best with P_FA below the limit, marked), P_D and P_FA with their
       intervals and, per run, the detection delay (median / 90th percentile).
    2. The acceptable region per case and rate: how many grid points, the range of each
       threshold; the white-Gaussian ceiling where there is one.
    3. The set-up (runs, FAS, windows, intervals, tunings), wrapped to ``width``.

    Every cell wraps (``overflow="fold"``) rather than being cut; the full grids are
    :func:`build_tables` (``--tables``), :func:`write_csv` and :func:`study_json`.
    """
    from rich import box
    from rich.table import Table
    from rich.text import Text

    acc = study.acceptance
    lvl = f"{study.level:.0%}"
    tab = Table(
        title=f"{study.name}: recommended thresholds (acceptable: {acc.describe()})",
        title_justify="left",
        box=box.SIMPLE_HEAD,
        pad_edge=False,
    )
    tab.add_column("case", overflow="fold")
    tab.add_column("rate", overflow="fold")
    tab.add_column("thresholds", overflow="fold")
    tab.add_column(f"P_D ({lvl} CI)", overflow="fold", justify="right")
    tab.add_column(f"P_FA ({lvl} CI)", overflow="fold", justify="right")
    tab.add_column("delay s", overflow="fold", justify="right")
    region = Table(
        title="acceptable region",
        title_justify="left",
        box=box.SIMPLE_HEAD,
        pad_edge=False,
    )
    region.add_column("case", overflow="fold")
    region.add_column("rate", overflow="fold")
    region.add_column("grid points meeting the rule: threshold ranges", overflow="fold")
    notes = False
    for grid in study.grids:
        for k, rate in enumerate(RATES):
            rec = grid.recommend(rate, acc)
            case = grid.target if k == 0 else ""
            pd, pfa = grid.pd(rate), grid.pfa(rate)
            region.add_row(case, f"per {rate}", _extent(grid, acc.mask(pd, pfa)))
            point, mark = rec, ""
            if rec is None:
                point, mark = grid.best(rate, acc), "†"
                notes = True
            if point is None:
                tab.add_row(case, rate + mark, f"none with P_FA < {acc.pfa_max:g}", "", "", "")
                continue
            th = ", ".join(f"{a}={v:g}" for a, v in point.thresholds.items())
            delay = ""
            if rate == "run" and grid.detection.delays is not None:
                d = grid.detection.delays
                delay = f"{d.median[point.index]:.2f}/{d.p90[point.index]:.2f}"
            tab.add_row(
                case,
                rate + mark,
                th,
                f"{_fmt(point.pd)} ({_ci(point.pd_lo, point.pd_hi)})",
                f"{_fmt(point.pfa)} ({_ci(point.pfa_lo, point.pfa_hi)})",
                delay,
            )
    out: list[Any] = [tab]
    if not notes:
        out += [
            Text(line)
            for line in _wrap(
                "delay s: detection delay from the onset, median/90th percentile over detected "
                "runs",
                width,
            )
        ]
    if notes:
        out += [
            Text(line)
            for line in _wrap(
                f"† no grid point meets the rule at this rate; shown: the largest P_D with "
                f"P_FA < {acc.pfa_max:g}. delay s: detection delay from the onset, median/90th "
                f"percentile over detected runs",
                width,
            )
        ]
    out.append(region)
    for grid in study.grids:
        ceiling = study.ceilings.get(grid.target)
        if ceiling is None:
            continue
        ex = ceiling_excess(study, grid)
        text = (
            f"ceiling {grid.target} (per sample, white Gaussian noise): consec("
            f"{ceiling.residual} > {ceiling.threshold}, {ceiling.n}) at the measured shift "
            f"{ceiling.shift:.4g} = {ceiling.shift / ceiling.sigma:.2f} σ allows P_D ≤ "
            f"{float(ceiling.pd(acc.pfa_max)):.3f} at P_FA = {acc.pfa_max:g}; grid points above "
            f"it beyond their intervals: {int((ex > 0).sum())} of {int(np.isfinite(ex).sum())} "
            f"checked (P_FA ≥ {CEILING_MIN_PFA:g})"
        )
        out += [Text(line) for line in _wrap(text, width)]
    w = study.windows
    setup = (
        f"set-up: {study.path or 'inline'}, {study.expression}; {study.runs} "
        f"run{'s' if study.runs != 1 else ''} per case (the same runs under every case); FAS "
        f"{', '.join(c.label for c in study.fas)}; per-sample window [{w['sample'][0]:g} s, "
        f"{w['sample'][1]:g} s), per-run window [{w['run'][0]:g} s, {w['run'][1]:g} s) from "
        f"the onset; intervals: per-sample {study.grids[0].detection.sample.method}, per-run "
        f"{study.grids[0].detection.run.method}; tunings: "
        + "; ".join(f"{e['estimator']} {_compact(e.get('config', {}))}" for e in study.estimators)
    )
    out += [Text(line) for line in _wrap(setup, width)]
    out += [
        Text(line)
        for line in _wrap(
            "full grids: --tables (P_D and P_FA at every grid point), --csv FILE, --json", width
        )
    ]
    return out


def _compact(cfg: dict[str, Any]) -> str:
    return "{" + ", ".join(f"{k}={v}" for k, v in cfg.items()) + "}"


def _iv(iv: Interval) -> dict[str, Any]:
    return {
        "estimate": _arr(iv.estimate),
        "lo": _arr(iv.lo),
        "hi": _arr(iv.hi),
        "n": iv.n,
        "method": iv.method,
    }


def _arr(a: np.ndarray) -> Any:
    a = np.asarray(a, float)
    return np.where(np.isfinite(a), a, np.nan).tolist() if a.ndim else float(a)


def _nan_to_none(obj: Any) -> Any:
    if isinstance(obj, float):
        return None if not math.isfinite(obj) else obj
    if isinstance(obj, dict):
        return {k: _nan_to_none(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_nan_to_none(v) for v in obj]
    return obj


def study_json(study: Any) -> dict[str, Any]:
    """Everything the study holds, JSON-ready (NaN → null). Grid arrays are nested lists
    indexed like ``values`` (first axis outermost)."""
    g0 = study.grids[0]
    out: dict[str, Any] = {
        "hypothesis": {
            "name": study.name,
            "path": study.path,
            "targets": list(study.targets),
            "expression": study.expression,
        },
        "runs": study.runs,
        "fas": [c.label for c in study.fas],
        "onset": study.onset,
        "windows": {k: list(v) for k, v in study.windows.items()},
        "level": study.level,
        "acceptance": {
            "pd_min": study.acceptance.pd_min,
            "pfa_max": study.acceptance.pfa_max,
            "on": study.acceptance.on,
        },
        "estimators": list(study.estimators),
        "axes": list(g0.axes),
        "values": [list(map(float, v)) for v in g0.values],
        "timings": dict(study.timings),
        "targets": [],
    }
    for grid in study.grids:
        entry: dict[str, Any] = {"case": grid.target, "rates": {}}
        for rate in RATES:
            pd, pfa = grid.pd(rate), grid.pfa(rate)
            rec = grid.recommend(rate, study.acceptance)
            best = grid.best(rate, study.acceptance)
            r: dict[str, Any] = {
                "name": RATE_NAMES[rate],
                "pd": _iv(pd),
                "pfa_max": _iv(pfa),
                "pfa": {lab: _iv(c.rate(rate)) for lab, c in grid.false_alarm.items()},
                "acceptable": study.acceptance.mask(pd, pfa).tolist(),
                "recommendation": rec.as_dict() if rec else None,
                "best": best.as_dict() if best else None,
                "pareto": [p.as_dict() for p in grid.pareto(rate, study.acceptance)],
                "monotone": {
                    "pd": dict(zip(grid.axes, monotonicity(pd.estimate), strict=True)),
                    "pfa_max": dict(zip(grid.axes, monotonicity(pfa.estimate), strict=True)),
                },
            }
            if rate == "run" and grid.detection.delays is not None:
                d = grid.detection.delays
                r["delay_median"] = _arr(d.median)
                r["delay_p90"] = _arr(d.p90)
                r["n_detected"] = np.asarray(d.n_detected).tolist()
            entry["rates"][rate] = r
        ceiling = study.ceilings.get(grid.target)
        if ceiling is not None:
            ex = ceiling_excess(study, grid)
            entry["ceiling"] = {
                **ceiling.as_dict(),
                "pd_at_pfa_max": float(ceiling.pd(study.acceptance.pfa_max)),
                "cells_checked": int(np.isfinite(ex).sum()),
                "cells_above": int((ex > 0).sum()),
                "max_excess": float(np.nanmax(ex)) if np.isfinite(ex).any() else None,
            }
        out["targets"].append(entry)
    return _nan_to_none(out)


def write_csv(study: Any, path: str | Path, what: str = "path") -> None:
    """One row per (target, rate, grid point): thresholds, P_D and P_FA with bounds, per FAS case."""
    g0 = study.grids[0]
    fas_labels = list(g0.false_alarm)
    head = ["hypothesis", "target", "rate", *g0.axes, "pd", "pd_lo", "pd_hi"]
    head += ["pfa_max", "pfa_max_lo", "pfa_max_hi"]
    for lab in fas_labels:
        head += [f"pfa[{lab}]", f"pfa[{lab}]_lo", f"pfa[{lab}]_hi"]
    head += ["acceptable", "delay_median_s", "delay_p90_s"]
    try:
        fh = open(path, "w", newline="")
    except OSError as exc:
        raise ConfigError(f"{what} {path}: cannot write ({exc.strerror})", param=what) from None
    with fh:
        w = csv.writer(fh)
        w.writerow(head)
        for grid in study.grids:
            for rate in RATES:
                pd, pfa = grid.pd(rate), grid.pfa(rate)
                ok = study.acceptance.mask(pd, pfa)
                for idx in itertools.product(*(range(len(v)) for v in grid.values)):
                    row: list[Any] = [study.name, grid.target, rate]
                    row += [f"{v[i]:g}" for v, i in zip(grid.values, idx, strict=True)]
                    for iv in (pd, pfa, *(grid.false_alarm[lab].rate(rate) for lab in fas_labels)):
                        row += [f"{iv.estimate[idx]:.6f}", f"{iv.lo[idx]:.6f}", f"{iv.hi[idx]:.6f}"]
                    row.append(int(ok[idx]))
                    d = grid.detection.delays
                    if rate == "run" and d is not None and np.isfinite(d.median[idx]):
                        row += [f"{d.median[idx]:.6f}", f"{d.p90[idx]:.6f}"]
                    else:
                        row += ["", ""]
                    w.writerow(row)


def _figure(n_panels: int):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = min(n_panels, 3)
    rows = math.ceil(n_panels / cols)
    fig, axs = plt.subplots(rows, cols, figsize=(6.0 * cols, 5.0 * rows), squeeze=False)
    return plt, fig, axs.ravel()


def _save(plt: Any, fig: Any, path: str | Path, what: str = "path") -> None:
    try:
        fig.savefig(path, dpi=110, bbox_inches="tight")
    except OSError as exc:
        raise ConfigError(f"{what} {path}: cannot write ({exc.strerror})", param=what) from None
    finally:
        plt.close(fig)


def _label_spread(
    ax: Any,
    xs: np.ndarray,
    ys: np.ndarray,
    texts: list[str],
    color: Any,
    taken: list[tuple[float, float]],
    span: tuple[float, float],
) -> None:
    """Annotate points, skipping any closer than 4 % of the axes to a label already placed (so
    labels of coinciding points do not pile up, e.g. at the origin)."""
    for x, y, t in zip(xs, ys, texts, strict=True):
        if not (np.isfinite(x) and np.isfinite(y)):
            continue
        u, v = x / span[0], y / span[1]
        if any((u - a) ** 2 + (v - b) ** 2 < 0.04**2 for a, b in taken):
            continue
        taken.append((u, v))
        ax.annotate(t, (x, y), fontsize=6, color=color, xytext=(3, 2), textcoords="offset points")


def plot_roc(study: Any, path: str | Path, rate: str = "sample", what: str = "path") -> None:
    """Joint ROC plots (Figures 7–9, 12, 13): per target magnitude, the whole ROC and a zoom.

    P_FA (maximum over the FAS) on x, P_D on y, one line per value of the second threshold in
    a sequential colour map (a colour bar names the values, no repeating colour cycle), points
    labelled with the first threshold's value where labels do not overlap, the acceptance box,
    the recommended point annotated ``thresholds: P_FA, P_D``, and per sample the analytical
    ceiling if any. The right panel zooms on P_FA ≤ 2.5 × the acceptance limit and draws the
    Pareto front with its confidence intervals (both rates' bars). Further thresholds are held
    at the recommended (or first) value, named in the title.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import colormaps
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize
    from matplotlib.patches import Rectangle

    acc = study.acceptance
    n = len(study.grids)
    fig, axs = plt.subplots(
        n, 2, figsize=(13.0, 5.2 * n), squeeze=False, gridspec_kw={"width_ratios": [1.15, 1]}
    )
    cmap = colormaps["viridis"]
    for row, grid in enumerate(study.grids):
        ax, zoom = axs[row]
        pd, pfa = grid.pd(rate), grid.pfa(rate)
        rec = grid.recommend(rate, acc)
        mark = rec or grid.best(rate, acc)
        rest = tuple(mark.index[2:]) if mark is not None else (0,) * max(len(grid.axes) - 2, 0)
        two = len(grid.axes) > 1
        ncol = len(grid.values[1]) if two else 1
        norm = Normalize(0, max(ncol - 1, 1))
        xmax = min(1.0, 2.5 * acc.pfa_max)
        for a in (ax, zoom):
            taken: list[tuple[float, float]] = []
            span = (1.0, 1.0) if a is ax else (xmax, 1.0)
            for j in range(ncol):
                sel = (slice(None), j, *rest) if two else (slice(None),)
                x, y = pfa.estimate[sel], pd.estimate[sel]
                color = cmap(norm(j)) if ncol > 1 else "C0"
                a.plot(x, y, marker=".", ms=3, lw=1, color=color)
                if a is zoom or j in (0, ncol - 1):  # labels on the outer curves, all in the zoom
                    labels = [f"{v:g}" for v in grid.values[0]]
                    _label_spread(a, x, y, labels, color, taken, span)
            a.add_patch(
                Rectangle(
                    (0, acc.pd_min), acc.pfa_max, 1 - acc.pd_min,
                    facecolor=(0.0, 0.6, 0.0, 0.12), edgecolor="green", lw=1.5,
                    label=f"acceptable ({acc.describe()})",
                )
            )  # fmt: skip
            ceiling = study.ceilings.get(grid.target)
            if rate == "sample" and ceiling is not None:
                xs = np.linspace(1e-4, 1.0, 400)
                a.plot(
                    xs, ceiling.pd(xs), "k--", lw=1,
                    label=f"white-Gaussian ceiling of consec({ceiling.residual} > T, "
                    f"{ceiling.n}), shift {ceiling.shift / ceiling.sigma:.2f} σ",
                )  # fmt: skip
            if mark is not None:
                a.plot([mark.pfa], [mark.pd], marker="*", ms=14, color="red", ls="none", zorder=5)
        front = grid.pareto(rate, acc)
        fx = np.array([p.pfa for p in front])
        fy = np.array([p.pd for p in front])
        inside = fx <= xmax
        if inside.any():
            lo_x = fx[inside] - np.array([p.pfa_lo for p in front])[inside]
            hi_x = np.array([p.pfa_hi for p in front])[inside] - fx[inside]
            lo_y = fy[inside] - np.array([p.pd_lo for p in front])[inside]
            hi_y = np.array([p.pd_hi for p in front])[inside] - fy[inside]
            # the maximum over FAS cases is not inside each case's interval: bars start at 0
            bars = [np.clip(np.nan_to_num(b), 0.0, None) for b in (lo_x, hi_x, lo_y, hi_y)]
            zoom.errorbar(
                fx[inside], fy[inside], xerr=bars[:2], yerr=bars[2:], fmt="o", ms=3,
                color="crimson", ecolor="crimson", elinewidth=0.7, capsize=2, zorder=4,
                label=f"Pareto front, {study.level:.0%} intervals",
            )  # fmt: skip
        if mark is not None:
            word = "recommended" if rec is not None else f"best with P_FA < {acc.pfa_max:g}"
            th = ", ".join(f"{k} = {v:g}" for k, v in mark.thresholds.items())
            zoom.annotate(
                f"{word}: {th}\nP_FA {mark.pfa:.3f}, P_D {mark.pd:.3f}",
                (mark.pfa, mark.pd), fontsize=8, xytext=(25, 30), textcoords="offset points",
                arrowprops={"arrowstyle": "->", "color": "red"},
            )  # fmt: skip
        extra = "".join(
            f", {a} = {grid.values[2 + k][i]:g}"
            for k, (a, i) in enumerate(zip(grid.axes[2:], rest, strict=True))
        )
        ax.set_title(
            f"{study.name}: {grid.target} vs FAS {{{', '.join(grid.false_alarm)}}}{extra}\n"
            f"{RATE_NAMES[rate]}; labels: {grid.axes[0]}",
            fontsize=9,
        )
        zoom.set_title(f"zoom: P_FA ≤ {xmax:g}, with the Pareto front's intervals", fontsize=9)
        lows = [acc.pd_min] + [float(v) for v in fy[inside]]
        zoom.set_xlim(-0.01 * xmax, xmax)
        zoom.set_ylim(max(0.0, min(lows) - 0.05), 1.01)
        ax.set_xlim(-0.02, 1.02)
        ax.set_ylim(-0.02, 1.02)
        for a in (ax, zoom):
            a.set_xlabel("P_FA (max over FAS)")
            a.set_ylabel("P_D")
            a.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower right")
        zoom.legend(fontsize=7, loc="lower right")
        if two and ncol > 1:
            sm = ScalarMappable(norm=norm, cmap=cmap)
            cb = fig.colorbar(sm, ax=ax, pad=0.01)
            ticks = np.unique(np.linspace(0, ncol - 1, min(ncol, 8)).round().astype(int))
            cb.set_ticks(ticks, labels=[f"{grid.values[1][t]:g}" for t in ticks])
            cb.set_label(f"{grid.axes[1]} (one curve per value)")
    fig.tight_layout()
    _save(plt, fig, path, what)


def residual_roc_json(roc: Any) -> dict[str, Any]:
    """The single-residual ROC, JSON-ready."""
    return _nan_to_none(
        {
            "residual": roc.residual,
            "threshold": roc.threshold,
            "thresholds": roc.thresholds.tolist(),
            "runs": roc.runs,
            "windows": {k: list(v) for k, v in roc.windows.items()},
            "estimator": roc.estimator,
            "pfa": {rate: _iv(roc.pfa[rate]) for rate in RATES},
            "curves": {
                lab: {rate: _iv(c[rate]) for rate in RATES} for lab, c in roc.curves.items()
            },
            "auc": dict(roc.auc),
            "timings": dict(roc.timings),
        }
    )


def write_residual_csv(roc: Any, path: str | Path, what: str = "path") -> None:
    """One row per (magnitude, threshold): P_FA and P_D per sample and per run."""
    try:
        fh = open(path, "w", newline="")
    except OSError as exc:
        raise ConfigError(f"{what} {path}: cannot write ({exc.strerror})", param=what) from None
    with fh:
        w = csv.writer(fh)
        w.writerow(
            ["residual", "target", roc.threshold, "pfa_sample", "pd_sample", "pfa_run", "pd_run"]
        )
        for lab, c in roc.curves.items():
            for i, t in enumerate(roc.thresholds):
                w.writerow(
                    [
                        roc.residual,
                        lab,
                        f"{t:.6g}",
                        f"{roc.pfa['sample'].estimate[i]:.6f}",
                        f"{c['sample'].estimate[i]:.6f}",
                        f"{roc.pfa['run'].estimate[i]:.6f}",
                        f"{c['run'].estimate[i]:.6f}",
                    ]
                )


def plot_residual_roc(roc: Any, path: str | Path, rate: str = "sample", what: str = "path") -> None:
    """Single-residual ROC (Figures 5, 6): a curve per magnitude, thresholds along the lines."""
    plt, fig, axs = _figure(1)
    ax = axs[0]
    pfa = roc.pfa[rate].estimate
    n = len(roc.thresholds)
    picks = np.unique(np.linspace(0, n - 1, 9).round().astype(int))
    taken: list[tuple[float, float]] = []
    for lab, c in roc.curves.items():
        y = c[rate].estimate
        extra = f", AUC {roc.auc[lab]:.3f}" if rate == "sample" else ""
        (line,) = ax.plot(pfa, y, lw=1.2, label=f"{lab}{extra}")
        texts = [f"{roc.thresholds[i]:.3g}" for i in picks]
        _label_spread(ax, pfa[picks], y[picks], texts, line.get_color(), taken, (1.0, 1.0))
    from matplotlib.patches import Rectangle

    from ehafdi.analysis.roc import Acceptance

    acc = Acceptance()  # the paper's rule (P_D > 0.9, P_FA < 0.1), as for the joint ROCs
    ax.add_patch(
        Rectangle(
            (0, acc.pd_min), acc.pfa_max, 1 - acc.pd_min,
            facecolor=(0.0, 0.6, 0.0, 0.12), edgecolor="green", lw=1.5,
            label=f"acceptable ({acc.describe()})",
        )
    )  # fmt: skip
    ax.plot([0, 1], [0, 1], color="grey", lw=0.8, ls=":", label="chance (P_D = P_FA)")
    ax.set_title(
        f"ROC of {roc.residual} > {roc.threshold} vs NF — {RATE_NAMES[rate]}; labels: "
        f"{roc.threshold}",
        fontsize=9,
    )
    ax.set_xlabel("P_FA (NF)")
    ax.set_ylabel("P_D")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    _save(plt, fig, path, what)
