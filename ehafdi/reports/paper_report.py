"""The paper report: a :class:`~ehafdi.study.paper_report.PaperStudy` laid out beside the paper.

:func:`build_report` draws the figures into the output folder and returns the
:class:`~ehafdi.reports.paper_doc.Report` (sections with the paper's values beside ours, and the
claims table whose verdicts :mod:`ehafdi.reports.paper_claims` computes). Every sentence with a
number is generated here from the study; the physical explanations of the D-matrix cells that
differ from Table 2 are a table of text (:data:`CELL_EXPLANATIONS`) whose numbers are filled in
from the study. :func:`write_paper_report` checks the output folder, builds and writes it.
"""

from __future__ import annotations

import json
import math
import multiprocessing
import os
import re
import shutil
import signal
from collections.abc import Callable, Mapping, Sequence
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from ehafdi.errors import ConfigError
from ehafdi.paper import K3_SIGN_CASE as _K3
from ehafdi.paper import TABLE4, TABLE5, TABLE6
from ehafdi.paper import TABLE6_FAS as _T6FAS
from ehafdi.reports.paper_claims import (
    VERDICT_RULE,
    AllEqual,
    AllReach,
    Claim,
    Exceeds,
    IsolatesGroup,
    PaperInInterval,
    PoorerThan,
    Quantity,
    ReachesRegion,
    Variant,
    fmt,
)
from ehafdi.reports.paper_doc import (
    MANIFEST_KEY,
    Bullets,
    Cell,
    Figure,
    Report,
    Section,
    Table,
    Text,
    save_figure,
    write_report,
)
from ehafdi.scenario import FaultCase

__all__ = [
    "CELL_EXPLANATIONS",
    "build_claims",
    "build_report",
    "check_out_dir",
    "write_paper_report",
]

TABLE6_FAS = FaultCase(*_T6FAS)
K3_SIGN_CASE = FaultCase(*_K3)

# --- the physical explanations of Table 2's differing cells ------------------------------------

CELL_EXPLANATIONS: dict[tuple[str, str, int, int], str] = {
    # (fault, residual, ours, paper) → why; {Fk.R.stat} is filled in from the study's D-matrix
    ("F1", "K1", 0, 1): (
        "E1 is driven by x_c and models the PI position loop, whose integrator pins x̂ to x_c. "
        "An LVDT bias therefore appears in full in Rx1 (Δ {F1.Rx1.delta} V, z_ps "
        "{F1.Rx1.z_ps}) and nothing in E1's model needs K_SD to move to explain it (K1: Δ "
        "{F1.K1.delta}, z_rr {F1.K1.z_rr}). K1 would move only if E1's state process noise let x̂ "
        "drift towards x_m (notes/feasibility-dmatrix.md §3.1 found K1 = 1 at 100× the "
        "model-consistent q_c): the paper's E1 probably had larger state process noise. Not tuned "
        "for here."
    ),
    ("F2", "Rx1", 0, 1): (
        "x does not move under F2: the position loop holds x on x_c and F2 is only an offset on "
        "the pressure sensor. E1's x̂ is tied to x_c, so its position innovation cannot shift "
        "(z_ps {F2.Rx1.z_ps}). Structural: a model-consistent E1 cannot give this cell "
        "(feasibility §3.3); it would appear only if E1's model lacked K_SD in the seal term and "
        "had to move x̂ to fit P."
    ),
    ("F4", "Rx1", 0, 1): (
        "A stiffer seal (F4) changes the pressure the loop needs, not the position: x stays on "
        "x_c and E1's position innovation does not shift (z_ps {F4.Rx1.z_ps}). Structural, as "
        "F2 → Rx1."
    ),
    ("F2", "B2", 1, 0): (
        "E2 integrates flow from the measured current. An offset on P_mm with no change of flow "
        "or position cannot be explained by a change of K_SD alone in E2's pressure dynamics; "
        "part of it is taken by β̂, whose random walk is fast next to K_SD's (the tunings below): "
        "Δ {F2.B2.delta} kgf/cm², z_rr {F2.B2.z_rr}, z_ps {F2.B2.z_ps}. Under F4 the true K_SD "
        "change is what E2's model expects: K2 takes it (Δ {F4.K2.delta}) and B2 stays in the "
        "noise (z_rr {F4.B2.z_rr}). A property of the estimator tuning (slow K, fast β), not of "
        "the 0/1 rule; it is the cell that separates F2 from F4 here."
    ),
}
"""Why a cell of our D-matrix differs from Table 2, keyed ``(fault, residual, ours, paper)``.
A differing cell without an entry is reported as unexplained."""

_FIELD = re.compile(r"\{(F\d|NF)\.(\w+)\.(delta|z_rr|z_ps)\}")


def _fill(template: str, dm: Any) -> str:
    """``{F1.Rx1.delta}`` → the D-matrix's value of that cell (3 significant figures)."""

    def sub(m: re.Match) -> str:
        i, j = dm.faults.index(m.group(1)), dm.residuals.index(m.group(2))
        v = float(getattr(dm, m.group(3))[i, j])
        return _sig(v)

    return _FIELD.sub(sub, template)


def _sig(v: float, n: int = 3) -> str:
    """``v`` to ``n`` significant figures, fixed notation, real minus sign."""
    if not math.isfinite(v):
        return "–"
    if v == 0:
        return "0"
    digits = max(0, n - 1 - math.floor(math.log10(abs(v))))
    return f"{v:.{digits}f}".replace("-", "−")


# --- small helpers -----------------------------------------------------------------------------


def _idx(grid: Any, point: Mapping[str, float]) -> tuple[int, ...] | None:
    """The grid index of a threshold point (``None`` when a value is not on the grid)."""
    out = []
    for axis, vals in zip(grid.axes, grid.values, strict=True):
        if axis not in point:
            out.append(0)
            continue
        hit = np.flatnonzero(np.isclose(vals, point[axis], rtol=0, atol=1e-9))
        if hit.size == 0:
            return None
        out.append(int(hit[0]))
    return tuple(out)


def _iv(interval: Any, idx: tuple[int, ...] | None) -> tuple[float, float, float]:
    if idx is None:
        return (math.nan, math.nan, math.nan)
    return (
        float(interval.estimate[idx]),
        float(interval.lo[idx]),
        float(interval.hi[idx]),
    )


def _q(key: str, label: str, est: tuple[float, float, float], paper: float | None = None):
    return Quantity(key, label, est[0], est[1], est[2], paper)


def _civ(est: tuple[float, float, float]) -> str:
    return f"{fmt(est[0])} [{fmt(est[1])}, {fmt(est[2])}]"


def _grid(study: Any, label: str) -> Any:
    for g in study.grids:
        if g.target == label:
            return g
    raise ConfigError(f"report: {study.name} has no target {label}")


def _point_cells(rec: Any, key: str, what: str) -> tuple[dict[str, Quantity], tuple]:
    """Evidence of one recommended/best point (empty → the variant is skipped as missing)."""
    if rec is None:
        return {}, ((what, f"{key}.pd", f"{key}.pfa"),)
    th = ", ".join(f"{k} = {v:g}" for k, v in rec.thresholds.items())
    ev = {
        f"{key}.pd": Quantity(f"{key}.pd", f"{what} P_D at {th}", rec.pd, rec.pd_lo, rec.pd_hi),
        f"{key}.pfa": Quantity(
            f"{key}.pfa", f"{what} P_FA at {th}", rec.pfa, rec.pfa_lo, rec.pfa_hi
        ),
    }
    return ev, ((f"{what} at {th}", f"{key}.pd", f"{key}.pfa"),)


def _rec_or_best(grid: Any, rate: str, acceptance: Any) -> Any:
    return grid.recommend(rate, acceptance) or grid.best(rate, acceptance)


def _paper_cells(table: Mapping[tuple[float, float], tuple[float, float]]):
    return [({"Tx3": tx, "Tp1": tp}, pd, pfa) for (tx, tp), (pd, pfa) in table.items()]


# --- claims --------------------------------------------------------------------------------------


def _dm_quantities(dm: Any, prefix: str = "dm.") -> dict[str, Quantity]:
    out = {}
    for i, f in enumerate(dm.faults):
        for j, r in enumerate(dm.residuals):
            key = f"{prefix}{f}.{r}"
            out[key] = Quantity(
                key,
                f"our D-matrix {f}/{r} (z_rr {dm.z_rr[i, j]:.3g})",
                float(dm.matrix[i, j]),
            )
    return out


