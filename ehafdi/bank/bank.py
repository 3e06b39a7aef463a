"""The residual bank: Monte Carlo runs (scenario, fault case, run) → residuals, cached on disk.

A request names a scenario, a fault case, the runs and the estimators it needs. The bank splits
the runs into aligned chunks (chunk ``c`` holds runs ``c·chunk_runs .. (c+1)·chunk_runs - 1``),
reads every chunk it already has, and computes the missing ones on an executor: the plant is
simulated once per chunk and only the estimators whose chunk is missing are run on it. Each
estimator's residuals are a separate cache entry, keyed by :func:`entry_key`.

Sensor faults (F1–F3) bias one FDI channel and leave the plant and the other channels
bit-identical (the plant contract: run streams do not depend on the fault case). An estimator
that does not consume the biased channel therefore gives exactly its NF residuals, and the bank
reuses the NF entry for it (:func:`effective_case`) instead of running it again. For the same
reason NF and every sensor-bias case of a chunk share one plant simulation
(:func:`compute_chunks`, with the plant's :func:`~ehafdi.plant.sensors.plant_case` and
:func:`~ehafdi.plant.sensors.sensor_biased`): the bias is added to NF's channel as the plant
kernel adds it, bit for bit.

Progress is reported through the one protocol of :mod:`ehafdi.progress`:
``progress("residuals", case_runs_done, case_runs_total)``.

A warm chunk is read row by row straight into the request's output array and its CRC-32
verified (:meth:`ChunkStore.read_chunk` with a sink); residuals are stored as float64 by
default, or as float32 with ``storage="float32"`` / ``$EHAFDI_BANK_STORAGE`` (half the disk;
see ``tests/bank/test_storage.py`` for what it changes).
"""

from __future__ import annotations

import hashlib
import inspect
import json
import os
from collections.abc import Callable, Sequence
from concurrent.futures import BrokenExecutor, Executor, Future, as_completed
from dataclasses import asdict, dataclass, is_dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from ehafdi.bank.cache import Chunk, ChunkHeader, ChunkStore, resolve_cache_dir
from ehafdi.bank.compute import compute_chunks, plant_group, warm_up
from ehafdi.bank.executors import InlineExecutor
from ehafdi.bank.validate import check_residuals, expected_chunk
from ehafdi.errors import ConfigError, ExecutorError, PluginError
from ehafdi.estimators.base import Estimator
from ehafdi.progress import Progress
from ehafdi.scenario import FAULTS, NF, FaultCase, Scenario
from ehafdi.signals import SignalSet

__all__ = [
    "DEFAULT_CHUNK_RUNS",
    "DEFAULT_STORAGE",
    "STORAGES",
    "Progress",
    "Request",
    "ResidualBank",
    "compute_chunks",
    "effective_case",
    "entry_key",
    "scenario_fingerprint",
    "source_hash",
]

# runs per chunk: one 8-run group of the plant's and of the dual EKF's SIMD lanes (a chunk of
# 10 would cost 16 in both); a 20-run D-matrix case is three chunks (24 runs computed)
DEFAULT_CHUNK_RUNS = 8
BANK_FORMAT = 1  # bump when the meaning of a stored chunk changes
STORAGES = ("float64", "float32")
"""Storage dtypes of a bank's chunks (:class:`ResidualBank` ``storage``, ``$EHAFDI_BANK_STORAGE``)."""
DEFAULT_STORAGE = "float64"  # exact: results bit-identical to the estimators' output

STAGE = "residuals"
"""The stage name the bank reports progress under (``progress(STAGE, done, total)``)."""


@dataclass(frozen=True)
class Request:
    """One batch the bank should deliver: ``runs`` of ``case`` under ``scenario``.

    ``residuals`` (optional) names the residuals wanted, a subset of the estimators'; they come
    back in estimator order, and on a warm bank only their rows are read from disk (an
    estimator none of whose residuals is wanted is dropped). ``None``: all of them.
    """

    scenario: Scenario
    case: FaultCase
    runs: int | range | Sequence[int]
    estimators: Sequence[Estimator]
    residuals: Sequence[str] | None = None


# --- keys -----------------------------------------------------------------------------------------


