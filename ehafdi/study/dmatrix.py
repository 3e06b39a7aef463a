"""The D-matrix study: scenario → bank (plant + estimators) → D-matrix → isolation logic.

:func:`run_dmatrix` is what ``ehafdi dmatrix`` and ``ehafdi logic`` call. It asks the residual
bank for the NF block, one block per fault case (common random numbers with NF) and an
independent NF reference block (seed :func:`reference_seed`), all in one executor queue, then
computes the statistics of :mod:`ehafdi.analysis.dmatrix` and the rules of
:mod:`ehafdi.analysis.isolation`.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from ehafdi.analysis.dmatrix import (
    DMatrix,
    DMatrixRule,
    compute_dmatrix,
)
from ehafdi.analysis.isolation import IsolationLogic, derive_logic
from ehafdi.errors import ConfigError
from ehafdi.paper import RESIDUALS
from ehafdi.scenario import FAULTS, NF, FaultCase, Scenario

if TYPE_CHECKING:
    from ehafdi.session import Session

__all__ = [
    "DMATRIX_RUNS",
    "MEAN_WINDOW",
    "DMatrixStudy",
    "LogicStudy",
    "dmatrix_study",
    "fault_cases",
    "logic_study",
    "paper_logic",
    "reference_seed",
    "select_residuals",
]

# Default runs per case. With 20 runs: sd_rr is estimated on 19 degrees of freedom (its 95 %
# χ² interval is 0.76–1.46 × the estimate), and a per-run detection probability of 20/20 has
# the 95 % Wilson interval [0.84, 1]. See docs/dmatrix.md ("How many runs").
DMATRIX_RUNS = 20
MEAN_WINDOW = 30  # samples of the moving mean in the .hyp skeletons (the paper's Mean(Rp1, 30))
_REF_SEED_OFFSET = 1_000_003  # NF reference block: another seed, hence independent streams


def reference_seed(seed: int) -> int:
    """Seed of the independent NF reference block (SeedSequence keys differ, so streams do)."""
    return int(seed) + _REF_SEED_OFFSET


@dataclass(frozen=True)
class DMatrixStudy:
    """Everything ``ehafdi dmatrix`` / ``ehafdi logic`` report."""

    dmatrix: DMatrix
    logic: IsolationLogic
    scenario: Scenario
    cases: tuple[FaultCase, ...]
    estimators: tuple[str, ...]
    nf_spread: dict[str, dict[str, float]]  # residual → {"mean", "sigma", "sigma_mean"} in NF
    timings: dict[str, float] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """D-matrix JSON plus the logic, the estimators and the NF spread."""
        out = self.dmatrix.to_json()
        out["estimators"] = list(self.estimators)
        out["magnitudes"] = {c.fault: c.magnitude for c in self.cases}
        out["seed"] = self.scenario.monte_carlo.seed
        out["reference_seed"] = reference_seed(self.scenario.monte_carlo.seed)
        out["logic"] = self.logic.to_json()
        out["nf_spread"] = self.nf_spread
        out["timings"] = dict(self.timings)
        return out


def fault_cases(
    overrides: Mapping[str, float] | Sequence[FaultCase | str] | None = None,
) -> list[FaultCase]:
    """F1..F5 at their largest Table 1 magnitude, with ``overrides`` replacing some magnitudes.

    ``overrides`` maps a fault code to a magnitude, or is a sequence of :class:`FaultCase` or
    their text (``"F1=0.09"``).

    Raises
    ------
    ConfigError
        NF or an unknown code among ``overrides`` (naming the parameter ``faults``).
    """
    from ehafdi.scenario import parse_fault

    mags = {code: info.largest for code, info in FAULTS.items()}
    if overrides:
        if isinstance(overrides, Mapping):
            items = list(overrides.items())
        else:
            cases = [parse_fault(c) if isinstance(c, str) else c for c in overrides]
            items = [(c.fault, c.magnitude) for c in cases]
        for code, mag in items:
            if code is None:
                raise ConfigError(
                    "faults NF: NF is always the reference row; name a fault F1..F5",
                    param="faults",
                )
            if code not in FAULTS:
                raise ConfigError(
                    f"faults {code}: unknown fault code; expected one of {', '.join(FAULTS)}",
                    param="faults",
                )
            mags[code] = float(mag)
    return [FaultCase(code, mags[code]) for code in FAULTS]


def select_residuals(registry: Any, residuals: Sequence[str] | None) -> list[str]:
    """The residual columns: by default every registered residual, the paper's ten first (in
    Table 2's order), then the others (plugins) in registry order; else ``residuals``.

    Unknown names raise the registry's :class:`PluginError` (with a close match, if any).
    """
    if residuals:
        names = []
        for r in residuals:
            registry.owner_of(r)  # unknown → one-line PluginError listing the known ones
            if r not in names:
                names.append(r)
        return names
    registered = list(registry.residual_names())
    known = set(registered)
    names = [r for r in RESIDUALS if r in known]
    names += [r for r in registered if r not in names]
    if not names:
        raise ConfigError(
            "residuals: no residual is registered; expected an estimator plugin or the built-ins",
            param="residuals",
        )
    return names


def dmatrix_study(
    session: Session,
    *,
    runs: int | None = None,
    faults: Mapping[str, float] | Sequence[FaultCase | str] | None = None,
    residuals: Sequence[str] | None = None,
    rule: DMatrixRule | None = None,
) -> DMatrixStudy:
    """Compute the D-matrix and the isolation logic of the session's scenario.

    Parameters
    ----------
    session
        Scenario, registry, bank, executor and progress.
    runs
        Monte Carlo runs per case (default :data:`DMATRIX_RUNS`; the NF reference block has as
        many).
    faults
        Magnitudes replacing the largest Table 1 ones, e.g. ``{"F1": 0.09}`` or ``["F1=0.09"]``.
    residuals
        Residual columns (default: the paper's ten).
    rule
        The 0/1 rule (default :class:`DMatrixRule`).
    """
    from ehafdi.bank import Request
    from ehafdi.scenario import validate_fault

    t_start = time.perf_counter()
    scenario = session.scenario
    runs = DMATRIX_RUNS if runs is None else runs
    if isinstance(runs, bool) or not isinstance(runs, int | np.integer) or runs < 2:
        raise ConfigError(
            f"runs must be an integer >= 2 (a run-to-run spread), got {runs!r}", param="runs"
        )
    runs = int(runs)
    cases = fault_cases(faults)
    for c in cases:
        validate_fault(c, scenario)
    registry = session.registry
    cols = select_residuals(registry, residuals)
    classes = registry.for_residuals(cols)
    estimators = [cls(scenario) for cls in classes]
    produced = [r for e in estimators for r in e.residuals]

    ref_sc = replace(
        scenario,
        monte_carlo=replace(scenario.monte_carlo, seed=reference_seed(scenario.monte_carlo.seed)),
    )
    requests = [Request(scenario, NF, runs, estimators)]
    requests += [Request(scenario, c, runs, estimators) for c in cases]
    requests.append(Request(ref_sc, NF, runs, estimators))
    bank = session.bank
    chunks_before = getattr(bank, "computed_chunks", 0)
    # a local pool is made only when a chunk is missing (a warm run starts no processes)
    sets = session.compute(requests)
    missing = getattr(bank, "last_runs_computed", 0)
    t_built = time.perf_counter()

    idx = [produced.index(r) for r in cols]
    blocks = [s.values[:, idx, :] for s in sets]
    nf, fault_blocks, nf_ref = blocks[0], blocks[1:-1], blocks[-1]
    base = sets[0]
    t_steady = scenario.timing.steady_start
    t_end = base.t0 + base.n_samples * base.dt
    window = base.window(t_steady, t_end)
    dm = compute_dmatrix(
        [c.fault for c in cases],
        fault_blocks,
        nf,
        nf_ref,
        cols,
        window,
        cases=[c.label for c in cases],
        window_s=(t_steady, t_end),
        rule=rule,
    )
    # rules must be false on NF's ideal signature (no residual fires); a 1 in the measured NF row
    # is a false positive of the D-matrix test, shown in the table, not a signature to exclude
    logic = derive_logic(dm.fault_rows, dm.faults[:-1], cols, sensitivity=dm.sensitivity())
    spread = _nf_spread(nf[:, :, window], cols)
    t_done = time.perf_counter()
    session.progress("done", 1, 1)
    return DMatrixStudy(
        dmatrix=dm,
        logic=logic,
        scenario=scenario,
        cases=tuple(cases),
        estimators=tuple(e.name for e in estimators),
        nf_spread=spread,
        timings={
            "build_s": t_built - t_start,
            "analysis_s": t_done - t_built,
            "total_s": t_done - t_start,
            "chunks_computed": float(getattr(bank, "computed_chunks", 0) - chunks_before),
            "runs_computed": float(missing),
        },
    )


@dataclass(frozen=True)
class LogicStudy:
    """Everything ``ehafdi logic`` reports: the isolation logic and where it came from.

    Attributes
    ----------
    logic
        The shortest isolating conjunction per fault group (Table 3).
    source
        ``"simulated D-matrix"`` or ``"paper Table 2"``.
    dmatrix
        The D-matrix study the logic was derived from (``None`` for the paper's Table 2).
    """

    logic: IsolationLogic
    source: str
    dmatrix: DMatrixStudy | None = None

    def to_json(self) -> dict[str, Any]:
        """The logic's JSON with its source (and runs and seed for a simulated D-matrix)."""
        doc: dict[str, Any] = {"source": self.source}
        if self.dmatrix is not None:
            doc["runs"] = self.dmatrix.dmatrix.n_runs
            doc["seed"] = self.dmatrix.scenario.monte_carlo.seed
        doc.update(self.logic.to_json())
        return doc


def paper_logic() -> IsolationLogic:
    """The isolation logic derived from the paper's Table 2 (:data:`ehafdi.paper.TABLE2`)."""
    from ehafdi.paper import RESIDUALS, TABLE2

    faults = [f for f in TABLE2 if f != "NF"]
    m = np.array([TABLE2[f] for f in faults])
    return derive_logic(m, faults, RESIDUALS, nf_row=TABLE2["NF"])


def logic_study(
    session: Session,
    *,
    paper: bool = False,
    runs: int | None = None,
    faults: Mapping[str, float] | Sequence[FaultCase | str] | None = None,
    residuals: Sequence[str] | None = None,
) -> LogicStudy:
    """The isolation logic of the session's simulated D-matrix, or of the paper's Table 2.

    With ``paper=True`` nothing is simulated (``runs``, ``faults``, ``residuals`` are unused).
    """
    if paper:
        return LogicStudy(paper_logic(), "paper Table 2")
    study = dmatrix_study(session, runs=runs, faults=faults, residuals=residuals)
    return LogicStudy(study.logic, "simulated D-matrix", study)


def _nf_spread(w: np.ndarray, cols: Sequence[str]) -> dict[str, dict[str, float]]:
    """NF mean, per-sample σ and σ of the MEAN_WINDOW-sample moving mean, per residual.

    ``w`` is the NF steady-window block (runs, residuals, samples).
    """
    out = {}
    n = MEAN_WINDOW
    for j, r in enumerate(cols):
        x = w[:, j, :]
        c = np.cumsum(x, axis=-1)
        # trailing moving mean, full windows only (as mean(x, n) defines it)
        mm = (c[:, n - 1 :] - np.concatenate([np.zeros((x.shape[0], 1)), c[:, :-n]], axis=1)) / n
        out[r] = {
            "mean": float(x.mean()),
            "sigma": float(x.std(ddof=1)),
            "sigma_mean": float(mm.std(ddof=1)),
        }
    return out