def _table_quantities(
    key: str,
    grid: Any,
    cells: Sequence[tuple[Mapping[str, float], float, float]],
    rate: str,
    fas: str | None = None,
) -> tuple[dict[str, Quantity], list[tuple[str, str, str]]]:
    """P_D and P_FA of ``grid`` at the paper's cells (P_FA of one FAS case, or their max)."""
    pd_iv = grid.pd(rate)
    pfa_iv = grid.pfa(rate) if fas is None else grid.false_alarm[fas].rate(rate)
    ev: dict[str, Quantity] = {}
    pairs = []
    for point, ppd, ppfa in cells:
        idx = _idx(grid, point)
        th = ", ".join(f"{k} = {v:g}" for k, v in point.items())
        base = f"{key}.{rate}.{point['Tx3']:g}.{point['Tp1']:g}"
        ev[f"{base}.pd"] = _q(f"{base}.pd", f"{rate} P_D at {th}", _iv(pd_iv, idx), ppd)
        fas_lab = f" ({fas})" if fas else ""
        ev[f"{base}.pfa"] = _q(
            f"{base}.pfa", f"{rate} P_FA{fas_lab} at {th}", _iv(pfa_iv, idx), ppfa
        )
        pairs.append((th, f"{base}.pd", f"{base}.pfa"))
    return ev, pairs


def build_claims(study: Any) -> tuple[Claim, ...]:
    """The paper's claims with their evidence from ``study`` (a ``PaperStudy``)."""
    from ehafdi.analysis.dmatrix import PAPER_RESIDUALS, PAPER_TABLE2
    from ehafdi.reports.dmatrix import PAPER_TABLE3

    dm = study.dmatrix.dmatrix
    claims: list[Claim] = []
    ours = _dm_quantities(dm)
    res = list(dm.residuals)

    # C1: F2 and F4 not isolable
    pairs = tuple((r, f"dm.F2.{r}", f"dm.F4.{r}") for r in res)
    claims.append(
        Claim(
            "C1",
            "F2 and F4 are not isolable: their rows of Table 2 are the same",
            "§4.2, Table 2",
            "dmatrix",
            AllEqual(pairs, "our F2 and F4 rows equal"),
            {k: ours[k] for _, a, b in pairs for k in (a, b)},
        )
    )
    # C2: Table 2 cell by cell
    paper = {}
    for f, row in PAPER_TABLE2.items():
        if f not in dm.faults:
            continue
        for r, v in zip(PAPER_RESIDUALS, row, strict=True):
            if r in res:
                paper[f"p2.{f}.{r}"] = Quantity(f"p2.{f}.{r}", f"Table 2 {f}/{r}", float(v))
    pairs = tuple(
        (f"{k[3:].replace('.', '/')}", f"dm.{k[3:]}", k) for k in paper if f"dm.{k[3:]}" in ours
    )
    claims.append(
        Claim(
            "C2",
            "The D-matrix of Estimators 1-3 is Table 2",
            "§4.1, Table 2",
            "dmatrix",
            AllEqual(pairs, "every cell of our D-matrix equals Table 2's"),
            {**{b: paper[b] for _, _, b in pairs}, **{a: ours[a] for _, a, _ in pairs}},
        )
    )
    # C3-C6: Table 3's rules isolate their groups on our D-matrix
    faults = tuple(f for f in dm.faults if f != "NF")
    for n, (group, rule) in enumerate(PAPER_TABLE3.items(), start=3):
        lits = tuple((x.lstrip("¬"), x.startswith("¬")) for x in rule.split("·"))
        members = tuple(g.strip() for g in group.split(" or "))
        need = {f"dm.{f}.{r}" for f in faults for r, _ in lits}
        claims.append(
            Claim(
                f"C{n}",
                f"Table 3's logic {rule} isolates {group}",
                "§4.2, Table 3",
                "logic",
                IsolatesGroup(lits, members, faults),
                {k: ours[k] for k in sorted(need) if k in ours},
            )
        )
    n = 3 + len(PAPER_TABLE3)

    # Rx3 more sensitive to F1 than Rx1
    rr = study.residual_rocs
    ev = {}
    pairs = []
    for lab in rr["Rx3"].auc:
        for r in ("Rx3", "Rx1"):
            k = f"auc.{r}.{lab}"
            ev[k] = Quantity(k, f"per-sample AUC of {r} at {lab}", float(rr[r].auc[lab]))
        pairs.append((lab, f"auc.Rx3.{lab}", f"auc.Rx1.{lab}"))
    claims.append(
        Claim(
            f"C{n}",
            "Rx3 is more sensitive to F1 than Rx1",
            "§4.3, Figures 5, 6",
            "single",
            Exceeds(tuple(pairs), what="AUC(Rx3) > AUC(Rx1)"),
            ev,
        )
    )
    n += 1

    # DH1 reaches the region at the paper's thresholds, +0.07 and +0.09
    acc = study.dh1.acceptance
    for table, label, tname in ((TABLE4, "F1=+0.07", "Table 4"), (TABLE5, "F1=+0.09", "Table 5")):
        g = _grid(study.dh1, label)
        key = tname.lower().replace(" ", "")
        ev, cells = _table_quantities(key, g, _paper_cells(table), "sample")
        variants = []
        rv, rc = _point_cells(_rec_or_best(g, "run", acc), f"{key}.run_best", "per run")
        variants.append(Variant("DH1 per run (.hyp grid)", ReachesRegion(rc), rv))
        gm = _grid(study.dh1_mean, label)
        mv, mc = _point_cells(_rec_or_best(gm, "sample", acc), f"{key}.mean_best", "DH1_mean")
        variants.append(Variant("DH1_mean per sample (mean(Rx3, 30))", ReachesRegion(mc), mv))
        claims.append(
            Claim(
                f"C{n}",
                f"DH1 reaches P_D > 0.9 and P_FA < 0.1 at {label} V with {tname}'s thresholds",
                f"§4.3, {tname}",
                "dh1",
                ReachesRegion(tuple(cells)),
                ev,
                tuple(variants),
            )
        )
        n += 1
    # the paper's printed values, per sample (variant: per run at the same cells)
    for table, label, tname in ((TABLE4, "F1=+0.07", "Table 4"), (TABLE5, "F1=+0.09", "Table 5")):
        g = _grid(study.dh1, label)
        key = tname.lower().replace(" ", "")
        ev, _ = _table_quantities(key, g, _paper_cells(table), "sample")
        rv, _ = _table_quantities(key, g, _paper_cells(table), "run")
        claims.append(
            Claim(
                f"C{n}",
                f"{tname}'s (P_D, P_FA) values at {label} V",
                f"§4.3, {tname}",
                "dh1",
                PaperInInterval(tuple(ev)),
                ev,
                (Variant("per run, same cells", PaperInInterval(tuple(rv)), rv),),
            )
        )
        n += 1
    # Table 6
    fas = TABLE6_FAS.label
    g6 = study.table6.grids[0]
    g6a = study.table6_abs.grids[0]
    ev6, cells6 = _table_quantities("table6", g6, _paper_cells(TABLE6), "sample", fas)
    ev6a, _ = _table_quantities("table6_abs", g6a, _paper_cells(TABLE6), "sample", fas)
    claims.append(
        Claim(
            f"C{n}",
            f"Table 6's (P_D, P_FA) values at F1=+0.09 V with {fas} in the FAS",
            "§4.3, Table 6",
            "table6",
            PaperInInterval(tuple(ev6)),
            ev6,
            (Variant("|Rx3|", PaperInInterval(tuple(ev6a)), ev6a),),
        )
    )
    n += 1
    g5 = _grid(study.dh1, "F1=+0.09")
    ev5, cells5 = _table_quantities("table5", g5, _paper_cells(TABLE5), "sample")
    # compared on the Tx3 rows both tables print (0.06, 0.065): the other rows of Table 6 have
    # thresholds Table 5 does not try
    common = {k[0] for k in TABLE5} & {k[0] for k in TABLE6}
    rows6 = tuple(c for c in cells6 if float(c[0].split(",")[0].split("=")[1]) in common)
    claims.append(
        Claim(
            f"C{n}",
            "Table 6 shows a bit poorer performance than Table 5",
            "§4.3, Tables 5, 6",
            "table6",
            PoorerThan(rows6, tuple(cells5), "Table 6", "Table 5"),
            {**{k: ev6[k] for c in rows6 for k in c[1:]}, **ev5},
        )
    )
    n += 1
    # "Rx3 is highly affected by F2: P_FA constantly high" ← P_FA(F2) > P_FA(NF) at every cell
    evf, pairs, eva, pairs_a = {}, [], {}, []
    for src, target, pl, tag in ((g6, evf, pairs, "t6"), (g6a, eva, pairs_a, "t6abs")):
        for point, _, _ in _paper_cells(TABLE6):
            idx = _idx(src, point)
            th = f"Tx3 = {point['Tx3']:g}, Tp1 = {point['Tp1']:g}"
            for case in (fas, "NF"):
                k = f"{tag}.pfa.{case}.{point['Tx3']:g}.{point['Tp1']:g}"
                target[k] = _q(
                    k, f"P_FA ({case}) at {th}", _iv(src.false_alarm[case].rate("sample"), idx)
                )
            pl.append(
                (
                    th,
                    f"{tag}.pfa.{fas}.{point['Tx3']:g}.{point['Tp1']:g}",
                    f"{tag}.pfa.NF.{point['Tx3']:g}.{point['Tp1']:g}",
                )
            )
    claims.append(
        Claim(
            f"C{n}",
            "Rx3 is highly affected by F2: with F2 = +5 in the FAS, P_FA is high at Table 6's "
            "thresholds",
            "§4.3, Table 6",
            "table6",
            Exceeds(tuple(pairs), what=f"per-sample P_FA under {fas} > under NF"),
            evf,
            (Variant("|Rx3|", Exceeds(tuple(pairs_a), what="P_FA(F2) > P_FA(NF)"), eva),),
        )
    )
    n += 1
    # DH2 at F2=+2 and F4=+60
    for label, fig in (("F2=+2", "Figure 12"), ("F4=+60", "Figure 13")):
        g, ga = _grid(study.dh2, label), _grid(study.dh2_abs, label)
        key = f"dh2.{label}"
        ev, cells = _point_cells(_rec_or_best(g, "sample", acc), f"{key}.sample", "per sample")
        variants = []
        for name, grid_, rate in (
            ("DH2 per run", g, "run"),
            ("DH2 with |Rx3|, per sample", ga, "sample"),
            ("DH2 with |Rx3|, per run", ga, "run"),
        ):
            k = f"{key}.{name.replace(' ', '_')}"
            vev, vc = _point_cells(_rec_or_best(grid_, rate, acc), k, name)
            variants.append(Variant(name, ReachesRegion(vc), vev))
        claims.append(
            Claim(
                f"C{n}",
                f"DH2 detects {label} easily (P_D > 0.9 at P_FA < 0.1 somewhere on its grid)",
                f"§4.3, {fig}",
                "dh2",
                ReachesRegion(cells),
                ev,
                tuple(variants),
            )
        )
        n += 1
    # K3 under a negative F2 bias (positive) and under F4 (negative)
    ks = study.k3_sign
    i4, jk = dm.faults.index("F4"), dm.residuals.index("K3")
    zero = Quantity("zero", "0", 0.0)
    ev = {
        "k3.F2neg.z_rr": Quantity("k3.F2neg.z_rr", "z_rr of K3 under F2=-5", ks["z_rr"]),
        "k3.F4.z_rr": Quantity("k3.F4.z_rr", "z_rr of K3 under F4=+100", float(dm.z_rr[i4, jk])),
        "zero": zero,
    }
    zmin = dm.rule.z_rr_min
    claims.append(
        Claim(
            f"C{n}",
            "Under a negative F2 bias the K_SD estimate decreases (K3 goes positive), while F4 "
            "raises K_SD (K3 negative): K3's sign can tell F2 < 0 from F4",
            "§4.3, Figures 10, 11",
            "k3",
            Exceeds(
                (
                    ("K3 z_rr under F2=−5 vs 0", "k3.F2neg.z_rr", "zero"),
                    ("0 vs K3 z_rr under F4=+100", "zero", "k3.F4.z_rr"),
                ),
                margin=zmin,
                what="K3 shifts by the D-matrix's significance (z_rr), + under F2 < 0, − under F4",
            ),
            ev,
        )
    )
    n += 1
    sc = _system_claim(study, n)
    if sc is not None:
        claims.append(sc)
    return tuple(claims)