def _jsonable(obj: Any) -> Any:
    if is_dataclass(obj) and not isinstance(obj, type):
        return {k: _jsonable(v) for k, v in asdict(obj).items()}
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, float):
        return repr(obj)  # exact: repr round-trips every float
    if isinstance(obj, np.generic):
        return _jsonable(obj.item())
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if obj is None or isinstance(obj, str | int | bool):
        return obj
    return repr(obj)


def _digest(obj: Any) -> str:
    return hashlib.sha256(json.dumps(_jsonable(obj), sort_keys=True).encode()).hexdigest()


def scenario_fingerprint(scenario: Scenario) -> dict[str, Any]:
    """Every field of the scenario, as exact JSON-ready values."""
    fp = getattr(scenario, "fingerprint", None)
    if callable(fp):  # a scenario that knows its own fingerprint
        return _jsonable(fp())
    return _jsonable(scenario)


@lru_cache(maxsize=1)
def source_hash() -> str | None:
    """SHA-256 of the package source in a development install (``None`` in an installed wheel).

    A development install is one whose package directory sits next to a ``pyproject.toml``
    (an editable install or a checkout on ``sys.path``); any edit of a ``.py`` or ``.lark``
    file changes the hash and so invalidates the cache.
    """
    pkg = Path(__file__).resolve().parents[1]
    if not (pkg.parent / "pyproject.toml").is_file():
        return None
    h = hashlib.sha256()
    for p in sorted(pkg.rglob("*")):
        if p.suffix in (".py", ".lark") and "__pycache__" not in p.parts:
            h.update(str(p.relative_to(pkg)).encode())
            h.update(b"\0")
            h.update(p.read_bytes())
            h.update(b"\0")
    return h.hexdigest()


