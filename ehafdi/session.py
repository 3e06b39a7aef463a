"""The composition root: one :class:`Session` holds what every study needs.

A session holds a scenario, the estimator registry, the residual bank (cache directory, storage,
chunk size), the executor (local worker processes or a Dask scheduler) and one progress callback
(:class:`ehafdi.progress.Progress`). Every study is a method of it and reads its Monte Carlo runs
through the bank, so a repeated study (``residuals`` included) is read from the cache::

    from ehafdi import Session

    with Session(cache_dir="cache", jobs=2) as s:
        sim = s.simulate("F1=0.09", runs=2)             # plant measurements (not cached)
        res = s.residuals("F1=0.09", runs=8)            # ResidualStudy (fault vs NF, same runs)
        dm = s.dmatrix(runs=20)                         # DMatrixStudy (Table 2 + logic)
        logic = s.logic(runs=20)                        # LogicStudy (Table 3, .hyp skeletons)
        roc = s.roc("hypotheses/dh1.hyp", runs=400)     # RocStudy (joint ROC of a hypothesis)
        one = s.residual_roc("Rx3", ["F1=0.07"], runs=100)  # ResidualRoc (one residual > T)

Public API (stable; other packages build on it)
-----------------------------------------------
``Session(scenario=None, *, registry=None, plugin_dirs=(), cache_dir=None, storage=None,
chunk_runs=8, bank=None, jobs=None, scheduler=None, executor=None, progress=None,
max_memory=None)``

Attributes: ``scenario``, ``registry`` (loaded on first use), ``bank`` (made on first use),
``progress``, ``jobs``, ``scheduler``; ``parallel`` (whether missing chunks run in other
processes). Methods:

* ``with_scenario(scenario)``: a session sharing registry, bank, executor and progress;
  ``with_seed(seed)``: the same with ``monte_carlo.seed`` replaced.
* ``fault(fault, param="fault")``: a :class:`~ehafdi.scenario.FaultCase` validated against the
  scenario (text such as ``"F1=0.09"`` accepted).
* ``estimators(names=None, configs=None)``: estimator instances on the session's scenario.
* ``compute(requests)``: :class:`ehafdi.bank.Request` list → residual SignalSets, through the bank
  on the session's executor (the one entry point studies use to get runs).
* ``simulate(fault="NF", runs=1, *, seed=None)`` → :class:`ehafdi.plant.Simulation`
* ``residuals(fault, runs=1, *, estimators=None, configs=None, seed=None)`` →
  :class:`ehafdi.study.residuals.ResidualStudy`
* ``dmatrix(*, runs=20, faults=None, residuals=None, rule=None)`` →
  :class:`ehafdi.study.dmatrix.DMatrixStudy`
* ``logic(*, paper=False, runs=20, faults=None, residuals=None)`` →
  :class:`ehafdi.study.dmatrix.LogicStudy`
* ``roc(hyp, options=None, **overrides)`` → :class:`ehafdi.study.roc.RocStudy` (``overrides``
  are :class:`ehafdi.study.roc.RocOptions` fields)
* ``residual_roc(residual, faults, *, runs=None, window=None, deadline=None, level=0.95)`` →
  :class:`ehafdi.study.roc.ResidualRoc`
* ``check_memory(nbytes, what, param="runs")``: a :class:`ConfigError` when a study would hold
  more than ``max_memory`` bytes (every study checks its size this way before any work).
* ``close()`` (also on leaving a ``with`` block): shuts down an executor the session made.

A fault is a :class:`~ehafdi.scenario.FaultCase` or its text (``"F1=0.09"``, ``"NF"``). Errors
are :class:`~ehafdi.errors.EhafdiError` subclasses whose :class:`~ehafdi.errors.ConfigError`
names the parameter (``runs``, ``fault``, ``faults``, ...); the CLI maps those names to its flags.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from concurrent.futures import Executor
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ehafdi.errors import ConfigError
from ehafdi.progress import Progress, silent
from ehafdi.scenario import NF, FaultCase, Scenario

if TYPE_CHECKING:
    from ehafdi.bank import Request, ResidualBank
    from ehafdi.estimators.base import Estimator, EstimatorConfig
    from ehafdi.estimators.registry import Registry
    from ehafdi.plant import Simulation
    from ehafdi.signals import SignalSet
    from ehafdi.study.dmatrix import DMatrixStudy, LogicStudy
    from ehafdi.study.residuals import ResidualStudy
    from ehafdi.study.roc import ResidualRoc, RocOptions, RocStudy

__all__ = ["Session", "as_fault", "default_max_memory", "human_bytes", "parse_bytes"]


def human_bytes(n: float) -> str:
    """``1536`` → ``"1.5 KiB"`` (binary units)."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if abs(n) < 1024 or unit == "TiB":
            return f"{int(n)} B" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} TiB"  # pragma: no cover (the loop returns)