# --- figures: drawn after the page is laid out, in worker processes ---------------------------

_JOBS: list[tuple[str, Callable[[], Any], Path]] = []  # what a forked drawing worker reads


def _draw_one(i: int) -> str:
    fig_id, make, out = _JOBS[i]
    fig = make()
    save_figure(fig[0] if isinstance(fig, tuple) else fig, out, fig_id, "")
    return fig_id


def _draw_early(n: int) -> None:
    # a forked child: Ctrl-C is the parent's to handle (it terminates this process), and a
    # failure is reported by the exit code alone: the sink then draws these figures itself,
    # where any error reaches the user as one line
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        _deterministic_matplotlib()
        for i in range(n):
            _draw_one(i)
    except BaseException:
        os._exit(1)


class EarlyFigures:
    """Figures drawn by one forked process while the study goes on (Figures 3, 4, 10, 11 are
    ready after the study's second stage and are a third of the drawing): :meth:`start` forks
    it, the report's figure sink :meth:`take` s the files when it draws the others.

    The child writes into a private folder of the report folder (``.early-figures-<pid>``),
    whose files are moved into ``figures/`` only once all are there; :meth:`discard` ends the
    child and removes the folder (a failed study leaves nothing of it). Where the platform
    does not fork, or ``workers`` is 1, nothing is drawn early.
    """

    def __init__(self, out_dir: str | Path, workers: int = 2):
        self.out = Path(out_dir)
        self.workers = int(workers)
        self.proc: Any = None
        self.ids: tuple[str, ...] = ()
        self.tmp: Path | None = None

    def start(self, jobs: Sequence[tuple[str, Callable[[], Any], str]]) -> None:
        """Fork the process drawing ``jobs`` ((figure id, how to draw it, caption))."""
        global _JOBS
        if self.workers < 2 or "fork" not in multiprocessing.get_all_start_methods():
            return
        self.tmp = self.out / f".early-figures-{os.getpid()}"
        _JOBS = [(fid, make, self.tmp) for fid, make, _ in jobs]
        try:
            self.proc = multiprocessing.get_context("fork").Process(
                target=_draw_early, args=(len(_JOBS),), daemon=True
            )
            self.proc.start()
        finally:
            _JOBS = []
        self.ids = tuple(fid for fid, _, _ in jobs)

    def take(self) -> set[str]:
        """Wait for the child; move its files into ``figures/``; the ids it drew (none if it
        failed: the sink then draws them itself)."""
        done: set[str] = set()
        if self.proc is None or self.tmp is None:
            return done
        self.proc.join()
        src = self.tmp / "figures"
        files = [src / f"{fid}.{ext}" for fid in self.ids for ext in ("png", "svg")]
        if self.proc.exitcode == 0 and all(f.is_file() for f in files):
            dst = self.out / "figures"
            dst.mkdir(parents=True, exist_ok=True)
            for f in files:
                os.replace(f, dst / f.name)
            done = set(self.ids)
        self.discard()
        return done

    def discard(self) -> None:
        """End the child if it still runs and remove its folder."""
        if self.proc is not None:
            if self.proc.is_alive():
                self.proc.terminate()
            self.proc.join()
            self.proc = None
        if self.tmp is not None:
            shutil.rmtree(self.tmp, ignore_errors=True)
            self.tmp = None


class _FigureSink:
    """The report's figures: :meth:`add` records how to draw one and returns its page block;
    :meth:`draw` draws them all, in ``workers`` forked processes where the platform forks (each
    figure is a pure function of the study, so the files are the same bits either way)."""

    def __init__(self, out: Path):
        self.out = out
        self.jobs: list[tuple[str, Callable[[], Any]]] = []

    def add(self, make: Callable[[], Any], fig_id: str, caption: str) -> Figure:
        self.jobs.append((fig_id, make))
        return Figure(fig_id, caption, f"figures/{fig_id}.png", f"figures/{fig_id}.svg")

    def draw(self, workers: int = 1, early: EarlyFigures | None = None) -> None:
        """Draw every figure not drawn by ``early`` (those are taken from it)."""
        global _JOBS
        skip = set(early.ids) if early is not None else set()
        self._draw([(f, m) for f, m in self.jobs if f not in skip], workers)
        if early is not None:
            done = early.take()
            self._draw([(f, m) for f, m in self.jobs if f in skip and f not in done], workers)

    def _draw(self, jobs: list[tuple[str, Callable[[], Any]]], workers: int) -> None:
        global _JOBS
        _JOBS = [(fid, make, self.out) for fid, make in jobs]
        try:
            n = min(int(workers), len(_JOBS))
            if n > 1 and "fork" in multiprocessing.get_all_start_methods():
                # fork: the workers inherit the study and the matplotlib settings, nothing is
                # pickled but the index; the largest figures (the residual grids) come first
                with multiprocessing.get_context("fork").Pool(n) as pool:
                    for _ in pool.imap_unordered(_draw_one, range(len(_JOBS)), chunksize=1):
                        pass
            else:
                for i in range(len(_JOBS)):
                    _draw_one(i)
        finally:
            _JOBS = []


# --- sections ------------------------------------------------------------------------------------


def _deterministic_matplotlib() -> None:
    import matplotlib

    matplotlib.use("Agg")
    # SVG element ids from a fixed salt, and no dates: the same numbers give the same files
    matplotlib.rcParams["svg.hashsalt"] = "ehafdi-paper"
    matplotlib.rcParams["svg.fonttype"] = "none"


