"""Reports of ``ehafdi evaluate`` and ``ehafdi design``: a compact summary, JSON, CSV, plots.

The summary fits a 100-column terminal (the figures' estimates and lower bounds; every interval is
in ``--json`` / ``--csv``). rich is imported only inside the functions that render; plots use
matplotlib's Agg backend.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from ehafdi.errors import ConfigError
from ehafdi.system import Evaluation, ModeResult

__all__ = [
    "design_lines",
    "design_tables",
    "evaluate_lines",
    "evaluate_tables",
    "plot_design",
    "plot_evaluation",
    "write_evaluation_csv",
]

WIDTH = 100


def _pct(x: float) -> str:
    return "—" if x is None or not math.isfinite(x) else f"{100 * x:.1f}"


def _rate(x: float | None) -> str:
    return "—" if x is None or not math.isfinite(x) else f"{x:.3f}"


def _secs(x: float | None) -> str:
    if x is None or not math.isfinite(x):
        return "—"
    return f"{x * 1000:.0f}" if x < 10 else f"{x:.0f}s"


def _mag(m: float | None) -> str:
    return "none" if m is None else f"{m:+g}"


def _runs(ev: Evaluation) -> str:
    a, n = ev.runs
    kind = "in-sample (design) runs" if ev.in_sample else "held-out runs"
    return f"{kind} {a}–{a + n - 1} ({n} per mode)"


# --- evaluate -----------------------------------------------------------------------------------


def evaluate_lines(study: Any) -> list[str]:
    """The answer first: which runs, the system's false-alarm rate, warnings."""
    ev = study.held_out
    lines = []
    design = ev.design.describe() if ev.design is not None else "not stated"
    lines.append(
        f"system {ev.system}: {_runs(ev)}; design runs {design}; persistence {ev.persistence}"
    )
    if ev.in_sample:
        lines.append(
            "warning: these runs overlap the design runs (allowed by --allow-overlap): every "
            "figure is in-sample and optimistic"
        )
    nf = ev.nf
    if nf is not None:
        w0, w1 = ev.windows["window"]
        fah = ev.false_alarms_per_hour
        lines.append(
            f"NF: false alarm in {_pct(float(nf.detected.estimate))} % of runs "
            f"[{_pct(float(nf.detected.lo))}, {_pct(float(nf.detected.hi))}] over "
            f"[{w0:g} s, {w1:g} s) = {fah['estimate']:.1f} per hour "
            f"[{fah['lo']:.1f}, {fah['hi']:.1f}]"
        )
    if study.scenario_matches is False:
        lines.append(
            "warning: the session's scenario is not the one the system was designed on "
            f"(fingerprint {study.scenario_fingerprint[:12]} vs {study.system.scenario[:12]})"
        )
    elif study.scenario_matches is None:
        lines.append("note: the system states no scenario fingerprint")
    return lines


def _min_table(ev: Evaluation) -> Any:
    from rich.table import Table

    tab = Table(box=None, padding=(0, 1), pad_edge=False)
    for h in ("fault", "detectable", "interp.", "isolable", "interp."):
        tab.add_column(h, justify="right")
    for f, d in ev.min_detectable.items():
        i = ev.min_isolable[f]
        tab.add_row(
            f,
            _mag(d.magnitude),
            "" if d.interpolated is None else f"{d.interpolated:+.3g}",
            _mag(i.magnitude),
            "" if i.interpolated is None else f"{i.interpolated:+.3g}",
        )
    return tab


def _mode_table(ev: Evaluation) -> Any:
    from rich.table import Table

    tab = Table(box=None, padding=(0, 1), pad_edge=False)
    heads = (
        "mode",
        "P_D",
        "lo",
        "iso",
        "lo",
        "wrong",
        "t_d",
        "p90",
        "t_it",
        "share",
        "r_td",
        "r_ti",
        "r_fi",
    )
    for h in heads:
        tab.add_column(h, justify="right", no_wrap=True)
    for m in ev.modes:
        if m.is_nominal:
            continue
        tab.add_row(
            m.label,
            _rate(float(m.detected.estimate)),
            _rate(float(m.detected.lo)),
            _rate(float(m.correct.estimate)),
            _rate(float(m.correct.lo)),
            _rate(float(m.wrong.estimate)),
            _secs(float(m.delay.median)),
            _secs(float(m.delay.p90)),
            _secs(float(m.t_it.median)),
            _rate(int(m.t_it.n_detected) / m.n_runs),
            _rate(float(m.r_d.estimate)),
            _rate(float(m.r_ti.estimate)),
            _rate(float(m.r_fi.estimate)),
        )
    return tab