@lru_cache(maxsize=1)
def _package_version() -> str:
    """The installed distribution's version (read from its metadata: importing ``ehafdi`` itself
    here would make the bank import every layer above it)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("ehafdi")
    except PackageNotFoundError:  # a checkout on sys.path without an install
        return "0+unknown"


@lru_cache(maxsize=64)
def _file_hash(path: str) -> str:
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError:
        return "unreadable"


def _estimator_fingerprint(est: Estimator) -> dict[str, Any]:
    fp = dict(est.fingerprint())
    fp["residuals"] = list(est.residuals)
    fp["consumes"] = list(est.consumes)
    src = inspect.getsourcefile(type(est))
    # a plugin's own source file counts too (it may live outside the package)
    fp["module"] = type(est).__module__
    fp["module_sha256"] = _file_hash(src) if src else None
    return fp


def effective_case(case: FaultCase, estimator: Estimator) -> FaultCase:
    """The case whose residuals ``estimator`` gives under ``case``.

    NF when ``case`` is a sensor bias on a channel the estimator does not consume (its inputs
    are then bit-identical to NF), else ``case`` itself.
    """
    if case.is_nominal:
        return case
    info = FAULTS.get(case.fault or "")
    if info is not None and info.kind == "bias" and info.variable not in estimator.consumes:
        return NF
    return case


def entry_key(
    scenario: Scenario,
    case: FaultCase,
    estimator: Estimator,
    chunk_runs: int,
    storage: str = DEFAULT_STORAGE,
) -> tuple[str, dict[str, Any]]:
    """The cache key of one estimator's residuals under one case, and its description.

    The key hashes the bank format, the package version, the package source hash (development
    installs), the scenario fingerprint, the fault case, the estimator fingerprint (class,
    config, residual names, module source), the chunk size and, for a non-default storage,
    the storage dtype (float32 and float64 entries never mix).
    """
    ehafdi_version = _package_version()
    case = effective_case(case, estimator)
    content = {
        "format": BANK_FORMAT,
        "version": ehafdi_version,
        "source": source_hash(),
        "scenario": scenario_fingerprint(scenario),
        "case": {"fault": case.fault, "magnitude": repr(float(case.magnitude))},
        "estimator": _estimator_fingerprint(estimator),
        "chunk_runs": chunk_runs,
    }
    if storage != DEFAULT_STORAGE:  # float64 keys stay as they were before the setting existed
        content["storage"] = storage
    key = _digest(content)
    info = {
        "case": case.label,
        "estimator": estimator.name,
        "residuals": list(estimator.residuals),
        "chunk_runs": chunk_runs,
        "storage": storage,
        "seed": scenario.monte_carlo.seed,
        "version": ehafdi_version,
        "content": _jsonable(content),
    }
    return key, info


# --- the bank -------------------------------------------------------------------------------------


@dataclass
class _Task:
    """One plant simulation of ``runs`` and the (case, estimators) computed on it."""

    scenario: Scenario
    chunk: int
    runs: tuple[int, ...]
    # case → [(estimator, key, info)]; every case has the same plant_case
    parts: dict[FaultCase, list[tuple[Estimator, str, dict[str, Any]]]]

    @property
    def case_runs(self) -> int:
        return len(self.runs) * len(self.parts)


class ResidualBank:
    """Cached Monte Carlo residuals.

    Parameters
    ----------
    cache_dir
        Cache root; default ``$EHAFDI_CACHE`` or the user cache directory (``platformdirs``).
    chunk_runs
        Runs per chunk (part of every key: banks with different chunk sizes do not share chunks).
    storage
        ``"float64"`` (default: residuals stored exactly) or ``"float32"`` (half the disk and
        read time; every value rounded to the nearest float32, relative error ≤ 2⁻²⁴, and
        widened back to float64 on read). ``None`` reads ``$EHAFDI_BANK_STORAGE``, else the
        default. Part of every key. ``tests/bank/test_storage.py`` bounds what float32 changes
        in the D-matrix statistics and the DH1 ROC rates.
    """

    def __init__(
        self,
        cache_dir: str | Path | None = None,
        *,
        chunk_runs: int = DEFAULT_CHUNK_RUNS,
        storage: str | None = None,
    ):
        if not isinstance(chunk_runs, int) or chunk_runs < 1:
            raise ConfigError(f"chunk_runs must be a positive integer, got {chunk_runs!r}")
        where = "storage"
        if storage is None:
            where = "EHAFDI_BANK_STORAGE"
            storage = os.environ.get(where) or DEFAULT_STORAGE
        if storage not in STORAGES:
            raise ConfigError(f"{where}: {storage!r}; expected one of {', '.join(STORAGES)}")
        self.storage = storage
        self.root = resolve_cache_dir(cache_dir)
        self.chunk_runs = chunk_runs
        self.store = ChunkStore(self.root)
        self.computed_chunks = 0  # chunks computed (not read) by this bank object, for tests/bench
        self.last_runs_computed = 0  # case-runs computed by the last residuals(_many) call
        self._memo: dict[tuple[str, int], Chunk] | None = None

    # public API ---------------------------------------------------------------------------------
    def residuals(
        self,
        scenario: Scenario,
        case: FaultCase,
        runs: int | range | Sequence[int],
        estimators: Sequence[Estimator],
        *,
        executor: Executor | None = None,
        progress: Progress | None = None,
    ) -> SignalSet:
        """Residuals of ``runs`` under ``case``, computing and caching what is missing.

        Parameters
        ----------
        scenario, case
            What to simulate.
        runs
            A count ``n`` (runs ``0..n-1``), a ``range`` or a sequence of run indices.
        estimators
            The estimators to run; their residual names must not overlap.
        executor
            Where missing chunks are computed; ``None`` computes them in this process.
        progress
            ``progress("residuals", done, total)`` over the case-runs that must be computed
            (:class:`ehafdi.progress.Progress`).

        Returns
        -------
        SignalSet
            Shape ``(len(runs), n_residuals, n_samples)``, residual names in estimator order.
        """
        return self.residuals_many(
            [Request(scenario, case, runs, estimators)], executor=executor, progress=progress
        )[0]

    def residuals_many(
        self,
        requests: Sequence[Request],
        *,
        executor: Executor | None = None,
        progress: Progress | None = None,
        executor_factory: Callable[[], Executor] | None = None,
    ) -> list[SignalSet]:
        """Several requests at once, so that their missing chunks share one executor queue.

        ``executor_factory`` (used when ``executor`` is ``None``) is called only if more than one
        chunk is missing, and the executor it returns is shut down afterwards: a fully cached
        request starts no worker processes, and a single missing chunk is computed here. :attr:`last_runs_computed` tells how many case-runs
        (a run of one fault case) were computed.
        """
        # chunks read or computed during this call, so each is read from disk at most once
        self._memo = {}
        try:
            plans = [self._plan(req) for req in requests]
            tasks = self._missing(plans, fill=True)
            self.last_runs_computed = sum(t.case_runs for t in tasks)
            if tasks:
                self.store.ensure_writable()
                own = None
                # one missing chunk is computed in this process: a pool's start-up would cost
                # more than it saves (same bits: a chunk is a pure function of its arguments)
                if executor is None and executor_factory is not None and len(tasks) > 1:
                    own = executor = executor_factory()
                try:
                    self._run(tasks, executor, progress)
                finally:
                    if own is not None:
                        own.shutdown()
            return [self._assemble(plan) for plan in plans]
        finally:
            self._memo = None

    def missing_runs(self, requests: Sequence[Request]) -> int:
        """How many case-runs (whole chunks) the requests would compute; 0 when all cached."""
        return sum(t.case_runs for t in self._missing([self._plan(r) for r in requests]))

    def info(self) -> dict[str, Any]:
        """What the cache holds (see :meth:`ChunkStore.info`)."""
        return self.store.info()

    def clear(self) -> int:
        """Remove every cached entry; returns the bytes freed."""
        return self.store.clear()

    # planning -----------------------------------------------------------------------------------
    def _plan(self, req: Request) -> dict[str, Any]:
        runs = _run_indices(req.runs)
        ests = list(req.estimators)
        if not ests:
            raise ConfigError("a residual request needs at least one estimator")
        seen: dict[str, str] = {}
        for est in ests:
            if not isinstance(est, Estimator):
                raise ConfigError(f"{est!r} is not an Estimator instance")
            for r in est.residuals:
                if r in seen:
                    raise ConfigError(
                        f"residual {r!r} is produced by both {seen[r]} and {est.name}"
                    )
                seen[r] = est.name
        if req.residuals is not None:
            wanted = list(req.residuals)
            unknown = [r for r in wanted if r not in seen]
            if unknown or not wanted:
                raise ConfigError(
                    f"residuals {unknown or wanted}: the request's estimators produce {list(seen)}"
                )
            ests = [e for e in ests if any(r in wanted for r in e.residuals)]
        keys = [entry_key(req.scenario, req.case, e, self.chunk_runs, self.storage) for e in ests]
        rows: dict[int, list[int]] = {}
        for i, r in enumerate(runs):
            rows.setdefault(r, []).append(i)
        cols, sels, col = [], [], 0
        for est in ests:
            sel = [
                i
                for i, r in enumerate(est.residuals)
                if req.residuals is None or r in req.residuals
            ]
            cols.append(col)
            sels.append(sel)
            col += len(sel)
        # "out" (runs, all residuals, samples) float64 is allocated at the first chunk read;
        # "filled" lists the (key, chunk) already read straight into it
        return {
            "req": req,
            "runs": runs,
            "ests": ests,
            "keys": keys,
            "rows": rows,
            "cols": cols,
            "sels": sels,  # per estimator, the indices of its wanted residuals
            "width": col,
            "out": None,
            "filled": set(),
        }

    def _missing(self, plans: list[dict[str, Any]], *, fill: bool = False) -> list[_Task]:
        # with fill, every valid chunk on disk is read straight into its plan's output
        tasks: dict[tuple[str, int], _Task] = {}
        for plan in plans:
            req = plan["req"]
            chunks = sorted({r // self.chunk_runs for r in plan["runs"]})
            for j, (est, (key, info)) in enumerate(zip(plan["ests"], plan["keys"], strict=True)):
                case = effective_case(req.case, est)
                for c in chunks:
                    if fill and self._fill(plan, j, key, c):
                        continue
                    if not fill and self._read(key, c, est) is not None:
                        continue
                    # one task per plant simulation (compute.plant_group): NF and the sensor
                    # biases F1–F3 share one
                    group = plant_group(case)
                    tkey = (_digest([scenario_fingerprint(req.scenario), group]), c)
                    runs = tuple(range(c * self.chunk_runs, (c + 1) * self.chunk_runs))
                    task = tasks.setdefault(tkey, _Task(req.scenario, c, runs, {}))
                    ests = task.parts.setdefault(case, [])
                    if all(k != key for _, k, _ in ests):
                        ests.append((est, key, info))
        return list(tasks.values())

    def _alloc(self, plan: dict[str, Any], n_samples: int, dt: float, t0: float) -> np.ndarray:
        out = plan["out"]
        if out is None:
            out = np.empty((len(plan["runs"]), plan["width"], n_samples), dtype=np.float64)
            plan["out"], plan["dt"], plan["t0"] = out, dt, t0
        elif out.shape[2] != n_samples or plan["dt"] != dt or plan["t0"] != t0:
            raise PluginError(
                f"the residuals of {', '.join(e.name for e in plan['ests'])} differ in time "
                f"base ({n_samples} samples, dt {dt:g}; expected {out.shape[2]}, "
                f"dt {plan['dt']:g})"
            )
        return out

    def _fill(self, plan: dict[str, Any], j: int, key: str, c: int) -> bool:
        """Chunk ``c`` of ``plan``'s estimator ``j`` into ``plan["out"]``; ``False`` if missing."""
        memo = self._memo
        if memo is not None and (key, c) in memo:  # read or computed earlier in this call
            return True
        est, col, sel = plan["ests"][j], plan["cols"][j], plan["sels"][j]
        width = len(sel)
        full = width == len(est.residuals)
        rows = plan["rows"]

        def sink(head: ChunkHeader) -> list[Any] | None:
            if head.names != tuple(est.residuals):
                return None
            out = self._alloc(plan, head.shape[2], head.dt, head.t0)
            if full:
                return [
                    out[rows[r][0], col : col + width] if r in rows else None for r in head.runs
                ]
            # per run, a row of the output for each wanted residual, None for the others
            where = {s: k for k, s in enumerate(sel)}
            return [
                [
                    out[rows[r][0], col + where[s]] if s in where else None
                    for s in range(len(head.names))
                ]
                if r in rows
                else None
                for r in head.runs
            ]

        ch = self.store.read_chunk(key, c, sink, expected_chunk(plan["req"].scenario, est))
        if ch is None:
            return False
        out = plan["out"]
        for r in ch.runs:  # a run asked for more than once: copy its first row
            for i in rows.get(r, ())[1:]:
                out[i, col : col + width] = out[rows[r][0], col : col + width]
        plan["filled"].add((key, c))
        got = [rows[r][0] if r in rows else -1 for r in ch.runs]
        consecutive = got[0] >= 0 and got == list(range(got[0], got[0] + len(got)))
        if memo is not None and full and consecutive:
            # a view for another request of this call that needs the same entry (F3 → NF)
            view = out[got[0] : got[0] + len(got), col : col + width]
            memo[(key, c)] = Chunk(view, ch.names, ch.dt, ch.t0, ch.runs)
        return True

    def _read(self, key: str, chunk: int, est: Estimator):
        memo = self._memo
        if memo is not None and (key, chunk) in memo:
            return memo[(key, chunk)]
        ch = self.store.read_chunk(key, chunk)
        if ch is not None and ch.names != tuple(est.residuals):
            ch = None
        if memo is not None and ch is not None:
            memo[(key, chunk)] = ch
        return ch

    # computing ----------------------------------------------------------------------------------
    def _run(
        self, tasks: list[_Task], executor: Executor | None, progress: Progress | None
    ) -> None:
        total = sum(t.case_runs for t in tasks)
        done = 0
        if progress:
            progress(STAGE, 0, total)
        for t in tasks:
            for ests in t.parts.values():
                for _, key, info in ests:
                    self.store.write_entry_info(key, info)

        def finish(task: _Task, result) -> None:
            nonlocal done
            for ests, res in zip(task.parts.values(), result, strict=True):
                for (est, key, _), (names, values, dt, t0) in zip(ests, res, strict=True):
                    check_residuals(est, names, values, dt, t0, task.runs, task.scenario)
                    # stored (and memoised) at the bank's storage dtype: a warm read gives the same
                    values = np.ascontiguousarray(values, dtype=self.storage)
                    # each chunk is written as soon as it exists: a killed build keeps it
                    self.store.write_chunk(key, task.chunk, values, names, dt, t0, task.runs)
                    if self._memo is not None:  # what was just written need not be read back
                        values.setflags(write=False)
                        chunk = Chunk(values, tuple(names), dt, t0, task.runs)
                        self._memo[(key, task.chunk)] = chunk
            self.computed_chunks += len(task.parts)
            done += task.case_runs
            if progress:
                progress(STAGE, done, total)

        def args(task: _Task):
            parts = tuple((c, tuple(e for e, _, _ in ests)) for c, ests in task.parts.items())
            return (task.scenario, task.runs, parts)

        if executor is None or isinstance(executor, InlineExecutor):
            for task in tasks:  # one at a time, so each finished chunk is on disk before the next
                finish(task, compute_chunks(*args(task)))
            return
        futures: dict[Future, _Task] = {}
        try:
            if len(tasks) > 1:
                # compile the plant in one worker and the estimators in another, then start
                ests = tuple({id(e): e for t in tasks for es in t.parts.values()
                              for e, _, _ in es}.values())  # fmt: skip
                sc, n = tasks[0].scenario, len(tasks[0].runs)
                warm = [
                    executor.submit(warm_up, sc, ests, part, n) for part in ("plant", "estimators")
                ]
                for fut in warm:
                    fut.result()
            for task in tasks:
                futures[executor.submit(compute_chunks, *args(task))] = task
            for fut in as_completed(futures):
                finish(futures[fut], fut.result())
        except BrokenExecutor as exc:
            for fut in futures:
                fut.cancel()
            raise ExecutorError(
                f"a worker process died while computing residual chunks ({exc}); chunks already "
                f"finished are kept in {self.root}"
            ) from None
        except BaseException:
            for fut in futures:
                fut.cancel()
            raise

    # assembling ---------------------------------------------------------------------------------
    def _assemble(self, plan: dict[str, Any]) -> SignalSet:
        # chunks not read straight into the output (computed in this call, or another request's)
        # are copied into it from the memo
        runs, rows = plan["runs"], plan["rows"]
        chunks = sorted({r // self.chunk_runs for r in runs})
        for est, (key, info), col, sel in zip(
            plan["ests"], plan["keys"], plan["cols"], plan["sels"], strict=True
        ):
            width = len(sel)
            for c in chunks:
                if (key, c) in plan["filled"]:
                    continue
                ch = self._read(key, c, est)
                if ch is None:  # removed or corrupted between build and read: build it again
                    self._run(
                        self._missing([{**plan, "ests": [est], "keys": [(key, info)]}]), None, None
                    )
                    ch = self._read(key, c, est)
                    if ch is None:
                        raise PluginError(
                            f"{est.name}: chunk {c} could not be stored and read back from "
                            f"{self.store.entry_dir(key)}"
                        )
                out = self._alloc(plan, ch.values.shape[2], ch.dt, ch.t0)
                for i, r in enumerate(ch.runs):
                    for row in rows.get(r, ()):
                        # float32 widened exactly
                        out[row, col : col + width] = ch.values[i][sel]
        names = tuple(
            est.residuals[k]
            for est, sel in zip(plan["ests"], plan["sels"], strict=True)
            for k in sel
        )
        return SignalSet(names, plan["out"], plan["dt"], plan["t0"])


def _run_indices(runs: int | range | Sequence[int]) -> list[int]:
    if isinstance(runs, bool):
        raise ConfigError(f"runs must be a count or run indices, got {runs!r}")
    if isinstance(runs, int | np.integer):
        if runs < 1:
            raise ConfigError(f"runs must be a positive count, got {runs}")
        return list(range(int(runs)))
    try:
        idx = [int(r) for r in runs]
    except (TypeError, ValueError):
        raise ConfigError(f"runs must be a count or run indices, got {runs!r}") from None
    if not idx:
        raise ConfigError("runs is empty")
    if min(idx) < 0:
        raise ConfigError(f"run indices must be non-negative, got {min(idx)}")
    return idx


def _check_output(est: Estimator, names, values: np.ndarray, n_runs: int) -> None:
    if tuple(names) != tuple(est.residuals):
        raise PluginError(
            f"estimator {est.name} produced residuals {list(names)}, declared {list(est.residuals)}"
        )
    if values.ndim != 3 or values.shape[0] != n_runs:
        raise PluginError(
            f"estimator {est.name} returned shape {values.shape}, expected ({n_runs}, "
            f"{len(est.residuals)}, samples)"
        )