def _scenario_section(study: Any) -> Section:
    from ehafdi.scenario import FAULTS

    sc = study.scenario
    sensors = {"F1": sc.sensors.sigma_x_m, "F2": sc.sensors.sigma_P_mm, "F3": sc.sensors.sigma_i_cm}
    paper_noise = {"F1": "(0, 0.05)", "F2": "(0, 2)", "F3": "(0, 0.032)"}
    paper_range = {
        "F1": "0 – 5 V",
        "F2": "0 – 208 ksc",
        "F3": "0 – 10 mA",
        "F4": "800 kgm/deg",
        "F5": "7000 kg/sq.cm",
    }
    nominal = {"F4": sc.plant.K_SD, "F5": sc.plant.beta}
    rows = []
    for code, info in FAULTS.items():
        mags = info.magnitudes
        ours_noise = f"(0, {sensors[code]:g})" if code in sensors else "NA"
        ours_nom = f"{nominal[code]:g} {info.unit}" if code in nominal else "–"
        rows.append(
            (
                Cell(code, code, "head"),
                f"{info.variable} ({info.description})",
                paper_range[code],
                ours_nom,
                paper_noise.get(code, "NA"),
                Cell(ours_noise, sensors.get(code)),
                f"{mags[0]:g} … {mags[-1]:g} ({mags[1] - mags[0]:g}) {info.unit}",
            )
        )
    t1 = Table(
        "table1",
        "Table 1: the faults; the paper's ranges and noise beside the scenario's",
        (
            "FC",
            "faulty variable",
            "range / nominal (paper)",
            "nominal (ours)",
            "noise (μ, σ) (paper)",
            "noise (μ, σ) (ours)",
            "magnitudes (Table 1)",
        ),
        tuple(rows),
        note=(
            f"Faults ramp from t = {sc.faults.onset:g} s to full size at {sc.faults.full:g} s; "
            f"the steady window is [{sc.timing.steady_start:g} s, {sc.timing.t_end:g} s)."
        ),
    )
    est = {e["estimator"]: e for e in study.dh1.estimators}
    rows = [
        ("seed", sc.monte_carlo.seed),
        ("runs per ROC case", study.runs),
        ("runs per D-matrix case", study.dmatrix_runs),
        ("plant step dt [s]", sc.timing.dt),
        ("integrator", sc.timing.integrator),
        ("estimator rate [Hz]", sc.timing.output_rate),
        ("run length [s]", sc.timing.t_end),
        ("fault onset → full [s]", f"{sc.faults.onset:g} → {sc.faults.full:g}"),
        ("process noise q", ", ".join(f"{q:g}" for q in sc.process_noise.q)),
    ]
    for name in sorted(est):
        cfg = est[name]["config"]
        keys = ("q_c", "tau_K", "tau_beta", "substeps", "mode")
        rows.append(
            (
                f"{name} tuning",
                "; ".join(f"{k} = {_short(cfg[k])}" for k in keys if k in cfg),
            )
        )
    t_sc = Table(
        "scenario",
        "The scenario and the estimators' tunings",
        ("setting", "value"),
        tuple((Cell(k, k, "head"), _cell_any(v)) for k, v in rows),
        note="The full scenario (every field) and every tuning are in report.json (meta).",
    )
    return Section("scenario", "Table 1 and the scenario", (t1, t_sc), "§3.1, Table 1")


def _short(v: Any) -> str:
    if isinstance(v, list | tuple):
        return "[" + ", ".join(f"{x:g}" if isinstance(x, float) else str(x) for x in v) + "]"
    return f"{v:g}" if isinstance(v, float) else str(v)


def _cell_any(v: Any) -> Cell:
    if isinstance(v, bool):
        return Cell(str(v), str(v))
    if isinstance(v, int | float):
        return Cell(f"{v:g}", v)
    return Cell(str(v), str(v))


_FIGURE_NAMES = {"fig3": "Figure 3", "fig4": "Figure 4", "fig10": "Figure 10", "fig11": "Figure 11"}


def residual_figure_jobs(figures: Sequence[Any]) -> list[tuple[str, Callable[[], Any], str]]:
    """Figures 3, 4, 10, 11 of the study's ``figures`` (``ResidualFigure``): (figure id, how to
    draw it, caption) each; the report's section and :class:`EarlyFigures` draw the same."""
    from ehafdi.reports.paper_figures import decimation, residual_grid_figure

    names = _FIGURE_NAMES
    jobs = []
    for f in figures:
        mark = "" if f.in_table1 else " (the paper's magnitude, beyond Table 1's range)"
        k = decimation(f.study.fault.n_samples)
        make = partial(
            residual_grid_figure, f.study, f"{names[f.key]}: {f.case.label}, run {f.study.runs[0]}"
        )
        every = f"every {k}th sample drawn; " if k > 1 else ""
        cap = (
            f"{names[f.key]}: effect of {f.case.label}{mark} on the residuals of E1 (top), E2 "
            f"and E3, run {f.study.runs[0]} (red: the fault, grey: NF on the same run; shaded: "
            f"the fault's ramp; dashed: start of the steady window; {every}seed "
            f"{f.study.seed})."
        )
        jobs.append((f.key, make, cap))
    return jobs


def _residuals_section(study: Any, out: _FigureSink) -> Section:
    blocks: list[Any] = []
    names = _FIGURE_NAMES
    for key, make, cap in residual_figure_jobs(study.figures):
        blocks.append(out.add(make, key, cap))
    # the largest shifts in each figure, in NF σ (one run: a picture, not a statistic)
    rows = []
    for f in study.figures:
        top = sorted(f.study.stats, key=lambda s: -abs(s.effect))[:4]
        rows.append(
            (
                Cell(f"{names[f.key]}: {f.case.label}", f.case.label, "head"),
                ", ".join(f"{s.name} {_sig(s.effect, 2)}" for s in top),
            )
        )
    blocks.insert(
        0,
        Table(
            "residual-shifts",
            "The four largest steady-window shifts per figure, in NF standard deviations (one run)",
            ("figure", "residual shift / σ_NF"),
            tuple(rows),
        ),
    )
    return Section(
        "residuals", "Residuals under faults", tuple(blocks), "§3.1, Figures 3, 4, 10, 11"
    )


def _dmatrix_section(study: Any) -> Section:
    from ehafdi.analysis.dmatrix import PAPER_RESIDUALS, PAPER_TABLE2, agreement

    dms = study.dmatrix
    dm = dms.dmatrix
    agree, total, diff = agreement(dm, PAPER_TABLE2, PAPER_RESIDUALS)
    res = list(dm.residuals)
    rows = []
    for i, f in enumerate(dm.faults):
        cells = [Cell(dm.cases[i], f, "head")]
        prow = PAPER_TABLE2.get(f)
        for j, r in enumerate(res):
            ours = int(dm.matrix[i, j])
            p = None
            if prow is not None and r in PAPER_RESIDUALS:
                p = int(prow[PAPER_RESIDUALS.index(r)])
            if p is None:
                cells.append(Cell(str(ours), ours))
            else:
                cells.append(Cell(f"{ours} ({p})", ours, "differ" if ours != p else ""))
        rows.append(tuple(cells))
    t2 = Table(
        "table2",
        'Table 2: our D-matrix, each cell "ours (paper)"; differing cells marked',
        ("FC", *res),
        tuple(rows),
        note=f"Rule: {dm.rule.describe()}. {dm.n_runs} runs per case, window "
        f"[{dm.window[0]:g} s, {dm.window[1]:g} s).",
    )
    eff = []
    for i, f in enumerate(dm.faults):
        for j, r in enumerate(res):
            prow = PAPER_TABLE2.get(f)
            p = int(prow[PAPER_RESIDUALS.index(r)]) if prow and r in PAPER_RESIDUALS else None
            eff.append(
                (
                    f,
                    r,
                    int(dm.matrix[i, j]),
                    "" if p is None else p,
                    float(dm.delta[i, j]),
                    float(dm.z_rr[i, j]),
                    float(dm.z_ps[i, j]),
                    float(dm.p_detect[i, j]),
                    float(dm.auc[i, j]),
                )
            )
    t_eff = Table(
        "dmatrix-effects",
        "Effect sizes of every cell",
        ("fault", "residual", "ours", "paper", "Δ", "z_rr", "z_ps", "P_D (window mean)", "AUC"),
        tuple(
            (
                Cell(e[0], e[0], "head"),
                e[1],
                e[2],
                Cell(str(e[3]), e[3] if e[3] != "" else None),
                Cell(_sig(e[4]), e[4]),
                Cell(_sig(e[5]), e[5]),
                Cell(_sig(e[6]), e[6]),
                e[7],
                e[8],
            )
            for e in eff
        ),
        fold=True,
    )
    blocks: list[Any] = [
        Text(
            f"**Agreement with Table 2: {agree} of {total} cells.** "
            + (
                "Non-isolable groups (identical rows): "
                + "; ".join("{" + ", ".join(g) + "}" for g in dm.non_isolable)
                if dm.non_isolable
                else "No two fault rows are identical, so every fault is isolable here "
                "(the paper: {F2, F4})."
            )
        ),
        t2,
    ]
    # the rows, as the paper's structural statements
    items = []
    for i, f in enumerate(dm.faults[:-1]):
        on = [r for j, r in enumerate(res) if dm.matrix[i, j]]
        prow = PAPER_TABLE2.get(f)
        pon = [r for r in res if prow and r in PAPER_RESIDUALS and prow[PAPER_RESIDUALS.index(r)]]
        same = "as Table 2" if on == pon else f"Table 2: {', '.join(pon) or 'none'}"
        items.append(f"**{dm.cases[i]}** moves {', '.join(on) or 'no residual'} ({same}).")
    nf_i = dm.faults.index("NF")
    items.append(
        f"**NF** row: {int(dm.matrix[nf_i].sum())} of {len(res)} cells set; largest |z_rr| "
        f"{_sig(float(np.max(np.abs(dm.z_rr[nf_i]))))}, largest |z_ps| "
        f"{_sig(float(np.max(np.abs(dm.z_ps[nf_i]))))} (the reference block against NF)."
    )
    blocks.append(Bullets(tuple(items)))
    if diff:
        expl = []
        for f, r, o, p in diff:
            text = CELL_EXPLANATIONS.get((f, r, o, p))
            i, j = dm.faults.index(f), dm.residuals.index(r)
            head = (
                f"**{f} → {r}: ours {o} (Δ {_sig(float(dm.delta[i, j]))}, z_rr "
                f"{_sig(float(dm.z_rr[i, j]))}, z_ps {_sig(float(dm.z_ps[i, j]))}), paper {p}.**"
            )
            expl.append(f"{head} {_fill(text, dm) if text else 'No explanation recorded.'}")
        blocks += [Text("Each differing cell, physically:"), Bullets(tuple(expl))]
    blocks.append(t_eff)
    return Section("dmatrix", "The D-matrix", tuple(blocks), "§4.1, Table 2")


