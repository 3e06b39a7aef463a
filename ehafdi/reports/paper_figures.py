"""The paper report's figures: light matplotlib drawings (no pyplot), sized for a page.

The single commands' plots (:mod:`ehafdi.reports.roc`, :mod:`ehafdi.reports.residuals`) draw
every grid line and every sample; a report with fifteen figures in PNG and SVG cannot afford
that. These draw the same data with fewer artists: the residual grids every ``k``-th sample
(said in the caption), the joint ROCs one line per chosen value of the second threshold.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = [
    "MAX_POINTS",
    "confusion_figure",
    "decimation",
    "joint_roc_figure",
    "residual_grid_figure",
    "residual_roc_figure",
    "small_faults_figure",
]

MAX_POINTS = 1500
"""Samples drawn per residual line (every k-th sample, k = ceil(n / MAX_POINTS))."""


def _fig(w: float, h: float) -> Any:
    from matplotlib.figure import Figure

    return Figure(figsize=(w, h), dpi=90)


def decimation(n_samples: int) -> int:
    """``k``: every k-th of ``n_samples`` samples is drawn (at most :data:`MAX_POINTS`)."""
    return max(1, -(-n_samples // MAX_POINTS))


def residual_grid_figure(study: Any, title: str) -> tuple[Any, int]:
    """Figures 3, 4, 10, 11: every residual against time, one row per estimator.

    ``study`` is a one-run :class:`~ehafdi.study.residuals.ResidualStudy`. Returns the figure
    and the decimation ``k`` (every k-th sample drawn).
    """
    rows: list[list[str]] = []
    for est in study.estimators:
        mine = [s.name for s in study.stats if s.estimator == est]
        if mine:
            rows.append(mine)
    ncols = max(len(r) for r in rows)
    n = study.fault.n_samples
    k = decimation(n)
    t = study.fault.time[::k]
    fig = _fig(2.6 * ncols, 1.7 * len(rows) + 0.5)
    axes = fig.subplots(len(rows), ncols, squeeze=False, sharex=True)
    ft = study.scenario.faults
    for i, row in enumerate(rows):
        for j in range(ncols):
            ax = axes[i][j]
            if j >= len(row):
                ax.set_axis_off()
                continue
            name = row[j]
            ax.plot(t, study.nominal[name][0, ::k], color="0.6", lw=0.5)
            ax.plot(t, study.fault[name][0, ::k], color="C3", lw=0.5)
            ax.axvspan(ft.onset, ft.full, color="C1", alpha=0.15, lw=0)
            ax.axvline(study.window[0], color="k", ls="--", lw=0.5)
            ax.set_title(name, fontsize=8, pad=2)
            ax.tick_params(labelsize=6, pad=1)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]", fontsize=7)
    fig.suptitle(title, fontsize=9)
    fig.subplots_adjust(left=0.06, right=0.99, bottom=0.1, top=0.86, wspace=0.35, hspace=0.45)
    return fig, k


def _pick(values: np.ndarray, wanted: Sequence[float] | None, most: int) -> list[int]:
    if wanted:
        idx = [int(np.argmin(np.abs(values - w))) for w in wanted]
        return sorted(set(idx))
    if len(values) <= most:
        return list(range(len(values)))
    return sorted(set(np.linspace(0, len(values) - 1, most).round().astype(int).tolist()))


def joint_roc_figure(
    study: Any, rate: str, *, columns: Sequence[float] | None = None, most: int = 6
) -> Any:
    """Figures 7-9, 12, 13: P_FA (max over the FAS) against P_D, one panel per target.

    One line per chosen value of the second threshold (``columns``, else ``most`` values
    spread over its sweep), points labelled with the first threshold every few points, the
    acceptance box, the recommended (or best) point starred and annotated in the paper's
    format, and per sample the analytical ceiling where there is one.
    """
    grids = study.grids
    fig = _fig(4.6 * len(grids), 3.9)
    axs = fig.subplots(1, len(grids), squeeze=False)[0]
    acc = study.acceptance
    for ax, grid in zip(axs, grids, strict=True):
        pd, pfa = grid.pd(rate), grid.pfa(rate)
        rec = grid.recommend(rate, acc)
        mark = rec or grid.best(rate, acc)
        rest = tuple(mark.index[2:]) if mark is not None else (0,) * max(len(grid.axes) - 2, 0)
        if len(grid.axes) > 1:
            cols = _pick(grid.values[1], columns, most)
            if mark is not None and mark.index[1] not in cols:
                cols = sorted([*cols, mark.index[1]])
        else:
            cols = [None]
        step = max(1, len(grid.values[0]) // 6)
        for j in cols:
            sel = (slice(None), j, *rest) if j is not None else (slice(None),)
            x, y = pfa.estimate[sel], pd.estimate[sel]
            lab = f"{grid.axes[1]} = {grid.values[1][j]:g}" if j is not None else grid.axes[0]
            (line,) = ax.plot(x, y, marker=".", ms=3, lw=0.9, label=lab)
            for i in range(0, len(x), step):
                ax.annotate(
                    f"{grid.values[0][i]:g}",
                    (x[i], y[i]),
                    fontsize=5,
                    color=line.get_color(),
                    xytext=(2, 2),
                    textcoords="offset points",
                )
        ax.fill_between(
            [0, acc.pfa_max], acc.pd_min, 1, color="green", alpha=0.12, lw=0, label="acceptable"
        )
        ceiling = study.ceilings.get(grid.target)
        if rate == "sample" and ceiling is not None:
            xs = np.linspace(1e-4, 1.0, 200)
            ax.plot(xs, ceiling.pd(xs), "k--", lw=0.8, label="white-Gaussian ceiling")
        if mark is not None:
            ax.plot([mark.pfa], [mark.pd], marker="*", ms=11, color="red", ls="none")
            word = "recommended" if rec is not None else f"best, P_FA < {acc.pfa_max:g}"
            ax.annotate(
                f"{word}\n{mark.paper_label()}",
                (mark.pfa, mark.pd),
                fontsize=7,
                xytext=(18, -28),
                textcoords="offset points",
                arrowprops={"arrowstyle": "->", "color": "red", "lw": 0.8},
            )
        extra = "".join(
            f", {a} = {grid.values[2 + k][i]:g}"
            for k, (a, i) in enumerate(zip(grid.axes[2:], rest, strict=True))
        )
        ax.set_title(
            f"{study.name}: {grid.target} vs {{{', '.join(grid.false_alarm)}}}{extra}, per {rate}",
            fontsize=8,
        )
        ax.set_xlabel("P_FA", fontsize=7)
        ax.set_ylabel("P_D", fontsize=7)
        ax.set_xlim(-0.02, 1.02)
        ax.set_ylim(-0.02, 1.02)
        ax.tick_params(labelsize=6)
        ax.grid(alpha=0.3, lw=0.5)
        ax.legend(fontsize=5.5, loc="lower right")
    left = 0.12 if len(grids) == 1 else 0.07  # room for the P_D label of a lone panel
    fig.subplots_adjust(left=left, right=0.98, bottom=0.13, top=0.9, wspace=0.25)
    return fig


def residual_roc_figure(roc: Any, title: str) -> Any:
    """Figures 5 and 6: the per-sample ROC of one residual, a curve per magnitude."""
    fig = _fig(4.6, 3.9)
    ax = fig.subplots()
    pfa = roc.pfa["sample"].estimate
    n = len(roc.thresholds)
    picks = np.unique(np.linspace(0, n - 1, 7).round().astype(int))
    for lab, c in roc.curves.items():
        y = c["sample"].estimate
        (line,) = ax.plot(pfa, y, lw=1.0, label=f"{lab}, AUC {roc.auc[lab]:.3f}")
        for i in picks:
            ax.annotate(
                f"{roc.thresholds[i]:.3g}",
                (pfa[i], y[i]),
                fontsize=5,
                color=line.get_color(),
                xytext=(2, -7),
                textcoords="offset points",
            )
    ax.plot([0, 1], [0, 1], color="grey", lw=0.7, ls=":")
    ax.set_title(title, fontsize=8)
    ax.set_xlabel("P_FA (NF)", fontsize=7)
    ax.set_ylabel("P_D", fontsize=7)
    ax.tick_params(labelsize=6)
    ax.grid(alpha=0.3, lw=0.5)
    ax.legend(fontsize=6, loc="lower right")
    fig.subplots_adjust(left=0.12, right=0.97, bottom=0.13, top=0.9)
    return fig


def confusion_figure(evaluation: Any) -> Any:
    """The assembled system's run confusion matrix: modes (rows) × decisions (columns), the
    share of runs in each cell written in it."""
    m = evaluation.run_matrix()
    rows = [md.label for md in evaluation.modes]
    cols = list(evaluation.columns)
    fig = _fig(0.9 * len(cols) + 1.6, 0.42 * len(rows) + 1.1)
    ax = fig.subplots()
    ax.imshow(m, vmin=0.0, vmax=1.0, cmap="Blues", aspect="auto")
    for i in range(m.shape[0]):
        for j in range(m.shape[1]):
            v = m[i, j]
            ax.text(
                j,
                i,
                f"{v:.2f}",
                ha="center",
                va="center",
                fontsize=7,
                color="white" if v > 0.6 else "black",
            )
    ax.set_xticks(range(len(cols)), cols, fontsize=7)
    ax.set_yticks(range(len(rows)), rows, fontsize=7)
    ax.set_xlabel("decision (share of runs)", fontsize=7)
    ax.set_ylabel("true mode", fontsize=7)
    ax.set_title(f"{evaluation.system}: run confusion matrix, held-out", fontsize=8)
    fig.subplots_adjust(left=0.22, right=0.98, bottom=0.16, top=0.88)
    return fig


def small_faults_figure(matched: Any, labels: Sequence[str]) -> Any:
    """Per-run P_D (Wilson bars) and median delay against the F1 magnitude, one line per
    detector at its matched point (``matched``: name → MatchedPoint)."""
    fig = _fig(8.4, 3.4)
    ax_pd, ax_d = fig.subplots(1, 2)
    mags = np.array([float(lab.split("=")[1]) for lab in labels])
    for k, (name, mp) in enumerate(matched.items()):
        if not mp.thresholds:
            continue
        th = ", ".join(f"{a} = {v:g}" for a, v in mp.thresholds.items())
        est = np.array([mp.pd[lab][0] for lab in labels])
        lo = np.array([mp.pd[lab][1] for lab in labels])
        hi = np.array([mp.pd[lab][2] for lab in labels])
        x = mags + (k - 1) * 0.0015  # a small offset so the bars do not overlap
        ax_pd.errorbar(
            x, est, yerr=[est - lo, hi - est], marker="o", ms=3, lw=1, capsize=2,
            label=f"{name} ({th}; P_FA {mp.pfa:.3f})",
        )  # fmt: skip
        med = np.array([mp.delay[lab][0] for lab in labels])
        ax_d.plot(mags, med, marker="o", ms=3, lw=1, label=name)
    ax_pd.axhline(0.9, color="green", lw=0.7, ls="--")
    ax_pd.set_xlabel("F1 magnitude [V]", fontsize=7)
    ax_pd.set_ylabel("P_D per run", fontsize=7)
    ax_pd.set_ylim(-0.02, 1.05)
    ax_pd.legend(fontsize=5.5, loc="lower right")
    ax_d.set_xlabel("F1 magnitude [V]", fontsize=7)
    ax_d.set_ylabel("median delay from onset [s]", fontsize=7)
    ax_d.set_ylim(bottom=0)
    ax_d.legend(fontsize=6)
    for ax in (ax_pd, ax_d):
        ax.tick_params(labelsize=6)
        ax.grid(alpha=0.3, lw=0.5)
    fig.subplots_adjust(left=0.07, right=0.98, bottom=0.14, top=0.95, wspace=0.22)
    return fig
