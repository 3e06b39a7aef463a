"""``ehafdi evaluate``: an assembled FDI system measured on runs its design never saw.

:func:`evaluate_study` reads the system's residuals for NF and every fault case through the
session's bank, on a block of run indices disjoint from the system's design runs (default: from
run 10 000; notes/fdi-system-evaluation.md §2), turns each case's detector decisions into per-run
outcomes (:mod:`ehafdi.system`) and returns the §4 figures as an :class:`EvaluateStudy`.
:func:`check_system` is what ``ehafdi system check`` calls.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Sequence
from concurrent.futures import Executor, Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ehafdi.errors import ConfigError, HypothesisError
from ehafdi.scenario import FAULTS, NF, FaultCase
from ehafdi.system import (
    Evaluation,
    System,
    evaluation,
    load_system,
    mode_outcomes,
    mode_result,
)
from ehafdi.system.diagnosis import RunOutcomes

if TYPE_CHECKING:
    from ehafdi.session import Session

__all__ = [
    "EVALUATION_RUNS_FROM",
    "EvaluateOptions",
    "EvaluateStudy",
    "check_system",
    "evaluate_study",
    "table1_cases",
]

EVALUATION_RUNS_FROM = 10_000
"""First run index of the default evaluation block (design runs start at 0)."""

# case-runs read from the bank at once, over all cases: ~1 GB for 6 residuals of 12 s (and as
# much again for the chunks the bank computes in a block, which it keeps until it assembles)
_BLOCK_CASE_RUNS = 1600


def table1_cases(faults: Sequence[str] | None = None) -> tuple[FaultCase, ...]:
    """Every Table 1 magnitude of ``faults`` (default all five), in Table 1 order."""
    codes = list(FAULTS) if faults is None else list(faults)
    return tuple(FaultCase(f, m) for f in codes for m in FAULTS[f].magnitudes)


def check_system(session: Session, path: str | Path) -> System:
    """Load and check a system file against the session's registered residuals.

    Raises
    ------
    ConfigError, HypothesisError
        Located ``file:line:col``: an unknown residual (naming what the registered estimators
        produce), a threshold without a value, a group naming an unknown fault, a hypothesis that
        does not parse, a malformed file.
    """
    registry = session.registry
    names = list(registry.residual_names())
    try:
        return load_system(path, names)
    except HypothesisError as exc:
        if "unknown residual" not in exc.message:
            raise
        listing = "; ".join(
            f"{info.cls.name} produces {', '.join(info.cls.residuals)}"
            for info in registry.entries()
        )
        raise HypothesisError(
            f"{exc.message}; no registered estimator produces it ({listing or 'none'})",
            exc.span,
            exc.source,
            exc.filename,
        ) from None


@dataclass(frozen=True)
class EvaluateOptions:
    """What ``ehafdi evaluate`` may set; ``None`` means the default.

    Attributes
    ----------
    faults
        Fault cases (default: every Table 1 magnitude of every fault); NF is always evaluated.
    runs
        Runs per case (default ``scenario.monte_carlo.runs``, 400).
    runs_from
        First run index (default :data:`EVALUATION_RUNS_FROM`).
    persistence
        p (samples); default the system's.
    allow_overlap
        Accept runs that overlap the system's design runs (every figure is then labelled
        in-sample); refused otherwise.
    also_in_sample
        Also evaluate on the design runs, to show the optimism of tuning on them.
    level
        Confidence level of every interval.
    """

    faults: tuple[FaultCase, ...] | None = None
    runs: int | None = None
    runs_from: int | None = None
    persistence: int | None = None
    allow_overlap: bool = False
    also_in_sample: bool = False
    level: float = 0.95


@dataclass(frozen=True, eq=False)
class EvaluateStudy:
    """Everything ``ehafdi evaluate`` reports.

    Attributes
    ----------
    system
        The system evaluated.
    held_out
        The figures on the evaluation runs (labelled in-sample if they overlap the design runs).
    in_sample
        The same figures on the design runs (``also_in_sample``), else ``None``.
    cases
        The modes, NF first.
    scenario_fingerprint
        The session's scenario's; ``scenario_matches`` is whether it is the one the system
        states (``None``: the system states none).
    estimators
        Fingerprints of the estimators that produced the residuals.
    timings
        Seconds: ``"residuals"`` (waiting for the bank: plant + estimators, or reading the
        cache), ``"residuals_bank"`` (the bank's own time; the next block of runs is read or
        computed while one is evaluated, so it exceeds the wait) and ``"evaluation"``
        (detectors, diagnosis, outcomes, figures).
    """

    system: System
    held_out: Evaluation
    in_sample: Evaluation | None
    cases: tuple[FaultCase, ...]
    scenario_fingerprint: str
    scenario_matches: bool | None
    estimators: tuple[dict[str, Any], ...]
    timings: dict[str, float] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        doc: dict[str, Any] = {
            "system": self.system.name,
            "path": self.system.path,
            "detectors": [
                {
                    "name": d.name,
                    "group": d.label,
                    "expression": d.expression,
                    "thresholds": dict(d.thresholds),
                    "hyp": d.hyp,
                }
                for d in self.system.detectors
            ],
            "scenario": {
                "fingerprint": self.scenario_fingerprint,
                "system_states": self.system.scenario,
                "matches": self.scenario_matches,
            },
            "held_out": self.held_out.as_dict(),
            "in_sample": None if self.in_sample is None else self.in_sample.as_dict(),
            "estimators": list(self.estimators),
            "timings": dict(self.timings),
        }
        return doc


def _int(value: Any, param: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise ConfigError(f"{param} {value!r}: expected an integer >= {minimum}", param=param)
    return int(value)


class _HeldPool(Executor):
    """The local process pool of ``jobs`` workers, made at the first chunk to compute and kept
    for the whole evaluation: its blocks of runs would otherwise each start (and compile or
    load numba's kernels in) a pool of their own."""

    def __init__(self, jobs: int | None) -> None:
        self._jobs = jobs
        self._pool: Executor | None = None

    def _made(self) -> Executor:
        if self._pool is None:
            from ehafdi.bank import make_executor

            self._pool = make_executor(self._jobs, None)
        return self._pool

    @property
    def same_host(self) -> bool:
        """Whether its workers are processes of this machine (the bank then hands chunks over in
        shared memory: :func:`ehafdi.bank.executors.same_host`). Makes the pool: the bank asks
        only when it is about to submit chunks."""
        from ehafdi.bank.executors import same_host

        return same_host(self._made())

    def submit(self, fn: Any, /, *args: Any, **kwargs: Any) -> Future:
        return self._made().submit(fn, *args, **kwargs)

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=wait, cancel_futures=cancel_futures)