def _logic_section(study: Any) -> Section:
    from ehafdi.reports.dmatrix import PAPER_TABLE3

    dm = study.dmatrix.dmatrix
    ours = _dm_quantities(dm)
    faults = tuple(f for f in dm.faults if f != "NF")
    from ehafdi.analysis.dmatrix import PAPER_RESIDUALS, PAPER_TABLE2

    paper_q = {
        f"dm.{f}.{r}": Quantity(f"dm.{f}.{r}", "", float(v))
        for f, row in PAPER_TABLE2.items()
        for r, v in zip(PAPER_RESIDUALS, row, strict=True)
    }
    derived_paper = {g.label: g for g in study.paper_logic.groups}
    derived_ours = {g.label: g for g in study.dmatrix.logic.groups}
    rows = []
    for group, rule in PAPER_TABLE3.items():
        lits = tuple((x.lstrip("¬"), x.startswith("¬")) for x in rule.split("·"))
        members = tuple(g.strip() for g in group.split(" or "))
        chk = IsolatesGroup(lits, members, faults)
        on_p = chk.check(paper_q).detail
        try:
            on_o = chk.check(ours).detail
        except Exception:  # a residual our D-matrix lacks
            on_o = "–"
        dp = derived_paper.get(group)
        alt_p = ", ".join(str(r) for r in dp.rules[1:4]) if dp and len(dp.rules) > 1 else "–"
        do = [derived_ours[f] for f in members if f in derived_ours]
        do_txt = "; ".join(
            f"{g.label}: {g.best}" if g.best else f"{g.label}: {g.reason}" for g in do
        )
        rows.append(
            (
                Cell(group, group, "head"),
                rule,
                on_p,
                on_o,
                str(dp.best) if dp and dp.best else "–",
                alt_p,
                do_txt or "–",
            )
        )
    t3 = Table(
        "table3",
        "Table 3 beside the logic derived from Table 2 and from our D-matrix",
        (
            "FC",
            "Table 3 (paper)",
            "on Table 2",
            "on our D-matrix",
            "minimal from Table 2",
            "alternatives",
            "minimal from ours",
        ),
        tuple(rows),
        note="¬R: R must stay quiet (the paper's overbar). A minimal rule is a shortest "
        "conjunction true on the group's signature and false on every other row and on NF; ties "
        "go to the larger AUC sum (ours) or to residual order (Table 2 has no AUCs).",
    )
    items = []
    for g in study.dmatrix.logic.groups:
        alts = ", ".join(str(r) for r in g.rules[1:5])
        items.append(
            f"**{g.label}**: {g.best if g.best else g.reason}"
            + (f" (alternatives: {alts})" if alts else "")
        )
    return Section(
        "logic",
        "Isolation logic",
        (
            t3,
            Text("The logic derived from our D-matrix, with alternatives:"),
            Bullets(tuple(items)),
        ),
        "§4.2, Table 3",
    )


def _single_section(study: Any, out: _FigureSink) -> Section:
    from ehafdi.reports.paper_figures import residual_roc_figure

    rr = study.residual_rocs
    rows = []
    for lab in rr["Rx3"].auc:
        a3, a1 = float(rr["Rx3"].auc[lab]), float(rr["Rx1"].auc[lab])
        rows.append((Cell(lab, lab, "head"), a3, a1, "Rx3" if a3 > a1 else "Rx1"))
    t = Table(
        "auc",
        "Per-sample AUC of the single-residual ROCs (R > T against NF)",
        ("F1", "AUC Rx3", "AUC Rx1", "more sensitive"),
        tuple(rows),
        note=f"{rr['Rx3'].runs} runs per case; window [{rr['Rx3'].windows['sample'][0]:g} s, "
        f"{rr['Rx3'].windows['sample'][1]:g} s).",
    )
    figs = [
        out.add(
            partial(residual_roc_figure, rr[r], f"ROC of {r} > T against NF, per sample"),
            f"fig{n}",
            f"Figure {n}: ROC of {r} at F1 = "
            f"{', '.join(lab.split('=')[1] for lab in rr[r].auc)} V (per sample; thresholds "
            "along the lines).",
        )
        for n, r in ((5, "Rx3"), (6, "Rx1"))
    ]
    return Section("single", "Single-residual ROCs", (t, *figs), "§4.3, Figures 5, 6")


def _paper_table(
    tid: str,
    title: str,
    grid: Any,
    table: Mapping[tuple[float, float], tuple[float, float]],
    spread: float,
    fas: str | None = None,
    extra: Sequence[tuple[str, Any, str]] = (),
) -> Table:
    """Paper cell beside ours (per sample with intervals, agree?, per run) at its thresholds."""
    rows = []
    for (tx, tp), (ppd, ppfa) in table.items():
        idx = _idx(grid, {"Tx3": tx, "Tp1": tp})
        pd = _iv(grid.pd("sample"), idx)
        src = grid.pfa("sample") if fas is None else grid.false_alarm[fas].rate("sample")
        pfa = _iv(src, idx)
        ok = all(lo - spread <= p <= hi + spread for p, (_, lo, hi) in ((ppd, pd), (ppfa, pfa)))
        rpd = _iv(grid.pd("run"), idx)
        rsrc = grid.pfa("run") if fas is None else grid.false_alarm[fas].rate("run")
        rpfa = _iv(rsrc, idx)
        row = [
            Cell(f"{tx:g}", tx, "head"),
            Cell(f"{tp:g}", tp, "head"),
            Cell(f"{ppd:g}, {ppfa:g}", f"{ppd}, {ppfa}"),
            Cell(_civ(pd), pd[0]),
            Cell(_civ(pfa), pfa[0]),
            Cell("yes" if ok else "no", "yes" if ok else "no", "ok" if ok else "bad"),
            Cell(f"{fmt(rpd[0])}, {fmt(rpfa[0])}", f"{rpd[0]}, {rpfa[0]}"),
        ]
        for _, g2, case in extra:
            i2 = _idx(g2, {"Tx3": tx, "Tp1": tp})
            row.append(Cell(_civ(_iv(g2.false_alarm[case].rate("sample"), i2)), None))
        rows.append(tuple(row))
    fas_lab = f" ({fas})" if fas else ""
    header = [
        "Tx3",
        "Tp1",
        "paper (P_D, P_FA)",
        "ours P_D per sample [95 %]",
        f"ours P_FA{fas_lab} per sample [95 %]",
        f"agree (±{spread:g})",
        "ours per run (P_D, P_FA)",
    ]
    header += [h for h, _, _ in extra]
    return Table(tid, title, tuple(header), tuple(rows))


def _hyp_name(path: str) -> str:
    """``hypotheses/dh1.hyp`` (``hypotheses/systems/paper.toml``) for a shipped file, else the
    path as given."""
    parts = Path(path).parts
    if "hypotheses" in parts[:-1]:
        i = len(parts) - 1 - parts[::-1].index("hypotheses")
        return "/".join(parts[i:])
    return str(path)