def _confusion_table(ev: Evaluation) -> Any:
    from rich.table import Table

    tab = Table(box=None, padding=(0, 1), pad_edge=False)
    tab.add_column("mode", justify="right")
    for c in ev.columns:
        tab.add_column(c, justify="right")
    for m in ev.modes:
        cells = []
        for i, c in enumerate(ev.columns):
            text = _pct(float(m.run.estimate[i]))
            if m.fault is not None and c != "NF" and m.fault in c.split("+"):
                text = f"[bold]{text}[/]"
            cells.append(text)
        tab.add_row(m.label, *cells)
    return tab


def _compare_table(held: Evaluation, ins: Evaluation) -> Any:
    from rich.table import Table

    tab = Table(box=None, padding=(0, 1), pad_edge=False)
    for h in ("mode", "P_D held", "P_D in", "iso held", "iso in", "FA held", "FA in"):
        tab.add_column(h, justify="right")
    by = {m.label: m for m in ins.modes}
    for m in held.modes:
        o = by.get(m.label)
        if o is None:
            continue
        if m.is_nominal:
            tab.add_row(
                m.label, "", "", "", "", _rate(float(m.detected.estimate)),
                _rate(float(o.detected.estimate)),
            )  # fmt: skip
            continue
        tab.add_row(
            m.label,
            _rate(float(m.detected.estimate)),
            _rate(float(o.detected.estimate)),
            _rate(float(m.correct.estimate)),
            _rate(float(o.correct.estimate)),
            "",
            "",
        )
    return tab


def evaluate_tables(study: Any) -> list[tuple[str, Any]]:
    """(heading, rich table) pairs of the summary (each fits 100 columns)."""
    ev = study.held_out
    out = [
        (
            f"Minimum magnitudes: the smallest evaluated with a lower {ev.level:.0%} Wilson bound "
            "≥ 0.9 (interp. = linear between grid points)",
            _min_table(ev),
        ),
        (
            "Per mode, per run: P_D, correct isolation (iso), wrong group or ambiguous; lo = lower "
            "bound; t_d = delay to detection, median and p90 [ms]; t_it = to first permanent "
            "isolation, median [ms] and share of runs; r_td, r_ti, r_fi = shares of W's samples",
            _mode_table(ev),
        ),
        (
            "Run confusion matrix: % of each mode's runs whose decision is each column",
            _confusion_table(ev),
        ),
    ]
    if study.in_sample is not None:
        a, n = study.in_sample.runs
        out.append(
            (
                f"Held-out vs in-sample (design runs {a}–{a + n - 1}): the optimism of tuning on "
                "the design runs",
                _compare_table(ev, study.in_sample),
            )
        )
    return out


def _csv_rows(kind: str, ev: Evaluation) -> Iterator[list[Any]]:
    first = ev.runs[0]

    def row(m: ModeResult, figure: str, column: str, est, lo=None, hi=None, n=None):
        return [kind, first, m.label, m.fault or "", m.magnitude, figure, column, est, lo, hi, n]

    for m in ev.modes:
        for i, c in enumerate(m.columns):
            yield row(m, "run_confusion", c, m.run.estimate[i], m.run.lo[i], m.run.hi[i], m.n_runs)
            yield row(
                m, "sample_confusion", c, m.sample.estimate[i], m.sample.lo[i], m.sample.hi[i],
                m.n_runs,
            )  # fmt: skip
        name = "false_alarm" if m.is_nominal else "detected"
        yield row(m, name, "", m.detected.estimate, m.detected.lo, m.detected.hi, m.n_runs)
        yield row(
            m, "r_fd" if m.is_nominal else "r_td", "", m.r_d.estimate, m.r_d.lo, m.r_d.hi, m.n_runs
        )
        delays = [("delay", m.delay), ("t_dt", m.t_dt)]
        if not m.is_nominal:
            for fig, iv in (
                ("correct_isolation", m.correct),
                ("wrong_isolation", m.wrong),
                ("r_ti", m.r_ti),
                ("r_fi", m.r_fi),
            ):
                yield row(m, fig, "", iv.estimate, iv.lo, iv.hi, m.n_runs)
            delays.append(("t_it", m.t_it))
        for fig, ds in delays:
            yield row(m, f"{fig}_median_s", "", ds.median, None, None, int(ds.n_detected))
            yield row(m, f"{fig}_p90_s", "", ds.p90, None, None, int(ds.n_detected))
            yield row(m, f"{fig}_share", "", int(ds.n_detected) / m.n_runs, None, None, m.n_runs)