def _compute(session: Session, requests: list[Any], pool: _HeldPool | None) -> list[Any]:
    """``session.compute(requests)``, on ``pool`` when the session has no executor of its own."""
    if pool is None:
        return session.compute(requests)
    from ehafdi.scenario.checks import check_for_residuals

    check_for_residuals(session.scenario)
    n = sum(len(r.runs) for r in requests)
    session.check_memory(session.requests_bytes(requests), f"{n} case-runs of residuals")
    return session.bank.residuals_many(requests, executor=pool, progress=session.progress)


def read_from(system: System, scenario: Any) -> int:
    """The first residual sample the evaluation needs (:func:`~ehafdi.study.roc.
    first_needed_sample` of the steady window and the onset): the earlier start less the
    detectors' lookback and a two-sample margin, or 0 when a detector depends on every earlier
    sample (a CUSUM). The run's samples before it are never read: about half of every run in
    the default scenario."""
    from ehafdi.study.roc import first_needed_sample

    rate = scenario.timing.output_rate
    t = scenario.timing
    return first_needed_sample(
        (t.steady_start, t.t_end), scenario.faults.onset, rate, system.lookback(rate)
    )


def _run_blocks(runs: range, chunk: int, n_cases: int) -> list[range]:
    """``runs`` cut at the bank's chunk boundaries into blocks of about
    :data:`_BLOCK_CASE_RUNS` case-runs over all ``n_cases`` cases: each block's missing chunks
    are computed together (all cases of a chunk in one bank task, the plant's and the filters'
    pre-onset prefix shared), and no chunk is split between two blocks."""
    per = max(1, round(_BLOCK_CASE_RUNS / (chunk * n_cases))) * chunk
    base = -(-runs.start // chunk) * chunk  # the first chunk boundary at or after the start
    edges = [runs.start, *range(base + per, runs.stop, per), runs.stop]
    return [range(a, b) for a, b in itertools.pairwise(edges)]


def _outcomes_of_block(
    system: System,
    cases: Sequence[FaultCase],
    sets: list[Any],
    parts: dict[str, list[RunOutcomes]],
    persistence: int,
    onset: float,
    t_end: float,
    steady0: float,
    cut: int = 0,
) -> float:
    """Each case's per-run outcomes on one block of runs, appended to ``parts[label]``; each
    case's residuals are released (``sets[i] = None``) once used. Returns their sample period."""
    wanted = list(system.residuals)
    dt = 0.0
    for i, case in enumerate(cases):
        sig = sets[i]  # its samples from ``cut`` on (the bank read only those)
        dt = sig.dt
        # W = [onset, t_end): the same samples as ehafdi roc's per-run window; indices made
        # absolute (sample 0 = the run's first), as if the whole run had been read
        window, steady = (
            slice(w.start + cut, w.stop + cut)
            for w in (sig.window(onset, t_end), sig.window(steady0, t_end))
        )
        if window.stop <= window.start or steady.stop <= steady.start:
            raise ConfigError(
                f"the evaluation window [{onset:g} s, {t_end:g} s) or the steady window "
                f"[{steady0:g} s, {t_end:g} s) holds no residual sample"
            )
        # decisions in W read samples from W's start minus the lookback (trailing windows); a
        # detector that depends on every earlier sample (a CUSUM) reads the run from its start
        back = system.lookback(sig.rate)
        lo = 0 if back is None else max(0, min(window.start, steady.start) - back)
        if lo < cut:  # read_from() leaves a margin; reaching this would be a bug
            raise RuntimeError(f"residuals read from sample {cut}, but sample {lo} is needed")
        data = {name: sig[name][:, lo - cut :] for name in wanted}
        parts[case.label].append(
            mode_outcomes(
                system,
                data,
                fault=case.fault,
                window=window,
                steady=steady,
                rate=sig.rate,
                persistence=persistence,
                offset=lo,
                # one thread: the reader fills the next block on the other core meanwhile (and
                # a pool per hypothesis call costs more CPU than it saves on blocks this size)
                threads=1,
            )
        )
        sets[i] = None  # release this case's residuals before the next one
    return dt


def _evaluate_runs(
    session: Session,
    system: System,
    cases: Sequence[FaultCase],
    runs: range,
    estimators: Sequence[Any],
    persistence: int,
    level: float,
    timings: dict[str, float],
    pool: _HeldPool | None = None,
) -> Evaluation:
    from ehafdi.bank import Request

    sc = session.scenario
    onset, t_end, steady0 = sc.faults.onset, sc.timing.t_end, sc.timing.steady_start
    wanted = list(system.residuals)
    parts: dict[str, list[RunOutcomes]] = {c.label: [] for c in cases}
    dt = None
    blocks = _run_blocks(runs, session.bank.chunk_runs, len(cases))
    cut = read_from(system, sc)

    def fetch(block: range) -> tuple[list[Any], float]:
        t0 = time.perf_counter()
        reqs = [
            Request(sc, c, block, estimators, residuals=wanted, samples=slice(cut, None))
            for c in cases
        ]
        return _compute(session, reqs, pool), time.perf_counter() - t0

    # the next block is read (or computed) in a thread while this one is evaluated: reading
    # and checksumming a chunk release the GIL, and one bank call runs at a time
    with ThreadPoolExecutor(1, thread_name_prefix="ehafdi-evaluate") as reader:
        ahead = reader.submit(fetch, blocks[0])
        try:
            for b, block in enumerate(blocks):
                t0 = time.perf_counter()
                sets, t_read = ahead.result()
                if b + 1 < len(blocks):
                    ahead = reader.submit(fetch, blocks[b + 1])
                # the wait for this block's residuals; the bank's own time is t_read
                timings["residuals"] += time.perf_counter() - t0
                timings["residuals_bank"] += t_read
                t0 = time.perf_counter()
                dt = _outcomes_of_block(
                    system, cases, sets, parts, persistence, onset, t_end, steady0, cut
                )
                timings["evaluation"] += time.perf_counter() - t0
                session.progress("evaluate", block.stop - runs.start, len(runs))
                del sets
        except BaseException:
            # stop a block in flight (chunks already written are kept) before the reader is
            # joined: a block being computed would otherwise hold the error back for minutes
            ahead.cancel()
            if pool is not None:
                pool.shutdown(wait=False, cancel_futures=True)
            raise
    t0 = time.perf_counter()
    outcomes = {label: RunOutcomes.concatenate(p) for label, p in parts.items()}
    results = [
        mode_result(
            c.label, c.fault, c.magnitude, outcomes[c.label], system.columns, dt, level=level
        )
        for c in cases
    ]
    ev = evaluation(
        system,
        results,
        runs=(runs.start, len(runs)),
        windows={"window": (onset, t_end), "steady": (steady0, t_end)},
        level=level,
        persistence=persistence,
    )
    timings["evaluation"] += time.perf_counter() - t0
    return ev


def evaluate_study(
    session: Session, system: System | str | Path, options: EvaluateOptions | None = None
) -> EvaluateStudy:
    """Evaluate an FDI system on held-out runs (notes/fdi-system-evaluation.md §2–§4).

    Parameters
    ----------
    session
        Scenario, registry, bank, executor and progress (stages ``"residuals"`` while the bank
        builds, ``"evaluate"`` per block of cases).
    system
        A :class:`~ehafdi.system.System` or a system file path (checked against the session's
        residuals).
    options
        :class:`EvaluateOptions`.

    Raises
    ------
    ConfigError
        Runs overlapping the design runs (without ``allow_overlap``), a magnitude the scenario
        rejects, bad counts; anything :func:`check_system` raises.
    """
    options = options or EvaluateOptions()
    if not isinstance(system, System):
        system = check_system(session, system)
    sc = session.scenario
    runs = _int(options.runs if options.runs is not None else sc.monte_carlo.runs, "runs", 2)
    start = _int(
        options.runs_from if options.runs_from is not None else EVALUATION_RUNS_FROM,
        "runs_from",
        0,
    )
    persistence = _int(
        options.persistence if options.persistence is not None else system.persistence,
        "persistence",
        1,
    )
    if not 0.0 < options.level < 1.0:
        raise ConfigError(f"level {options.level!r}: expected a value in (0, 1)", param="level")
    design = system.design
    if design is not None and design.overlaps(start, runs) and not options.allow_overlap:
        raise ConfigError(
            f"runs_from {start}: evaluation runs {start}–{start + runs - 1} overlap the design "
            f"runs {design.describe()} of {system.path or system.name}; choose runs from "
            f"{design.stop} on, or allow the overlap (every figure is then labelled in-sample)",
            param="runs_from",
        )
    faults = options.faults if options.faults is not None else table1_cases()
    cases: list[FaultCase] = [NF]
    for c in faults:
        c = session.fault(c, "faults")
        if c not in cases:
            cases.append(c)
    registry = session.registry
    classes = registry.for_residuals(system.residuals)
    estimators = [cls(sc) for cls in classes]
    if options.also_in_sample and design is None:
        raise ConfigError(
            f"also_in_sample: {system.path or system.name} states no design runs "
            "(a [design] table with runs_from and runs)",
            param="also_in_sample",
        )
    timings = {"residuals": 0.0, "residuals_bank": 0.0, "evaluation": 0.0}
    # local jobs: one pool for every block of runs (a session's own executor serves as it is)
    pool = _HeldPool(session.jobs) if session.executor() is None and session.jobs != 1 else None
    try:
        held = _evaluate_runs(
            session,
            system,
            cases,
            range(start, start + runs),
            estimators,
            persistence,
            options.level,
            timings,
            pool,
        )
        ins = None
        if options.also_in_sample:
            ins = _evaluate_runs(
                session,
                system,
                cases,
                range(design.runs_from, design.stop),
                estimators,
                persistence,
                options.level,
                timings,
                pool,
            )
    finally:
        if pool is not None:
            pool.shutdown()
    fp = sc.fingerprint()
    return EvaluateStudy(
        system=system,
        held_out=held,
        in_sample=ins,
        cases=tuple(cases),
        scenario_fingerprint=fp,
        scenario_matches=None if system.scenario is None else system.scenario == fp,
        estimators=tuple(e.fingerprint() for e in estimators),
        timings=timings,
    )