def parse_bytes(text: str, param: str = "max_memory") -> int:
    """``"64GiB"``, ``"512 MiB"``, ``"2e9"`` → bytes (a ConfigError naming ``param`` otherwise)."""
    import re

    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*([KMGT]i?B?|B)?\s*", text or "")
    if m is None:
        raise ConfigError(
            f"{param} {text[:40]!r}: expected a size such as 64GiB, 512MiB or 2e9 (bytes)",
            param=param,
        )
    scale = {"": 1, "B": 1, "K": 2**10, "M": 2**20, "G": 2**30, "T": 2**40}
    unit = (m.group(2) or "").rstrip("B").rstrip("i") or ""
    value = float(m.group(1)) * scale[unit]
    if not 0 < value < 2**62:
        raise ConfigError(f"{param} {text!r}: expected a size > 0 and < 4 EiB", param=param)
    return int(value)


def default_max_memory() -> int:
    """The memory a study may hold: ``$EHAFDI_MAX_MEMORY`` (``"64GiB"``), else 80 % of the
    memory available now (``MemAvailable`` of ``/proc/meminfo``), else 8 GiB."""
    import os

    env = os.environ.get("EHAFDI_MAX_MEMORY")
    if env:
        return parse_bytes(env, "EHAFDI_MAX_MEMORY")
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    # 80 %: the interpreter, numba and the workers need the rest
                    return int(int(line.split()[1]) * 1024 * 0.8)
    except OSError:
        pass
    return 8 * 2**30


def as_fault(fault: FaultCase | str, scenario: Scenario, param: str = "fault") -> FaultCase:
    """A validated :class:`FaultCase` from a case or its text (``"F1=0.09"``, ``"NF"``).

    Raises
    ------
    ConfigError
        Not a fault case, an unknown code or a magnitude the scenario rejects (naming ``param``).
    """
    from ehafdi.scenario import parse_fault, validate_fault

    if isinstance(fault, str):
        try:
            fault = parse_fault(fault)
        except ConfigError as exc:  # parse_fault's message names "fault"
            if param == "fault":
                raise
            raise ConfigError(f"{param}: {exc}", param=param) from None
    if not isinstance(fault, FaultCase):
        raise ConfigError(
            f"{param} {fault!r}: expected a FaultCase or text such as F1=0.09 or NF", param=param
        )
    try:
        return validate_fault(fault, scenario)
    except ConfigError as exc:
        if param == "fault":
            raise
        text = str(exc)
        text = param + text[len("fault") :] if text.startswith("fault") else f"{param}: {text}"
        raise ConfigError(text, param=param) from None