def write_evaluation_csv(study: Any, path: str | Path) -> None:
    """Every figure of every mode, one row each (held-out, then in-sample if evaluated)."""
    head = [
        "runs",
        "first_run",
        "mode",
        "fault",
        "magnitude",
        "figure",
        "column",
        "estimate",
        "lo",
        "hi",
        "n",
    ]
    rows = list(
        _csv_rows("held_out" if not study.held_out.in_sample else "in_sample", study.held_out)
    )
    if study.in_sample is not None:
        rows += list(_csv_rows("in_sample", study.in_sample))
    try:
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(head)
            for r in rows:
                w.writerow(["" if v is None else (float(v) if isinstance(v, np.floating) else v)
                            for v in r])  # fmt: skip
    except OSError as exc:
        raise ConfigError(f"--csv {path}: cannot write ({exc.strerror})") from None


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(plt: Any, fig: Any, path: str | Path) -> None:
    try:
        fig.savefig(path, dpi=100, bbox_inches="tight")
    except OSError as exc:
        raise ConfigError(f"--plot {path}: cannot write ({exc.strerror})") from None
    finally:
        plt.close(fig)


def plot_evaluation(study: Any, path: str | Path) -> None:
    """The confusion matrix as an annotated heatmap; P_D and correct isolation vs magnitude per
    fault (Wilson bands, a 0.9 line); the distribution of detection delays per mode."""
    plt = _plt()
    from matplotlib.gridspec import GridSpec

    ev = study.held_out
    faults = list(dict.fromkeys(m.fault for m in ev.modes if m.fault is not None))
    fig = plt.figure(figsize=(18, 15))
    gs = GridSpec(3, 3, figure=fig, hspace=0.35, wspace=0.3)
    ax = fig.add_subplot(gs[0:2, 0])
    mat = ev.run_matrix()
    ax.imshow(mat, cmap="Blues", vmin=0, vmax=1, aspect="auto")
    ax.set_xticks(range(len(ev.columns)), ev.columns, rotation=30, ha="right")
    ax.set_yticks(range(len(ev.modes)), [m.label for m in ev.modes], fontsize=8)
    for i in range(mat.shape[0]):
        for j in range(mat.shape[1]):
            if mat[i, j] > 0:
                ax.text(
                    j, i, f"{100 * mat[i, j]:.0f}", ha="center", va="center", fontsize=7,
                    color="white" if mat[i, j] > 0.6 else "black",
                )  # fmt: skip
    ax.set_title(f"run confusion (% of runs), {_runs(ev)}", fontsize=9)
    slots = [gs[0, 1], gs[0, 2], gs[1, 1], gs[1, 2], gs[2, 0]]
    for f, slot in zip(faults, slots, strict=False):
        a = fig.add_subplot(slot)
        ms = sorted((m for m in ev.modes if m.fault == f), key=lambda m: abs(m.magnitude))
        x = [m.magnitude for m in ms]
        for name, get, color in (
            ("P_D", lambda m: m.detected, "C0"),
            ("correct isolation", lambda m: m.correct, "C2"),
        ):
            est = [float(get(m).estimate) for m in ms]
            lo = [float(get(m).lo) for m in ms]
            hi = [float(get(m).hi) for m in ms]
            a.plot(x, est, marker="o", color=color, label=name)
            a.fill_between(x, lo, hi, color=color, alpha=0.2)
        a.axhline(0.9, color="k", ls="--", lw=1, label="0.9")
        a.set_ylim(-0.02, 1.02)
        a.set_xlabel(f"{f} magnitude")
        a.set_title(f"{f}: per-run rates ({ev.level:.0%} Wilson bands)", fontsize=9)
        a.legend(fontsize=7, loc="best")
    a = fig.add_subplot(gs[2, 1:3])
    fault_modes = [m for m in ev.modes if m.fault is not None]
    data = [m.delays_s[np.isfinite(m.delays_s)] for m in fault_modes]
    pos = [i for i, d in enumerate(data) if d.size]
    if pos:
        a.boxplot([data[i] for i in pos], positions=pos, widths=0.6, showfliers=True)
        a.set_yscale("log")
    a.set_xticks(range(len(fault_modes)), [m.label for m in fault_modes], rotation=60, fontsize=7)
    a.set_ylabel("t_d − onset [s] (detected runs)")
    a.set_title("detection delays", fontsize=9)
    _save(plt, fig, path)


