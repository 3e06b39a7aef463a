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
from concurrent.futures import Executor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ehafdi.analysis.dmatrix import (
    PAPER_RESIDUALS,
    DMatrix,
    DMatrixRule,
    compute_dmatrix,
)
from ehafdi.analysis.isolation import IsolationLogic, derive_logic
from ehafdi.errors import ConfigError
from ehafdi.scenario import FAULTS, NF, FaultCase, Scenario

__all__ = [
    "DMATRIX_RUNS",
    "MEAN_WINDOW",
    "DMatrixStudy",
    "fault_cases",
    "reference_seed",
    "run_dmatrix",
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
    overrides: Mapping[str, float] | Sequence[FaultCase] | None = None,
) -> list[FaultCase]:
    """F1..F5 at their largest Table 1 magnitude, with ``overrides`` replacing some magnitudes.

    ``overrides`` maps a fault code to a magnitude (or is a sequence of :class:`FaultCase`).
    """
    mags = {code: info.largest for code, info in FAULTS.items()}
    if overrides:
        items = (
            [(c.fault, c.magnitude) for c in overrides]
            if not isinstance(overrides, Mapping)
            else list(overrides.items())
        )
        for code, mag in items:
            if code is None:
                raise ConfigError("--fault: NF is always the reference row; name a fault F1..F5")
            if code not in FAULTS:
                raise ConfigError(
                    f"--fault {code}: unknown fault code; expected one of {', '.join(FAULTS)}"
                )
            mags[code] = float(mag)
    return [FaultCase(code, mags[code]) for code in FAULTS]


def select_residuals(registry: Any, residuals: Sequence[str] | None) -> list[str]:
    """The residual columns: the paper's ten by default (those registered), else ``residuals``.

    Unknown names raise the registry's :class:`PluginError` (with a close match, if any).
    """
    if residuals:
        names = []
        for r in residuals:
            registry.owner_of(r)  # unknown → one-line PluginError listing the known ones
            if r not in names:
                names.append(r)
        return names
    known = set(registry.residual_names())
    names = [r for r in PAPER_RESIDUALS if r in known]
    if not names:
        raise ConfigError(
            "no residuals to tabulate: none of the paper's residuals is registered; name some "
            "with --residuals"
        )
    return names


def run_dmatrix(
    scenario: Scenario | None = None,
    *,
    runs: int = DMATRIX_RUNS,
    faults: Mapping[str, float] | Sequence[FaultCase] | None = None,
    residuals: Sequence[str] | None = None,
    cache_dir: str | Path | None = None,
    executor: Executor | None = None,
    jobs: int | None = None,
    scheduler: str | None = None,
    registry: Any = None,
    plugin_dirs: Sequence[str] = (),
    rule: DMatrixRule | None = None,
    progress: Any = None,
    chunk_runs: int | None = None,
) -> DMatrixStudy:
    """Compute the D-matrix and the isolation logic of a scenario.

    Parameters
    ----------
    scenario
        The study (default: the paper's scenario).
    runs
        Monte Carlo runs per case (the NF reference block has as many).
    faults
        Magnitudes replacing the largest Table 1 ones, e.g. ``{"F1": 0.09}``.
    residuals
        Residual columns (default: the paper's ten).
    cache_dir
        Bank cache root (default ``$EHAFDI_CACHE`` or the user cache directory).
    executor, jobs, scheduler
        Where missing chunks run: an executor, or one made by
        :func:`ehafdi.bank.make_executor` from ``jobs`` / ``scheduler`` (only if anything is
        missing from the cache; a ``scheduler`` is contacted up front so that a bad address fails
        at once).
    registry, plugin_dirs
        The estimator registry (default :func:`load_registry` with ``plugin_dirs``).
    rule
        The 0/1 rule (default :class:`DMatrixRule`).
    progress
        ``progress(runs_done, runs_total)`` while chunks are computed.
    chunk_runs
        Runs per bank chunk (default :data:`ehafdi.bank.DEFAULT_CHUNK_RUNS`).
    """
    from ehafdi.bank import DEFAULT_CHUNK_RUNS, Request, ResidualBank, make_executor
    from ehafdi.estimators.registry import load_registry
    from ehafdi.scenario import validate_fault

    t_start = time.perf_counter()
    scenario = scenario or Scenario()
    if isinstance(runs, bool) or not isinstance(runs, int | np.integer) or runs < 2:
        raise ConfigError(f"--runs must be an integer >= 2 (a run-to-run spread), got {runs!r}")
    runs = int(runs)
    cases = fault_cases(faults)
    for c in cases:
        validate_fault(c, scenario)
    if registry is None:
        registry = load_registry(plugin_dirs)
    cols = select_residuals(registry, residuals)
    classes = registry.for_residuals(cols)
    estimators = [cls(scenario) for cls in classes]
    produced = [r for e in estimators for r in e.residuals]

    bank = ResidualBank(cache_dir, chunk_runs=chunk_runs or DEFAULT_CHUNK_RUNS)
    ref_sc = replace(
        scenario,
        monte_carlo=replace(scenario.monte_carlo, seed=reference_seed(scenario.monte_carlo.seed)),
    )
    requests = [Request(scenario, NF, runs, estimators)]
    requests += [Request(scenario, c, runs, estimators) for c in cases]
    requests.append(Request(ref_sc, NF, runs, estimators))

    own = None
    if executor is None and scheduler is not None:
        # contacted up front: a bad address fails now, even when the cache is warm
        own = executor = make_executor(jobs, scheduler)
    try:
        # a local pool is made only when a chunk is missing (a warm run starts no processes)
        sets = bank.residuals_many(
            requests,
            executor=executor,
            progress=progress,
            executor_factory=lambda: make_executor(jobs, None),
        )
    finally:
        if own is not None:
            own.shutdown()
    missing = bank.last_runs_computed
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
            "chunks_computed": float(bank.computed_chunks),
            "runs_computed": float(missing),
        },
    )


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