def _rec_line(name: str, grid: Any, rate: str, acc: Any) -> str:
    rec = grid.recommend(rate, acc)
    best = rec or grid.best(rate, acc)
    if best is None:
        return f"{name}, {grid.target}, {rate}: no grid point with P_FA < {acc.pfa_max:g}."
    th = ", ".join(f"{k} = {v:g}" for k, v in best.thresholds.items())
    word = "recommended" if rec else f"no acceptable point; best with P_FA < {acc.pfa_max:g}"
    delay = ""
    d = grid.detection.delays
    if rate == "run" and d is not None and rec is not None:
        med = float(d.median[best.index])
        p90 = float(d.p90[best.index])
        if math.isfinite(med):
            delay = f", delay median {med:.2f} s, p90 {p90:.2f} s"
    return (
        f"{name}, {grid.target}, {rate}: {word} `{best.paper_label()}` — {th}: P_D "
        f"{fmt(best.pd)} [{fmt(best.pd_lo)}, {fmt(best.pd_hi)}], P_FA {fmt(best.pfa)} "
        f"[{fmt(best.pfa_lo)}, {fmt(best.pfa_hi)}]{delay}."
    )


def _dh1_section(study: Any, out: _FigureSink) -> Section:
    from ehafdi.reports.paper_claims import MC_SPREAD
    from ehafdi.reports.paper_figures import joint_roc_figure

    dh1, acc = study.dh1, study.dh1.acceptance
    blocks: list[Any] = [
        Text(
            f"`{_hyp_name(dh1.path)}`: `{dh1.expression}`; {dh1.runs} runs per case, FAS "
            f"{{{', '.join(c.label for c in dh1.fas)}}}. Per sample: the fraction of the window "
            f"[{dh1.windows['sample'][0]:g} s, {dh1.windows['sample'][1]:g} s) on which DH1 "
            "holds, averaged over runs (the paper's reading), with a t-interval over runs. Per "
            f"run: at least one alarm in [{dh1.windows['run'][0]:g} s, "
            f"{dh1.windows['run'][1]:g} s), with a Wilson interval."
        )
    ]
    for tid, tab, lab, n in (("table4", TABLE4, "F1=+0.07", 4), ("table5", TABLE5, "F1=+0.09", 5)):
        g = _grid(dh1, lab)
        blocks.append(
            _paper_table(
                tid, f"Table {n}: DH1 at {lab} V, at the paper's thresholds", g, tab, MC_SPREAD
            )
        )
    items = []
    for g in dh1.grids:
        for rate in ("sample", "run"):
            items.append(_rec_line("DH1", g, rate, acc))
        c = dh1.ceilings.get(g.target)
        if c is not None:
            items.append(
                f"DH1, {g.target}: white-Gaussian ceiling of consec({c.residual} > T, {c.n}) at "
                f"the measured shift {_sig(c.shift)} V and NF σ {_sig(c.sigma)} V "
                f"({c.shift / c.sigma:.2f} σ): P_D ≤ {fmt(float(c.pd(0.1)))} at P_FA = 0.1 "
                "per sample."
            )
    for g in study.dh1_mean.grids:
        items.append(_rec_line("DH1_mean (variant: mean(Rx3, 30))", g, "sample", acc))
    blocks += [
        Text(f"Over the whole `.hyp` grid (acceptable: {acc.describe()}):"),
        Bullets(tuple(items)),
    ]
    cols = sorted({k[1] for k in (*TABLE4, *TABLE5)})
    for rate, tag in (("sample", "per sample"), ("run", "per run")):
        blocks.append(
            out.add(
                partial(joint_roc_figure, dh1, rate, columns=cols),
                f"dh1-{rate}",
                f"Figures 7 and 8: DH1's joint ROC at F1 = +0.07 and +0.09 V, {tag} (one line "
                "per Tp1 of Tables 4 and 5, and the starred point's).",
            )
        )
    blocks.append(
        out.add(
            partial(joint_roc_figure, study.dh1_mean, "sample", columns=cols),
            "dh1-mean-sample",
            "DH1_mean (variant: mean(Rx3, 30) > Tx3), per sample.",
        )
    )
    return Section("dh1", "DH1: Tables 4 and 5, Figures 7 and 8", tuple(blocks), "§4.3")


def _table6_section(study: Any, out: _FigureSink) -> Section:
    from ehafdi.reports.paper_claims import MC_SPREAD
    from ehafdi.reports.paper_figures import joint_roc_figure

    fas = TABLE6_FAS.label
    g6, g6a = study.table6.grids[0], study.table6_abs.grids[0]
    t6 = _paper_table(
        "table6",
        f"Table 6: DH1 at F1 = +0.09 V with {fas} in the FAS, at the paper's thresholds",
        g6,
        TABLE6,
        MC_SPREAD,
        fas=fas,
        extra=(
            ("ours P_FA (NF) per sample", g6, "NF"),
            ("|Rx3|: P_FA (F2=+5)", g6a, fas),
            ("|Rx3|: P_FA (NF)", g6a, "NF"),
        ),
    )
    text = Text(
        f"The paper's Table 6 has {fas} as the only FAS case; ours shows P_FA under {fas} and "
        "under NF side by side, on the same runs (P_D is the same target runs as Table 5). The "
        "paper's column header reads 'Rp2', DH1 gates on Rp1. The |Rx3| columns are the variant "
        "`consec(abs(Rx3) > Tx3, 2) & abs(mean(Rp1, 30)) < Tp1 & abs(B1) < 200` (not shipped)."
    )
    fig = out.add(
        partial(joint_roc_figure, study.table6, "sample"),
        "fig9",
        f"Figure 9: DH1's joint ROC at F1 = +0.09 V against FAS {{NF, {fas}}} (P_FA: the "
        "maximum over the FAS), per sample, at Table 6's thresholds.",
    )
    return Section("table6", "Table 6 and Figure 9: F2 in the FAS", (text, t6, fig), "§4.3")


def _dh2_section(study: Any, out: _FigureSink) -> Section:
    from ehafdi.reports.paper_figures import joint_roc_figure

    acc = study.dh2.acceptance
    items = []
    for s, name in ((study.dh2, "DH2"), (study.dh2_abs, "DH2 with |Rx3|")):
        for g in s.grids:
            for rate in ("sample", "run"):
                items.append(_rec_line(name, g, rate, acc))
    blocks: list[Any] = [
        Text(
            f"`{_hyp_name(study.dh2.path)}`: `{study.dh2.expression}`; the variant "
            f"`{study.dh2_abs.expression}`. {study.dh2.runs} runs per case, FAS {{NF}}."
        ),
        Bullets(tuple(items)),
    ]
    for s, tag, fid in ((study.dh2, "as printed", "dh2"), (study.dh2_abs, "with |Rx3|", "dh2-abs")):
        for rate in ("sample", "run"):
            blocks.append(
                out.add(
                    partial(joint_roc_figure, s, rate),
                    f"{fid}-{rate}",
                    f"Figures 12 and 13: DH2 {tag} at F2 = +2 and F4 = +60, per {rate} (six Tp1 "
                    "lines of the sweep, and the starred point's).",
                )
            )
    return Section("dh2", "DH2: Figures 12 and 13", tuple(blocks), "§4.3, Eq. 4")


# --- the assembled system and the small-fault comparison ------------------------------------


def _iv3(iv: Any) -> tuple[float, float, float]:
    return (float(iv.estimate), float(iv.lo), float(iv.hi))


def _delay_text(d: Any) -> str:
    med, p90 = float(d.median), float(d.p90)
    if not math.isfinite(med):
        return "–"
    return f"{med:.2f} / {p90:.2f} s"


def _own_groups(system: Any) -> tuple[str, ...]:
    """Faults the system gives a group of their own (the ones it claims to isolate)."""
    return tuple(d.group[0] for d in system.detectors if len(d.group) == 1)


def _system_claim(study: Any, n: int) -> Claim | None:
    es = study.system_eval
    if es is None or es.held_out.nf is None:
        return None
    ho = es.held_out
    nf = ho.nf
    ev = {
        "sys.NF.fa": _q(
            "sys.NF.fa",
            f"per-run false-alarm rate of the system under NF ({nf.n_runs} held-out runs)",
            _iv3(nf.detected),
        )
    }
    own = _own_groups(es.system)
    cells = []
    for m in ho.modes:
        if m.is_nominal or m.fault not in own:
            continue
        k = f"sys.{m.label}.correct"
        ev[k] = _q(k, f"correct isolation of {m.label} per run (held-out)", _iv3(m.correct))
        cells.append((m.label, k, "sys.NF.fa"))
    if not cells:
        return None
    return Claim(
        f"C{n}",
        f"Of the five faults, three are isolated ({', '.join(own)}); F2 and F4 only as one "
        "group — by the assembled system, on runs its design never saw",
        "§1, §4.2",
        "system",
        AllReach(tuple(cells), what="correct isolation"),
        ev,
    )


