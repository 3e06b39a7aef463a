"""``ehafdi design``: the paper's method end to end, with no hand step.

D-matrix → isolation logic → one detection hypothesis per isolable group (the logic's literals as
window tests, as ``ehafdi logic --write-hyp`` writes them, or the user's own ``.hyp`` files for the
groups they name) → each hypothesis's ROC on the design runs → thresholds chosen as
notes/fdi-system-evaluation.md §5 says (the budget split across detectors, on the upper
confidence bound of P_FA) → a :class:`~ehafdi.system.System` with an account of every choice.

The design runs are ``0 .. runs-1`` (the ROC's runs); ``ehafdi evaluate`` measures the system on
a disjoint block by default.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ehafdi.analysis.intervals import Interval
from ehafdi.errors import ConfigError
from ehafdi.scenario import FAULTS, NF, FaultCase
from ehafdi.system import (
    Choice,
    DesignRuns,
    Detector,
    System,
    choose_point,
    group_label,
    split_budget,
    system_to_toml,
)

if TYPE_CHECKING:
    from ehafdi.session import Session

__all__ = ["DesignOptions", "DesignStudy", "DetectorDesign", "design_study", "write_system"]

RATES = ("run", "sample")


@dataclass(frozen=True)
class DesignOptions:
    """What ``ehafdi design`` may set.

    Attributes
    ----------
    budget
        The system's false-alarm budget (per run over [onset, t_end), or per sample).
    rate
        ``"run"`` (P_D within ``deadline``, P_FA over the whole window) or ``"sample"``.
    deadline
        Per-run detection deadline after the onset [s] (default: to the end of the run).
    magnitudes
        ``"table1"`` (every Table 1 magnitude of each group's faults) or fault → magnitudes;
        the smallest is the magnitude of interest, the others break ties.
    hyps
        The user's ``.hyp`` files (paths or loaded ``HypFile``), one per group they name (the
        group is the file's ``targets``); groups they leave out get the isolation logic's rule.
    runs
        Design runs (default ``scenario.monte_carlo.runs``).
    split
        How the budget is shared (``"equal"``).
    level
        Confidence level.
    name
        The system's name.
    dmatrix_runs
        Runs of the D-matrix (default that study's 20); unused when the hyps cover every fault.
    persistence
        The system's persistence setting (samples).
    """

    budget: float = 0.05
    rate: str = "run"
    deadline: float | None = None
    magnitudes: str | Mapping[str, Sequence[float]] = "table1"
    hyps: Sequence[Any] = ()
    runs: int | None = None
    split: str = "equal"
    level: float = 0.95
    name: str = "design"
    dmatrix_runs: int | None = None
    persistence: int = 1


@dataclass(frozen=True, eq=False)
class DetectorDesign:
    """How one detector was made.

    Attributes
    ----------
    name, group
        The detector and its fault group.
    expression
        Its hypothesis.
    source
        ``"FILE.hyp"`` (the user's) or ``"isolation logic: RULE"``.
    hyp_path
        The user's ``.hyp`` path (``None`` for a rule from the logic).
    choice
        The §5 choice on its grid (``choice.index`` is ``None`` when no point fits its share).
    cases
        The magnitudes its P_D was computed at (ascending within each fault).
    roc
        Its ROC study on the design runs (P_FA over the whole window).
    pd
        Case label → the P_D the choice used (within the deadline, when one is given).
    """

    name: str
    group: tuple[str, ...]
    expression: str
    source: str
    hyp_path: str | None
    choice: Choice
    cases: tuple[FaultCase, ...]
    roc: Any = None
    pd: Mapping[str, Interval] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "group": group_label(self.group),
            "expression": self.expression,
            "source": self.source,
            "choice": self.choice.as_dict(),
            "reason": self.choice.reason(),
        }


@dataclass(frozen=True, eq=False)
class DesignStudy:
    """Everything ``ehafdi design`` reports.

    Attributes
    ----------
    system
        The designed system (detectors whose share admitted a point).
    detectors
        The account of every detector, chosen or not.
    uncovered
        Group label → why it has no detector (no isolating rule, or no admissible point).
    logic
        The isolation logic study (``None`` when the user's hyps cover every fault).
    options
        The options used (with the defaults filled in).
    runs
        Design runs ``(first, count)``.
    timings
        Seconds per stage (``"logic"``, ``"roc"``).
    """

    system: System
    detectors: tuple[DetectorDesign, ...]
    uncovered: Mapping[str, str]
    logic: Any
    options: DesignOptions
    runs: tuple[int, int]
    scenario_fingerprint: str
    timings: dict[str, float] = field(default_factory=dict)

    def toml(self, out_dir: str | Path | None = None) -> str:
        """The system file's text, each detector preceded by the account of its choice."""
        comments = {}
        for d in self.detectors:
            c = d.choice
            if c.index is None:
                continue
            lines = [f"{d.name}: {d.source}", c.reason()]
            lines.append(
                f"P_FA {c.pfa:.4f} [{c.pfa_lo:.4f}, {c.pfa_hi:.4f}] on design runs "
                f"{self.runs[0]}-{self.runs[0] + self.runs[1] - 1}"
            )
            lines += [
                f"P_D {lab}: {e:.3f} [{lo:.3f}, {hi:.3f}]" for lab, (e, lo, hi) in c.pd.items()
            ]
            comments[d.name] = lines
        o = self.options
        header = [
            f"designed by `ehafdi design`: budget {o.budget:g} per {o.rate}, split {o.split}, "
            f"{self.runs[1]} design runs",
        ]
        header += [f"no detector for {g}: {why}" for g, why in self.uncovered.items()]
        return system_to_toml(self.system, out_dir, comments, header)

    def as_dict(self) -> dict[str, Any]:
        o = self.options
        return {
            "system": self.system.name,
            "budget": o.budget,
            "rate": o.rate,
            "split": o.split,
            "deadline": o.deadline,
            "level": o.level,
            "design_runs": {"first": self.runs[0], "last": self.runs[0] + self.runs[1] - 1},
            "scenario": self.scenario_fingerprint,
            "detectors": [d.as_dict() for d in self.detectors],
            "uncovered": dict(self.uncovered),
            "logic": None if self.logic is None else self.logic.to_json(),
            "timings": dict(self.timings),
        }


def _magnitudes(
    spec: str | Mapping[str, Sequence[float]], group: Sequence[str], session: Session
) -> list[FaultCase]:
    """The group's target cases, ascending by size within each fault."""
    out = []
    for f in group:
        if isinstance(spec, str):
            if spec != "table1":
                raise ConfigError(
                    f"magnitudes {spec!r}: expected 'table1' or fault → magnitudes",
                    param="magnitudes",
                )
            mags = FAULTS[f].magnitudes
        else:
            mags = spec.get(f, FAULTS[f].magnitudes)
        for m in sorted(mags, key=abs):
            out.append(session.fault(FaultCase(f, float(m)), "magnitudes"))
    return out


def _load(hyp: Any) -> Any:
    if isinstance(hyp, str | Path):
        from ehafdi.hypotheses import load_hyp

        return load_hyp(hyp)
    return hyp


def _rank_arrays(
    cases: Sequence[FaultCase],
    pd: Mapping[str, Interval],
    group: Sequence[str],
    admissible: np.ndarray,
    target: float = 0.9,
) -> tuple[list[np.ndarray], str]:
    """Ranking keys and the magnitude of interest they start from.

    At each magnitude rank (ascending size within each fault) the key is the smallest P_D over
    the group's faults. The magnitude of interest is the smallest rank at which some admissible
    point reaches ``target`` on the lower bound of that smallest P_D (the smallest magnitude the
    detector can be made to detect within its share), else the largest rank; the keys go from it
    upwards, then downwards from the rank below it.
    """
    by_fault = {f: [c for c in cases if c.fault == f] for f in group}
    depth = max(len(v) for v in by_fault.values())
    est, low, labels = [], [], []
    for i in range(depth):
        at = [v[i] for v in by_fault.values() if i < len(v)]
        est.append(np.minimum.reduce([pd[c.label].estimate for c in at]))
        low.append(np.minimum.reduce([pd[c.label].lo for c in at]))
        labels.append(at[0].label if len(at) == 1 else "/".join(c.label for c in at))
    reach = [bool(np.any(lo[admissible] >= target)) for lo in low]
    start = reach.index(True) if any(reach) else depth - 1
    order = [*range(start, depth), *range(start - 1, -1, -1)]
    return [est[i] for i in order], labels[start]


def design_study(session: Session, options: DesignOptions | None = None) -> DesignStudy:
    """Design an FDI system on the session's scenario (the paper's method, end to end).

    Parameters
    ----------
    session
        Scenario, registry, bank, executor, progress.
    options
        :class:`DesignOptions`.

    Raises
    ------
    ConfigError, HypothesisError
        A bad budget, rate, deadline, magnitude or run count; two hyps for one fault; a
        hypothesis that does not check against the registered residuals.
    """
    o = options or DesignOptions()
    sc = session.scenario
    if o.rate not in RATES:
        raise ConfigError(f"rate {o.rate!r}: expected one of {', '.join(RATES)}", param="rate")
    runs = o.runs if o.runs is not None else sc.monte_carlo.runs
    if isinstance(runs, bool) or not isinstance(runs, int) or runs < 2:
        raise ConfigError(f"runs {runs!r}: expected an integer >= 2", param="runs")
    onset, t_end = sc.faults.onset, sc.timing.t_end
    if o.deadline is not None and not (
        math.isfinite(o.deadline) and 0 < o.deadline and onset + o.deadline <= t_end + 1e-12
    ):
        raise ConfigError(
            f"deadline {o.deadline:g} s: expected a duration > 0 that ends by the end of the "
            f"run ({t_end - onset:g} s after the onset)",
            param="deadline",
        )
    if not isinstance(o.persistence, int) or o.persistence < 1:
        raise ConfigError(f"persistence {o.persistence!r}: expected an integer >= 1")
    # validate the budget and the split before any work
    split_budget(o.budget, ["x"], o.split)

    # --- the detectors' hypotheses ----------------------------------------------------------
    residuals = list(session.registry.residual_names())
    plans: list[tuple[str, tuple[str, ...], Any, str, str | None]] = []
    covered: dict[str, str] = {}
    for h in o.hyps:
        hf = _load(h)
        group = tuple(sorted(hf.targets, key=list(FAULTS).index))
        for f in group:
            if f in covered:
                raise ConfigError(
                    f"hyps: {f} is targeted by {covered[f]} and by {hf.path or hf.name}; "
                    "give one hypothesis per fault group",
                    param="hyps",
                )
            covered[f] = str(hf.path or hf.name)
        hf.compile(residuals)  # check names now, before any simulation
        plans.append((hf.name, group, hf, str(hf.path or hf.name), hf.path))
    uncovered: dict[str, str] = {}
    logic = None
    timings = {"logic": 0.0, "residuals": 0.0, "roc": 0.0}
    if any(f not in covered for f in FAULTS):
        from ehafdi.hypotheses import parse_hyp
        from ehafdi.reports.dmatrix import hyp_skeleton

        t0 = time.perf_counter()
        logic = session.logic(runs=o.dmatrix_runs)
        timings["logic"] = time.perf_counter() - t0
        spread = logic.dmatrix.nf_spread if logic.dmatrix is not None else {}
        for g in logic.logic.groups:
            faults = tuple(g.faults)
            if all(f in covered for f in faults):
                continue
            if any(f in covered for f in faults):
                uncovered[group_label(faults)] = (
                    "the D-matrix groups these faults, and a given hyp covers only some of them"
                )
                continue
            if g.best is None:
                uncovered[group_label(faults)] = f"no isolating rule ({g.reason})"
                continue
            text = hyp_skeleton(g, spread)
            hf = parse_hyp(text, None)
            plans.append((hf.name, faults, hf, f"isolation logic: {g.best}", None))

    n_det = len(plans)
    if n_det == 0:
        raise ConfigError("no fault group has a detector: nothing to design")
    shares = split_budget(o.budget, [p[0] for p in plans], o.split)

    # --- every detector's residuals, in one bank call ---------------------------------------
    # before the first ROC, with an empty time window (nothing is read back): the bank runs
    # one task per chunk for the cases of all detectors (the plant and the filters' pre-onset
    # prefix shared among them), where one call per detector simulated NF and the sensor-bias
    # plant once per detector and left the workers idle during each detector's sweeps
    from ehafdi.bank import Request

    cases_of = [_magnitudes(o.magnitudes, group, session) for _, group, _, _, _ in plans]
    compiled_of = [hf.compile(residuals) for _, _, hf, _, _ in plans]
    ahead = []
    for compiled, cases in zip(compiled_of, cases_of, strict=True):
        wanted = list(compiled.residuals)
        ests = [cls(sc) for cls in session.registry.for_residuals(wanted)]
        ahead += [
            Request(sc, c, runs, ests, residuals=wanted, samples=slice(0, 0)) for c in [NF, *cases]
        ]
    t0 = time.perf_counter()
    session.compute(ahead)
    timings["residuals"] = time.perf_counter() - t0

    # --- each detector's ROC on the design runs and its §5 choice ------------------------------
    designs: list[DetectorDesign] = []
    detectors: list[Detector] = []
    for (name, group, hf, source, path), cases, compiled in zip(
        plans, cases_of, compiled_of, strict=True
    ):
        t0 = time.perf_counter()
        roc = session.roc(hf, faults=tuple(cases), fas=(NF,), runs=runs, level=o.level)
        grids = {g.target: g for g in roc.grids}
        pd = {c.label: grids[c.label].pd(o.rate) for c in cases}
        if o.rate == "run" and o.deadline is not None:
            # P_D within the deadline; P_FA stays over the whole window (the system's budget)
            late = session.roc(
                hf, faults=tuple(cases), fas=(NF,), runs=runs, level=o.level, deadline=o.deadline
            )
            pd = {g.target: g.pd("run") for g in late.grids}
        timings["roc"] += time.perf_counter() - t0
        pfa = roc.grids[0].pfa(o.rate)
        rank, focus = _rank_arrays(cases, pd, group, np.asarray(pfa.hi) <= shares[name])
        choice = choose_point(
            roc.grids[0].axes,
            roc.grids[0].values,
            pd,
            pfa,
            shares[name],
            rank=rank,
            focus=focus,
            # per run, many points tie at P_FA 0 and saturated P_D: prefer the most margin
            tie=[roc.grids[0].pfa("sample").estimate] if o.rate == "run" else [],
        )
        designs.append(
            DetectorDesign(name, group, hf.expression, source, path, choice, tuple(cases), roc, pd)
        )
        if choice.index is None:
            uncovered[group_label(group)] = choice.reason()
            continue
        detectors.append(
            Detector(
                name=name,
                group=group,
                thresholds={t: choice.thresholds[t] for t in compiled.thresholds},
                hypothesis=compiled,
                hyp=path,
                note=None if path else source,
                hyp_file=None if path is None else str(Path(path).resolve()),
            )
        )
    if not detectors:
        raise ConfigError(
            f"no detector has a grid point with P_FA upper bound within its share of the "
            f"budget {o.budget:g}; raise the budget or widen the sweeps",
            param="budget",
        )
    settings: dict[str, Any] = {"budget": float(o.budget), "rate": o.rate, "split": o.split}
    if o.deadline is not None:
        settings["deadline"] = float(o.deadline)
    settings["level"] = float(o.level)
    if not isinstance(o.magnitudes, str):
        settings["magnitudes"] = {k: [float(m) for m in v] for k, v in o.magnitudes.items()}
    else:
        settings["magnitudes"] = o.magnitudes
    system = System(
        name=o.name,
        detectors=tuple(detectors),
        persistence=o.persistence,
        scenario=sc.fingerprint(),
        design=DesignRuns(0, runs, settings),
    )
    return DesignStudy(
        system=system,
        detectors=tuple(designs),
        uncovered=uncovered,
        logic=logic,
        options=o,
        runs=(0, runs),
        scenario_fingerprint=sc.fingerprint(),
        timings=timings,
    )


def write_system(study: DesignStudy, path: str | Path) -> Path:
    """Write the designed system file to ``path``, atomically, after reading it back.

    The text is parsed and checked (against the residuals its detectors use) before anything is
    written; it goes to a temporary file beside ``path`` that replaces ``path`` only when
    complete, so a failure leaves no half-written file.

    Raises
    ------
    ConfigError
        The folder does not exist or cannot be written.
    """
    import os
    import tempfile

    from ehafdi.system import system_from_toml

    p = Path(path)
    if not p.parent.is_dir():
        raise ConfigError(f"out {p}: the folder {p.parent} does not exist", param="out")
    text = study.toml(p.parent)
    system_from_toml(text, str(p), study.system.residuals, p.parent)  # what we write reads back
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", dir=p.parent)
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                fh.write(text)
            os.replace(tmp, p)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    except OSError as exc:
        raise ConfigError(f"out {p}: cannot write ({exc.strerror})", param="out") from None
    return p