# --- design -------------------------------------------------------------------------------------


def design_lines(study: Any) -> list[str]:
    """The answer first, then one account line per detector (why its point)."""
    o = study.options
    a, n = study.runs
    sys = study.system
    shares = {d.name: d.choice.share for d in study.detectors}
    share = next(iter(shares.values())) if shares else float("nan")
    lines = [
        f"designed {sys.name}: {len(sys.detectors)} detector(s); budget {o.budget:g} per {o.rate} "
        f"split {o.split} ({share:.4g} each) on design runs {a}–{a + n - 1}"
    ]
    if o.deadline is not None:
        lines.append(
            f"P_D within {o.deadline:g} s of the onset; P_FA over the whole window (the budget's)"
        )
    for d in study.detectors:
        lines.append(f"{d.name} ({'+'.join(d.group)}, {d.source}): {d.choice.reason()}")
    for g, why in study.uncovered.items():
        lines.append(f"no detector for {g}: {why}")
    return lines


def design_tables(study: Any) -> list[tuple[str, Any]]:
    """(heading, table): each detector's thresholds, P_FA with its interval, P_D at its
    magnitudes."""
    from rich.table import Table

    tab = Table(box=None, padding=(0, 1), pad_edge=False)
    for h in ("detector", "group", "thresholds", "P_FA [95 % CI]", "P_D smallest → largest"):
        tab.add_column(h, justify="left")
    for d in study.detectors:
        c = d.choice
        if c.index is None:
            tab.add_row(d.name, "+".join(d.group), "—", "—", "—")
            continue
        th = ", ".join(f"{k}={v:g}" for k, v in c.thresholds.items())
        pds = " ".join(f"{v[0]:.2f}" for v in c.pd.values())
        tab.add_row(
            d.name,
            "+".join(d.group),
            th,
            f"{c.pfa:.4f} [{c.pfa_lo:.4f}, {c.pfa_hi:.4f}]",
            pds,
        )
    return [(f"Chosen points on the design runs (P_FA and P_D per {study.options.rate})", tab)]


def plot_design(study: Any, path: str | Path) -> None:
    """Each detector's per-run (or per-sample) ROC at its magnitudes: admissible points (P_FA
    upper bound within the share) in colour, the share as a line, the chosen point starred."""
    plt = _plt()
    dets = [d for d in study.detectors if d.roc is not None]
    if not dets:
        raise ConfigError("--plot: no detector has a ROC to plot")
    cols = min(len(dets), 2)
    rows = math.ceil(len(dets) / cols)
    fig, axs = plt.subplots(rows, cols, figsize=(7.0 * cols, 5.5 * rows), squeeze=False)
    rate = study.options.rate
    for ax, d in zip(axs.ravel(), dets, strict=False):
        pfa = d.roc.grids[0].pfa(rate)
        ok = pfa.hi <= d.choice.share
        for k, g in enumerate(d.roc.grids):
            pd = d.pd[g.target]
            ax.scatter(pfa.estimate[~ok], pd.estimate[~ok], s=3, color="0.8", rasterized=True)
            ax.scatter(
                pfa.estimate[ok], pd.estimate[ok], s=5, color=f"C{k % 10}", label=g.target,
                rasterized=True,
            )  # fmt: skip
            if d.choice.index is not None:
                ax.scatter(
                    [d.choice.pfa], [pd.estimate[d.choice.index]], marker="*", s=120,
                    color=f"C{k % 10}", edgecolor="k", zorder=5,
                )  # fmt: skip
        ax.axvline(d.choice.share, color="k", ls="--", lw=1, label=f"share {d.choice.share:.4g}")
        ax.set_xscale("symlog", linthresh=1e-3)
        ax.set_xlim(-1e-4, 1.0)
        ax.set_ylim(-0.02, 1.02)
        ax.set_xlabel(f"P_FA (NF, per {rate})")
        ax.set_ylabel(f"P_D (per {rate})")
        ax.set_title(f"{d.name} ({'+'.join(d.group)}): ★ chosen", fontsize=9)
        ax.legend(fontsize=6, loc="lower right", ncol=2)
    for ax in axs.ravel()[len(dets) :]:
        ax.set_visible(False)
    _save(plt, fig, path)