def _positive_int(value: Any, param: str, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ConfigError(f"{param} {value!r}: expected an integer >= {minimum}", param=param)
    return int(value)


class Session:
    """Scenario, registry, bank, executor and progress: what every study runs on.

    Parameters
    ----------
    scenario
        A :class:`~ehafdi.scenario.Scenario`, a TOML path, or ``None`` (the paper's scenario).
    registry
        An estimator registry; default :func:`ehafdi.estimators.registry.load_registry` of
        ``plugin_dirs`` (loaded on first use).
    plugin_dirs
        Extra plugin directories, when no ``registry`` is given.
    cache_dir, storage, chunk_runs
        The bank's cache root (default ``$EHAFDI_CACHE`` or the user cache), storage dtype
        (``"float64"``/``"float32"``; default ``$EHAFDI_BANK_STORAGE`` or float64) and runs per
        chunk, when no ``bank`` is given.
    bank
        A ready :class:`~ehafdi.bank.ResidualBank` (or an object with its ``residuals_many``).
    jobs
        Local worker processes for missing chunks (default: every core; ``1``: this process).
        A pool is started only when more than one chunk is missing and shut down afterwards.
    scheduler
        A Dask scheduler address (``tcp://host:8786``); contacted when the first study starts.
    executor
        A ready :class:`concurrent.futures.Executor` (the caller shuts it down).
    progress
        ``progress(stage, done, total)`` (:class:`ehafdi.progress.Progress`).
    max_memory
        Bytes a study may hold in memory (default :func:`default_max_memory`); a study whose
        estimate is larger is refused before any work (:meth:`check_memory`).
    """

    def __init__(
        self,
        scenario: Scenario | str | Path | None = None,
        *,
        registry: Registry | None = None,
        plugin_dirs: Sequence[str | Path] = (),
        cache_dir: str | Path | None = None,
        storage: str | None = None,
        chunk_runs: int | None = None,
        bank: ResidualBank | None = None,
        jobs: int | None = None,
        scheduler: str | None = None,
        executor: Executor | None = None,
        progress: Progress | None = None,
        max_memory: int | None = None,
    ) -> None:
        if scenario is None:
            scenario = Scenario()
        elif isinstance(scenario, str | Path):
            from ehafdi.scenario import load_scenario

            scenario = load_scenario(scenario)
        elif not isinstance(scenario, Scenario):
            raise ConfigError(
                f"scenario {scenario!r}: expected a Scenario, a TOML path or None",
                param="scenario",
            )
        if jobs is not None:
            jobs = _positive_int(jobs, "jobs")
        named = (("jobs", jobs), ("scheduler", scheduler), ("executor", executor))
        given = [n for n, v in named if v is not None]
        if len(given) > 1:
            raise ConfigError(
                f"{' and '.join(given)}: give one of jobs, scheduler or executor", param=given[0]
            )
        if bank is not None and (cache_dir is not None or storage is not None or chunk_runs):
            raise ConfigError(
                "bank: give a bank or cache_dir/storage/chunk_runs, not both", param="bank"
            )
        if chunk_runs is not None:
            chunk_runs = _positive_int(chunk_runs, "chunk_runs")
        if max_memory is not None:
            max_memory = _positive_int(max_memory, "max_memory")
        self.scenario: Scenario = scenario
        self.max_memory: int | None = max_memory
        self.jobs = jobs
        self.scheduler = scheduler
        self.progress: Progress = progress if progress is not None else silent
        self._registry = registry
        self._plugin_dirs = tuple(str(p) for p in plugin_dirs)
        self._bank = bank
        self._bank_args = {"cache_dir": cache_dir, "storage": storage, "chunk_runs": chunk_runs}
        self._executor = executor
        self._own_executor: Executor | None = None

    # --- what the session holds -----------------------------------------------------------------
    @property
    def registry(self) -> Registry:
        """The estimator registry (loaded on first use)."""
        if self._registry is None:
            from ehafdi.estimators.registry import load_registry

            self._registry = load_registry(list(self._plugin_dirs))
        return self._registry

    @property
    def bank(self) -> ResidualBank:
        """The residual bank (made on first use)."""
        if self._bank is None:
            from ehafdi.bank import DEFAULT_CHUNK_RUNS, ResidualBank

            a = self._bank_args
            self._bank = ResidualBank(
                a["cache_dir"],
                chunk_runs=a["chunk_runs"] or DEFAULT_CHUNK_RUNS,
                storage=a["storage"],
            )
        return self._bank

    @property
    def parallel(self) -> bool:
        """Whether missing chunks are computed in other processes (a pool, Dask, an executor)."""
        from ehafdi.bank import InlineExecutor, available_cores

        if self._executor is not None:
            return not isinstance(self._executor, InlineExecutor)
        if self.scheduler is not None:
            return True
        jobs = self.jobs if self.jobs is not None else available_cores()
        return jobs > 1

    def executor(self) -> Executor | None:
        """The executor held for the session's life: the one given, or the Dask one (connected
        now, so a bad address fails before any work); ``None`` for local jobs (a pool is made per
        computation, only when more than one chunk is missing)."""
        if self._executor is not None:
            return self._executor
        if self.scheduler is not None:
            if self._own_executor is None:
                from ehafdi.bank import make_executor

                self._own_executor = make_executor(None, self.scheduler)
            return self._own_executor
        return None

    def check_memory(self, nbytes: float, what: str, param: str = "runs") -> None:
        """Refuse a study that would hold ``nbytes`` (an estimate) in memory, before any work.

        Raises
        ------
        ConfigError
            Naming ``param``, the estimate (``what`` says of what) and the limit, and how to
            raise the limit where a big study is meant.
        """
        limit = self.max_memory if self.max_memory is not None else default_max_memory()
        if nbytes > limit:
            raise ConfigError(
                f"{param}: {what} needs about {human_bytes(nbytes)} of memory, more than the "
                f"limit of {human_bytes(limit)}; expected a smaller study, or raise max_memory "
                f"(or $EHAFDI_MAX_MEMORY) where a big study is meant",
                param=param,
            )

    def requests_bytes(self, requests: Sequence[Request]) -> float:
        """Estimated bytes of the residuals ``requests`` return (float64, every run at once)."""
        total = 0.0
        for r in requests:
            n_runs = r.runs if isinstance(r.runs, int) else len(r.runs)
            names = (
                list(r.residuals)
                if r.residuals is not None
                else [n for e in r.estimators for n in type(e).residuals]
            )
            n_out = round(r.scenario.timing.t_end * r.scenario.timing.output_rate)
            if r.samples is not None:  # a time window: only its samples are returned
                n_out = len(range(n_out)[r.samples])
            total += float(n_runs) * max(1, len(names)) * n_out * 8
        return total

    def close(self) -> None:
        """Shut down the executor the session made (a Dask client); the session stays usable."""
        own, self._own_executor = self._own_executor, None
        if own is not None:
            own.shutdown()

    def __enter__(self) -> Session:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __repr__(self) -> str:
        where = self.scheduler or (f"jobs={self.jobs}" if self.jobs else "local")
        return f"Session(seed={self.scenario.monte_carlo.seed}, executor={where})"

    def with_scenario(self, scenario: Scenario) -> Session:
        """A session on ``scenario`` sharing this one's registry, bank, executor and progress."""
        other = object.__new__(Session)
        other.__dict__.update(self.__dict__)
        other.scenario = scenario
        # the executor stays this session's to close; the copy only borrows it
        other._executor = self.executor()
        other._own_executor = None
        # registry and bank are shared (made now if not yet)
        other._registry, other._bank = self.registry, self.bank
        return other

    def with_seed(self, seed: int | None) -> Session:
        """This session with ``monte_carlo.seed`` replaced (itself when ``seed`` is None)."""
        if seed is None:
            return self
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ConfigError(f"seed {seed!r}: expected an integer >= 0", param="seed")
        sc = self.scenario
        return self.with_scenario(
            dataclasses.replace(sc, monte_carlo=dataclasses.replace(sc.monte_carlo, seed=seed))
        )

    def fault(self, fault: FaultCase | str, param: str = "fault") -> FaultCase:
        """``fault`` as a :class:`FaultCase` validated against the scenario."""
        return as_fault(fault, self.scenario, param)

    def estimators(
        self,
        names: Sequence[str] | None = None,
        configs: Mapping[str, EstimatorConfig] | None = None,
    ) -> list[Estimator]:
        """Instances of the estimators ``names`` (default: every registered one) on the scenario.

        Raises
        ------
        PluginError
            An unknown name (listing the known ones), or no estimator registered.
        ConfigError
            ``configs`` names an estimator that is not run.
        """
        from ehafdi.study.residuals import resolve_estimators

        return resolve_estimators(self.registry, self.scenario, names, configs)

    def compute(self, requests: Sequence[Request]) -> list[SignalSet]:
        """The residuals of ``requests``, through the bank on the session's executor.

        Progress is reported as stage ``"residuals"`` (case-runs computed of those missing).
        """
        from ehafdi.bank import make_executor
        from ehafdi.scenario.checks import check_for_residuals

        for sc in {id(r.scenario): r.scenario for r in requests}.values():
            check_for_residuals(sc)
        n_runs = sum(r.runs if isinstance(r.runs, int) else len(r.runs) for r in requests)
        self.check_memory(self.requests_bytes(requests), f"{n_runs} case-runs of residuals")
        ex = self.executor()
        jobs = self.jobs
        return self.bank.residuals_many(
            requests,
            executor=ex,
            progress=self.progress,
            executor_factory=None if ex is not None else (lambda: make_executor(jobs, None)),
        )

    # --- studies --------------------------------------------------------------------------------
    def simulate(
        self, fault: FaultCase | str = NF, runs: int | Sequence[int] = 1, *, seed: int | None = None
    ) -> Simulation:
        """Monte Carlo runs of the plant under ``fault`` (measurements; not cached)."""
        from ehafdi.study.simulate import simulate_study

        return simulate_study(self.with_seed(seed), fault, runs)

    def residuals(
        self,
        fault: FaultCase | str,
        runs: int | Sequence[int] = 1,
        *,
        estimators: Sequence[str] | None = None,
        configs: Mapping[str, EstimatorConfig] | None = None,
        seed: int | None = None,
    ) -> ResidualStudy:
        """The residuals of ``fault`` and of NF on the same runs, with window statistics."""
        from ehafdi.study.residuals import residuals_study

        return residuals_study(
            self.with_seed(seed), fault, runs, estimators=estimators, configs=configs
        )

    def dmatrix(
        self,
        *,
        runs: int | None = None,
        faults: Mapping[str, float] | Sequence[FaultCase | str] | None = None,
        residuals: Sequence[str] | None = None,
        rule: Any = None,
    ) -> DMatrixStudy:
        """The D-matrix (Table 2), its effect sizes, non-isolable groups and isolation logic."""
        from ehafdi.study.dmatrix import dmatrix_study

        return dmatrix_study(self, runs=runs, faults=faults, residuals=residuals, rule=rule)

    def logic(
        self,
        *,
        paper: bool = False,
        runs: int | None = None,
        faults: Mapping[str, float] | Sequence[FaultCase | str] | None = None,
        residuals: Sequence[str] | None = None,
    ) -> LogicStudy:
        """The isolation logic (Table 3) from the simulated D-matrix, or the paper's Table 2."""
        from ehafdi.study.dmatrix import logic_study

        return logic_study(self, paper=paper, runs=runs, faults=faults, residuals=residuals)

    def roc(self, hyp: Any, options: RocOptions | None = None, **overrides: Any) -> RocStudy:
        """Joint ROC of a hypothesis (a ``.hyp`` path or a loaded ``HypFile``) over its grid."""
        from ehafdi.study.roc import roc_of

        return roc_of(self, hyp, options, **overrides)

    def residual_roc(
        self,
        residual: str,
        faults: Sequence[FaultCase | str],
        *,
        runs: int | None = None,
        window: tuple[float, float] | None = None,
        deadline: float | None = None,
        level: float = 0.95,
    ) -> ResidualRoc:
        """The ROC of ``residual > T`` against NF, a curve per fault magnitude."""
        from ehafdi.study.roc import residual_roc_of

        return residual_roc_of(
            self, residual, faults, runs=runs, window=window, deadline=deadline, level=level
        )
