"""Reports of the D-matrix study: Table 2-like and Table 3-like tables, CSV, heatmap, .hyp skeletons.

Tables are :mod:`rich` tables (imported when a table is built); the heatmap is matplotlib (Agg).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ehafdi.analysis.dmatrix import PAPER_RESIDUALS, PAPER_TABLE2, DMatrix, agreement
from ehafdi.analysis.isolation import FaultGroup, IsolationLogic
from ehafdi.errors import ConfigError
from ehafdi.paper import TABLE3

__all__ = [
    "PAPER_TABLE3",
    "check_output_path",
    "dmatrix_table",
    "effects_table",
    "hyp_skeleton",
    "logic_table",
    "paper_agreement",
    "plot_heatmap",
    "threshold_name",
    "write_csv",
    "write_hyp_skeletons",
]

PAPER_TABLE3 = TABLE3  # ehafdi.paper holds the paper's tables


def paper_agreement(dm: DMatrix) -> tuple[int, int, list[tuple[str, str, int, int]]]:
    """Cells agreeing with the paper's Table 2, cells compared, and the differing ones
    ``(fault, residual, ours, paper)`` (:func:`ehafdi.analysis.dmatrix.agreement`)."""
    return agreement(dm, PAPER_TABLE2, PAPER_RESIDUALS)


def check_output_path(path: Path, what: str, suffixes: Sequence[str] = ()) -> Path:
    """Fail before any work when ``path`` cannot be written (missing folder, wrong suffix)."""
    p = Path(path)
    if suffixes and p.suffix.lower() not in suffixes:
        raise ConfigError(f"{what} {p}: expected a file ending in {' or '.join(suffixes)}")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise ConfigError(f"{what} {p}: folder {parent} does not exist")
    return p


def _paper_cell(dm: DMatrix, fault: str, residual: str) -> int | None:
    row = PAPER_TABLE2.get(fault)
    if row is None or residual not in PAPER_RESIDUALS:
        return None
    return row[PAPER_RESIDUALS.index(residual)]


def dmatrix_table(dm: DMatrix, *, compare_paper: bool = True) -> Any:
    """The 0/1 D-matrix laid out like Table 2 (faults × residuals, NF row last).

    With ``compare_paper``, a cell that differs from Table 2 is shown as ``1*`` / ``0*`` in red.
    """
    from rich.table import Table

    t = Table(title=f"D-matrix ({dm.n_runs} runs, window {dm.window[0]:g}–{dm.window[1]:g} s)")
    t.add_column("FC", justify="left")
    for r in dm.residuals:
        t.add_column(r, justify="center")
    for i, f in enumerate(dm.faults):
        cells = []
        for j, r in enumerate(dm.residuals):
            v = int(dm.matrix[i, j])
            p = _paper_cell(dm, f, r) if compare_paper else None
            if p is not None and p != v:
                cells.append(f"[bold red]{v}*[/bold red]")
            else:
                cells.append(f"[bold]{v}[/bold]" if v else "[dim]0[/dim]")
        t.add_row(dm.cases[i] if f != "NF" else "NF", *cells)
    return t


def _fmt(v: float, digits: int = 3) -> str:
    if not math.isfinite(v):
        return "inf" if v > 0 else "-inf" if v < 0 else "nan"
    if v == 0:
        return "0"
    a = abs(v)
    if a >= 1000 or a < 0.001:
        return f"{v:.2e}"
    return f"{v:.{max(0, digits - 1 - math.floor(math.log10(a)))}f}"


def effects_table(dm: DMatrix) -> Any:
    """Per cell: Δ (residual units), z_rr, z_ps and the per-run P_D, one line each."""
    from rich.table import Table

    t = Table(title=f"Effects: Δ · z_rr · z_ps · P_D (per run, P_FA = {dm.rule.alpha:g})")
    t.add_column("FC")
    t.add_column("quantity")  # every row labelled: which number is which
    for r in dm.residuals:
        t.add_column(r, justify="right")
    for i, _f in enumerate(dm.faults):
        cells = []
        for j in range(len(dm.residuals)):
            txt = (
                f"{_fmt(dm.delta[i, j])}\n{_fmt(dm.z_rr[i, j])}\n{_fmt(dm.z_ps[i, j])}\n"
                f"{dm.p_detect[i, j]:.2f}"
            )
            cells.append(f"[bold]{txt}[/bold]" if dm.matrix[i, j] else txt)
        t.add_row(dm.cases[i], "Δ\nz_rr\nz_ps\nP_D", *cells, end_section=True)
    t.add_row(
        "NF",
        "sd_rr\nσ_s",
        *(f"{_fmt(a)}\n{_fmt(b)}" for a, b in zip(dm.sd_rr, dm.sigma_s, strict=True)),
    )
    return t


def logic_table(logic: IsolationLogic, *, compare_paper: bool = True) -> Any:
    """Table 3-like: fault group, the derived rule, its alternatives, and Table 3's rule."""
    from rich.table import Table

    t = Table(title="Isolation logic (shortest conjunction; ties by sensitivity)")
    t.add_column("FC")
    t.add_column("Logic")
    t.add_column("Literals", justify="right")
    t.add_column("Alternatives (same length)", overflow="fold")
    if compare_paper:
        t.add_column("Table 3")
    for g in logic.groups:
        rule = str(g.best) if g.best else f"[red]none[/red]: {g.reason}"
        alts = ", ".join(str(r) for r in g.rules[1:]) or "–"
        row = [g.label, rule, str(len(g.best.literals)) if g.best else "–", alts]
        if compare_paper:
            row.append(PAPER_TABLE3.get(g.label, "–"))
        t.add_row(*row)
    nf = ["NF", "otherwise", "", ""]
    if compare_paper:
        nf.append("Otherwise")
    t.add_row(*nf)
    return t