def _system_section(study: Any, out: _FigureSink) -> Section:
    from ehafdi.reports.paper_figures import confusion_figure

    es = study.system_eval
    ho = es.held_out
    sysm = es.system
    first, per = ho.runs
    design = sysm.design
    det_rows = tuple(
        (
            Cell(d.name, d.name, "head"),
            d.label,
            Cell(f"`{d.expression}`", d.expression),
            ", ".join(f"{k} = {v:g}" for k, v in d.thresholds.items()),
        )
        for d in sysm.detectors
    )
    t_det = Table(
        "system-detectors",
        f"The system `{_hyp_name(str(sysm.path or sysm.name))}`: one detector per group",
        ("detector", "group", "hypothesis", "thresholds"),
        det_rows,
        note=(
            (f"Designed by `ehafdi design` on runs {design.describe()}. " if design else "")
            + "A bare `T` is the threshold of the residual beside it (`Rx1 … < T` → Tx1)."
        ),
    )
    cols = ho.columns
    conf_rows = []
    for m in ho.modes:
        row = [Cell(m.label, m.label, "head")]
        right = set(sysm.correct_columns(m.fault)) if not m.is_nominal else {0}
        for i, _ in enumerate(cols):
            v, lo, hi = (float(m.run.estimate[i]), float(m.run.lo[i]), float(m.run.hi[i]))
            mark = "ok" if i in right and v >= 0.5 else ""
            row.append(Cell(f"{fmt(v)} [{fmt(lo, 2)}, {fmt(hi, 2)}]", v, mark))
        conf_rows.append(tuple(row))
    t_conf = Table(
        "system-confusion",
        "Run confusion matrix: the share of runs decided for each group [95 % Wilson]",
        ("mode", *cols),
        tuple(conf_rows),
        note="A run's decision is its first diagnosis other than NF (held for the system's "
        f"persistence, {ho.persistence} sample(s)) in [{ho.windows['window'][0]:g} s, "
        f"{ho.windows['window'][1]:g} s); green: the correct decision.",
    )
    mode_rows = []
    for m in ho.modes:
        d = _iv3(m.detected)
        c = _iv3(m.correct) if m.correct is not None else (math.nan,) * 3
        w = _iv3(m.wrong) if m.wrong is not None else (math.nan,) * 3
        mode_rows.append(
            (
                Cell(m.label, m.label, "head"),
                m.n_runs,
                Cell(_civ(d), d[0]),
                Cell(_civ(c) if m.correct is not None else "–", c[0]),
                Cell(_civ(w) if m.wrong is not None else "–", w[0]),
                Cell(_delay_text(m.delay), float(m.delay.median)),
                Cell(_delay_text(m.t_it) if m.t_it is not None else "–", None),
            )
        )
    t_modes = Table(
        "system-modes",
        "Per mode: detection (false alarm under NF), correct and wrong isolation, delays",
        (
            "mode",
            "runs",
            "P_D (NF: P_FA) per run [95 %]",
            "correct isolation [95 %]",
            "wrong isolation [95 %]",
            "delay to detection, median / p90",
            "delay to permanent correct isolation, median / p90",
        ),
        tuple(mode_rows),
        note="Delays from the fault onset, over the runs where they exist (under NF: to the "
        "false alarm). Intervals: Wilson.",
    )
    # each fault mode's most frequent decision when it is not the correct one
    wrong_items = []
    for m in ho.modes:
        if m.is_nominal:
            continue
        right = set(sysm.correct_columns(m.fault))
        j = int(np.argmax(m.run.estimate))
        if j not in right:
            wrong_items.append(
                f"**{m.label}** is most often decided **{cols[j]}** "
                f"({fmt(float(m.run.estimate[j]))} of its runs; correct isolation "
                f"{fmt(float(m.correct.estimate)) if m.correct is not None else '–'})."
            )
    fah = ho.false_alarms_per_hour or {}
    nf = ho.nf
    blocks: list[Any] = [
        Text(
            f"`{_hyp_name(str(sysm.path or sysm.name))}` evaluated as a whole "
            "(`ehafdi.study.evaluate.evaluate_study`, the code path of `ehafdi evaluate`) on "
            f"**held-out runs {first}–{first + per - 1}** ({per} per mode), disjoint from its "
            f"design runs{' ' + design.describe() if design is not None else ''}. **A reduced "
            "set of modes**: NF and each fault's largest Table 1 magnitude ("
            + ", ".join(m.label for m in ho.modes if not m.is_nominal)
            + "), not NF + 25 cases × 400 runs, which would not fit the report's time budget "
            "(`ehafdi evaluate` computes the full set). These runs share no bank entry with the "
            "rest of the report: its ROC runs start at 0, inside the design block."
        ),
        Text(
            f"**False alarms (NF): {_civ(_iv3(nf.detected))} per run**, i.e. "
            f"{fah.get('estimate', math.nan):.1f} [{fah.get('lo', math.nan):.1f}, "
            f"{fah.get('hi', math.nan):.1f}] per hour of operation."
            + (
                ""
                if es.scenario_matches in (None, True)
                else " **The scenario is not the one the system was designed for** (its "
                "fingerprint differs): the thresholds were chosen on other runs' statistics."
            )
        )
        if nf is not None
        else Text("No NF mode evaluated."),
        t_det,
        t_conf,
        *(
            (Text("Where the system decides wrongly or not at all:"), Bullets(tuple(wrong_items)))
            if wrong_items
            else ()
        ),
        t_modes,
        out.add(
            partial(confusion_figure, ho),
            "system-confusion",
            f"The assembled system's run confusion matrix on held-out runs {first}–"
            f"{first + per - 1} (share of runs per decision; rows: the true mode).",
        ),
    ]
    return Section("system", "The assembled system on held-out runs", tuple(blocks), "§4.2, §5")


def _small_section(study: Any, out: _FigureSink) -> Section:
    from ehafdi.reports.paper_figures import small_faults_figure

    matched = study.matched
    pfa_cap = next(iter(matched.values())).pfa_max  # the study's SMALL_PFA
    studies = study.small_faults
    first = next(iter(studies.values()))
    labels = [g.target for g in first.grids]
    rows, drows = [], []
    for name, mp in matched.items():
        th = ", ".join(f"{k} = {v:g}" for k, v in mp.thresholds.items()) or "none under the cap"
        pfa = (mp.pfa, mp.pfa_lo, mp.pfa_hi)
        row = [Cell(name, name, "head"), th, Cell(_civ(pfa), mp.pfa)]
        drow = [Cell(name, name, "head")]
        for lab in labels:
            p = mp.pd.get(lab, (math.nan,) * 3)
            mark = "ok" if p[0] > 0.9 else ""
            row.append(Cell(_civ(p), p[0], mark))
            d = mp.delay.get(lab, (math.nan, math.nan))
            drow.append(Cell(f"{d[0]:.2f} / {d[1]:.2f} s" if math.isfinite(d[0]) else "–", d[0]))
        rows.append(tuple(row))
        drows.append(tuple(drow))
    t_pd = Table(
        "small-faults-pd",
        f"P_D per run at a matched per-run P_FA ≤ {pfa_cap:g} (NF), one point per detector",
        ("detector", "point", "P_FA per run [95 %]", *(f"P_D {lab}" for lab in labels)),
        tuple(rows),
        note="Intervals: Wilson over runs. Green: P_D > 0.9.",
    )
    t_delay = Table(
        "small-faults-delay",
        "Detection delay at the same points: median / p90 from the onset, over detected runs",
        ("detector", *labels),
        tuple(drows),
    )
    hyps = "; ".join(f"{s.name}: `{s.expression}`" for s in studies.values())
    small = [lab for lab in labels if float(lab.split("=")[1]) <= 0.05 + 1e-12]
    blocks = [
        Text(
            f"The paper's DH1 beside two sequential detectors of ours (not the paper's; "
            f"`hypotheses/cusum_f1.hyp`, `hypotheses/glr_f1.hyp`): {hyps}. The same "
            f"{first.runs} runs per case as the rest of the report (runs 0–{first.runs - 1}, "
            "read from the bank entries the ROC stages use). Per run: at least one alarm in "
            f"[{first.windows['run'][0]:g} s, {first.windows['run'][1]:g} s). **The matched "
            f"point**: each detector at its one grid point with per-run P_FA ≤ {pfa_cap:g} "
            f"that maximises P_D summed over the small magnitudes ({', '.join(small)}); ties: "
            "P_D over every magnitude, then the smaller P_FA — one threshold for every "
            "magnitude, as a deployed detector has."
        ),
        t_pd,
        t_delay,
        out.add(
            partial(small_faults_figure, matched, labels),
            "small-faults",
            f"P_D per run (left, 95 % Wilson bars) and median detection delay (right) against "
            f"the F1 magnitude, each detector at its matched point (per-run P_FA ≤ "
            f"{pfa_cap:g}).",
        ),
    ]
    return Section("small", "Small faults: DH1 against CUSUM and GLR", tuple(blocks), "ours")