def write_csv(dm: DMatrix, path: str | Path) -> Path:
    """One row per (fault, residual): entry, Δ, z_rr, z_ps, P_D and its interval, AUC."""
    p = Path(path)
    with p.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(
            ["fault", "case", "residual", "entry", "delta", "z_rr", "z_ps", "p_detect",
             "p_detect_lo", "p_detect_hi", "auc", "nf_sd_rr", "nf_sigma_s", "paper"]
        )  # fmt: skip
        for i, fault in enumerate(dm.faults):
            for j, r in enumerate(dm.residuals):
                paper = _paper_cell(dm, fault, r)
                w.writerow(
                    [fault, dm.cases[i], r, int(dm.matrix[i, j])]
                    + [repr(float(a[i, j])) for a in (dm.delta, dm.z_rr, dm.z_ps)]
                    + [repr(float(a[i, j])) for a in (dm.p_detect, dm.p_lo, dm.p_hi, dm.auc)]
                    + [repr(float(dm.sd_rr[j])), repr(float(dm.sigma_s[j]))]
                    + ["" if paper is None else paper]
                )
    return p


def plot_heatmap(dm: DMatrix, path: str | Path) -> Path:
    """The 0/1 D-matrix as a heatmap coloured by the decision itself (so colour and digit always
    agree), the cell's |Δ| / NF σ written small under the digit, and the cells that differ from
    the paper's Table 2 outlined in red with a ``*``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch, Rectangle

    m = np.asarray(dm.matrix, int)
    fig, ax = plt.subplots(figsize=(1.6 + 0.75 * len(dm.residuals), 1.6 + 0.55 * len(dm.faults)))
    ax.imshow(m, cmap=ListedColormap(["#f2f2f2", "#2b6cb0"]), vmin=0, vmax=1)
    ax.set_xticks(range(len(dm.residuals)), dm.residuals)
    ax.set_yticks(range(len(dm.faults)), dm.cases)
    z = np.abs(dm.z_ps)
    n_diff = 0
    for i, f in enumerate(dm.faults):
        for j, r in enumerate(dm.residuals):
            v = int(m[i, j])
            p = _paper_cell(dm, f, r)
            differs = p is not None and p != v
            n_diff += differs
            ax.text(
                j, i - 0.08, f"{v}*" if differs else str(v), ha="center", va="center",
                color="white" if v else "black", fontweight="bold", fontsize=11,
            )  # fmt: skip
            zt = f"{z[i, j]:.2g}" if np.isfinite(z[i, j]) else "inf"
            ax.text(
                j, i + 0.28, zt, ha="center", va="center", fontsize=6.5,
                color="#dddddd" if v else "#555555",
            )  # fmt: skip
            if differs:
                ax.add_patch(
                    Rectangle((j - 0.46, i - 0.46), 0.92, 0.92, fill=False, ec="red", lw=2)
                )
    handles = [
        Patch(color="#2b6cb0", label="1: the residual responds (the rule's decision)"),
        Patch(color="#f2f2f2", label="0: it does not"),
        Patch(fill=False, ec="red", lw=2, label=f"* differs from the paper's Table 2 ({n_diff})"),
    ]
    ax.legend(
        handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.08), ncol=3, fontsize=8,
        frameon=False,
    )  # fmt: skip
    ax.set_title(
        f"D-matrix: {dm.n_runs} runs, window {dm.window[0]:g}–{dm.window[1]:g} s "
        f"(small: |Δ| / NF per-sample σ)",
        fontsize=10,
    )
    fig.tight_layout()
    p = Path(path)
    fig.savefig(p, dpi=120)
    plt.close(fig)
    return p


# --- .hyp skeletons -------------------------------------------------------------------------------

_SWEEP_K = (1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0)  # thresholds at |μ| + k·σ of mean(R, 30) in NF


def threshold_name(residual: str) -> str:
    """The paper's naming: Rx3 → Tx3, Rp1 → Tp1, K1 → TK1, B1 → TB1 (the hypothesis language's
    rule for a bare ``T``, :func:`ehafdi.hypotheses.query.threshold_name`)."""
    from ehafdi.hypotheses.query import threshold_name as name

    return name(residual)


def _round_sig(v: float, sig: int = 3) -> float:
    if v == 0 or not math.isfinite(v):
        return 0.0
    return round(v, sig - 1 - math.floor(math.log10(abs(v))))


def hyp_skeleton(
    group: FaultGroup,
    nf_spread: Mapping[str, Mapping[str, float]],
    *,
    window: int = 30,
    fas: Sequence[tuple[str, float]] = (),
    magnitudes: Mapping[str, Sequence[float]] | None = None,
    header: str = "",
) -> str:
    """A ``.hyp`` file for one fault group's chosen rule.

    Each literal ``R`` becomes ``abs(mean(R, window)) > T`` and ``¬R`` becomes
    ``abs(mean(R, window)) < T``; each threshold ``T`` is swept over ``|μ| + k·σ`` with μ and σ the
    NF mean and the NF standard deviation of ``mean(R, window)`` over the steady window.
    """
    rule = group.best
    if rule is None:
        raise ConfigError(f"fault group {group.label}: no rule to write ({group.reason})")
    name = "ISO_" + "_".join(group.faults)
    terms, sweeps = [], []
    for lit in rule.literals:
        th = threshold_name(lit.residual)
        op = "<" if lit.negated else ">"
        terms.append(f"abs(mean({lit.residual}, {window})) {op} {th}")
        sp = nf_spread.get(lit.residual, {})
        mu, sig = abs(float(sp.get("mean", 0.0))), float(sp.get("sigma_mean", 0.0))
        vals = sorted({_round_sig(mu + k * sig) for k in _SWEEP_K} - {0.0}) or [1.0]
        sweeps.append(f"sweep {th} = {', '.join(repr(v) for v in vals)}")
    lines = [f"# {line}" if line else "#" for line in header.splitlines()]
    lines.append(f"# Rule for {group.label}: {rule} (Table 3 notation; ¬ = must stay quiet)")
    if len(group.rules) > 1:
        lines.append(
            "# Alternatives of the same length: " + ", ".join(str(r) for r in group.rules[1:])
        )
    lines.append(
        f"# Sweeps: |μ| + k·σ of mean(R, {window}) in NF over the steady window, "
        f"k = {', '.join(f'{k:g}' for k in _SWEEP_K)}"
    )
    lines.append(f"hypothesis {name} targets {', '.join(group.faults)}")
    lines.append("  " + " & ".join(terms))
    lines.append(f"note derived by ehafdi logic from the simulated D-matrix: {rule}")
    lines.extend(sweeps)
    for f in group.faults:
        if magnitudes and f in magnitudes:
            lines.append(f"magnitudes {f} = {', '.join(f'{m:g}' for m in magnitudes[f])}")
    fas_items = ["NF"] + [f"{f} = {m:g}" for f, m in fas if f not in group.faults]
    lines.append(f"fas {', '.join(fas_items)}")
    return "\n".join(lines) + "\n"


def write_hyp_skeletons(
    logic: IsolationLogic,
    nf_spread: Mapping[str, Mapping[str, float]],
    directory: str | Path,
    *,
    fas: Sequence[tuple[str, float]] = (),
    magnitudes: Mapping[str, Sequence[float]] | None = None,
    header: str = "",
    what: str = "directory",
) -> list[Path]:
    """One ``iso_<faults>.hyp`` per group that has a rule; returns the paths written.

    ``what`` names the folder in errors (the parameter, or the option that set it).
    """
    d = Path(directory)
    if d.exists() and not d.is_dir():
        raise ConfigError(f"{what} {d}: exists and is not a folder", param=what)
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(
            f"{what} {d}: cannot create the folder ({exc.strerror})", param=what
        ) from None
    out = []
    for g in logic.groups:
        if g.best is None:
            continue
        p = d / f"iso_{'_'.join(g.faults).lower()}.hyp"
        text = hyp_skeleton(g, nf_spread, fas=fas, magnitudes=magnitudes, header=header)
        try:
            p.write_text(text)
        except OSError as exc:
            raise ConfigError(f"{what}: cannot write {p} ({exc.strerror})", param=what) from None
        out.append(p)
    return out