def _k3_section(study: Any) -> Section:

    dm = study.dmatrix.dmatrix
    ks = study.k3_sign
    i4, i2, jk = dm.faults.index("F4"), dm.faults.index("F2"), dm.residuals.index("K3")
    rows = (
        (Cell(K3_SIGN_CASE.label, K3_SIGN_CASE.label, "head"), ks["delta"], ks["z_rr"]),
        (Cell(dm.cases[i2], dm.cases[i2], "head"), float(dm.delta[i2, jk]), float(dm.z_rr[i2, jk])),
        (Cell(dm.cases[i4], dm.cases[i4], "head"), float(dm.delta[i4, jk]), float(dm.z_rr[i4, jk])),
    )
    t = Table(
        "k3-sign",
        "K3 (nominal − estimated K_SD, E3) over the steady window: Δ against NF, paired by run",
        ("case", "Δ K3", "z_rr"),
        tuple((r[0], Cell(_sig(r[1]), r[1]), Cell(_sig(r[2]), r[2])) for r in rows),
        note=f"{study.dmatrix_runs} runs; F2 = −5 is the mirror of Table 1's largest F2 (outside "
        "its 0 … +5 range). z_rr as in the D-matrix: Δ over the NF run-to-run sd of the window "
        "mean.",
    )
    return Section("k3", "The sign of K3 under F2 and F4", (t,), "§4.3, Figures 10, 11")


def _about_section(meta: Mapping[str, Any]) -> Section:
    rows = [
        ("git commit", meta.get("git_commit") or "not a git checkout"),
        ("scenario fingerprint (SHA-256)", meta["scenario_sha256"][:16] + "…"),
        ("seed / NF reference seed", f"{meta['seed']} / {meta['reference_seed']}"),
    ]
    rows += [(f"runs: {k}", v) for k, v in meta["run_ranges"].items()]
    rows += [(f"version: {k}", v) for k, v in meta["versions"].items()]
    rows += [("machine", meta["machine"])]
    cpu = meta.get("cpu_timings", {})
    rows += [
        (f"time: {k}", f"{v:.1f} s" + (f" ({cpu[k]:.1f} s CPU)" if k in cpu else ""))
        for k, v in meta["timings"].items()
    ]
    rows += [("case-runs computed (not read from the bank)", str(meta["runs_computed"]))]
    t = Table(
        "about",
        "How this report was made",
        ("item", "value"),
        tuple((Cell(k, k, "head"), Cell(str(v), str(v))) for k, v in rows),
    )
    return Section("about", "Provenance", (t,))


def _results(study: Any) -> dict[str, Any]:
    """The headline numbers, in the shape ``ehafdi dmatrix --json`` / ``ehafdi roc --json``
    give them, for a reader (or a test) to set beside those commands."""
    from ehafdi.analysis.dmatrix import PAPER_RESIDUALS, PAPER_TABLE2, agreement

    dm = study.dmatrix.dmatrix
    agree, total, diff = agreement(dm, PAPER_TABLE2, PAPER_RESIDUALS)
    recs: dict[str, Any] = {}
    for g in study.dh1.grids:
        recs[g.target] = {}
        for rate in ("sample", "run"):
            rec = g.recommend(rate, study.dh1.acceptance)
            best = g.best(rate, study.dh1.acceptance)
            recs[g.target][rate] = {
                "recommendation": rec.as_dict() if rec else None,
                "best": best.as_dict() if best else None,
            }
    g6 = study.table6.grids[0]
    cells = []
    for tx, tp in TABLE6:
        idx = _idx(g6, {"Tx3": tx, "Tp1": tp})
        cell: dict[str, Any] = {"Tx3": tx, "Tp1": tp, "paper": list(TABLE6[(tx, tp)])}
        for rate in ("sample", "run"):
            cell[rate] = {
                "pd": _iv(g6.pd(rate), idx),
                "pfa": {c: _iv(r.rate(rate), idx) for c, r in g6.false_alarm.items()},
            }
        cells.append(cell)
    return {
        "table2": {
            "agreement": agree,
            "compared": total,
            "differing": [list(d) for d in diff],
            "faults": list(dm.faults),
            "residuals": list(dm.residuals),
            "matrix": [[int(v) for v in row] for row in dm.matrix],
            "non_isolable": dm.non_isolable,
        },
        "dh1": recs,
        "table6": {
            "fas": [c.label for c in study.table6.fas],
            "target": g6.target,
            "fas_paper": TABLE6_FAS.label,
            "cells": cells,
        },
        "auc": {r: dict(roc.auc) for r, roc in study.residual_rocs.items()},
        "small_faults": {
            name: {
                "pfa_max": mp.pfa_max,
                "thresholds": dict(mp.thresholds),
                "pfa": [mp.pfa, mp.pfa_lo, mp.pfa_hi],
                "pd": {k: list(v) for k, v in mp.pd.items()},
                "delay_median_p90_s": {k: list(v) for k, v in mp.delay.items()},
                "candidates": mp.candidates,
            }
            for name, mp in study.matched.items()
        },
        "system": None if study.system_eval is None else study.system_eval.as_dict(),
    }


# --- the report ----------------------------------------------------------------------------


def build_report(
    study: Any,
    out_dir: str | Path,
    meta: Mapping[str, Any] | None = None,
    *,
    workers: int = 1,
    early: EarlyFigures | None = None,
) -> Report:
    """Draw the figures under ``out_dir`` (in ``workers`` processes; those ``early`` drew are
    taken from it) and return the report of ``study``."""
    _deterministic_matplotlib()
    out = _FigureSink(Path(out_dir))
    meta = dict(meta) if meta is not None else dict(study.meta)
    meta.setdefault("results", _results(study))
    claims = build_claims(study)
    sc = study.scenario
    verdicts: dict[str, int] = {}
    for c in claims:
        v = c.assess().verdict.value
        verdicts[v] = verdicts.get(v, 0) + 1
    summary = ", ".join(f"{n} {v}" for v, n in verdicts.items())
    sections = (
        _scenario_section(study),
        _residuals_section(study, out),
        _dmatrix_section(study),
        _logic_section(study),
        _single_section(study, out),
        _dh1_section(study, out),
        _table6_section(study, out),
        _dh2_section(study, out),
        _k3_section(study),
        *((_small_section(study, out),) if study.matched else ()),
        *((_system_section(study, out),) if study.system_eval is not None else ()),
        _about_section(meta),
    )
    lead = (
        "“Improved Fault Detection and Isolation of Small Faults using Multiple Residual "
        "Generators and Complex Detection Hypotheses: Case Study of an Electro-Hydraulic "
        "Aerospace Actuator”, recomputed by ehafdi: the paper's tables and figures beside ours, "
        "and each of its claims with a verdict computed from the numbers of this run.",
        f"Scenario seed {sc.monte_carlo.seed}; {study.runs} runs per ROC case, "
        f"{study.dmatrix_runs} per D-matrix case. **{len(claims)} claims: {summary}.**",
    )
    out.draw(workers, early)
    return Report("The paper, reproduced by ehafdi", lead, claims, VERDICT_RULE, sections, meta)


def check_out_dir(out_dir: str | Path, *, force: bool = False) -> tuple[Path, list[str]]:
    """Check that a report may be written to ``out_dir``; returns it and the previous report's
    files (from its ``report.json``) that this one may replace.

    Raises
    ------
    ConfigError
        ``out_dir`` is a file, cannot be created or written, or holds files that are not a
        previous report's (unless ``force``: then they are kept, and only the report's own files
        are written over).
    """
    out = Path(out_dir)
    if "\0" in str(out):
        raise ConfigError(f"--out {str(out)!r}: holds a NUL character; expected a folder path")
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: exists and is not a folder; expected a folder")
    previous: list[str] = []
    if out.is_dir():
        manifest = out / "report.json"
        if manifest.is_file():
            try:
                previous = list(json.loads(manifest.read_text())[MANIFEST_KEY])
            except (OSError, ValueError, KeyError, TypeError):
                previous = []
        ours = set(previous) | {"report.json"}
        others = []
        for p in sorted(out.rglob("*")):
            if p.is_file():
                rel = p.relative_to(out).as_posix()
                if rel not in ours and not rel.startswith(".early-figures-"):  # EarlyFigures
                    others.append(rel)
        if others and not force:
            more = f" and {len(others) - 3} more" if len(others) > 3 else ""
            raise ConfigError(
                f"--out {out}: holds files this report did not write ({', '.join(others[:3])}"
                f"{more}); expected an empty or new folder, or a previous report's (--force "
                "writes the report beside them and deletes nothing)"
            )
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".ehafdi-write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise ConfigError(
            f"--out {out}: cannot write there ({exc.strerror or exc}); expected a writable folder"
        ) from None
    return out, previous


def write_paper_report(
    study: Any,
    out_dir: str | Path,
    *,
    force: bool = False,
    meta: Mapping[str, Any] | None = None,
    workers: int = 1,
    early: EarlyFigures | None = None,
) -> tuple[Report, list[str]]:
    """Build the report of ``study`` into ``out_dir`` (figures drawn in ``workers`` processes,
    and taken from ``early`` for those it drew); returns it and the files written.

    A previous report's files that this one no longer writes are removed (only those listed in
    its ``report.json``); nothing else in the folder is touched.
    """
    out, previous = check_out_dir(out_dir, force=force)
    report = build_report(study, out, meta, workers=workers, early=early)
    files = write_report(report, out)
    for rel in set(previous) - set(files):
        p = out / rel
        if p.is_file() and ".." not in Path(rel).parts:
            p.unlink()
    return report, files
