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

Each entry is a Zarr v3 group (:mod:`ehafdi.bank.store`): a warm request decodes only the
chunks of its runs, its residuals and its time window (:attr:`Request.samples`), each checked by
its CRC-32C; residuals are stored as float32 by default (``storage="float64"`` /
``$EHAFDI_BANK_STORAGE=float64`` keeps them exact; ``tests/bank/test_storage.py`` bounds what
float32 changes). A bank given a size budget (``max_bytes``, ``$EHAFDI_BANK_MAX_SIZE``) prunes its
least recently used entries after every build. With a shared store (``shared=True``,
``$EHAFDI_BANK_SHARED=1``, or a Dask executor and a non-memory URL) workers write their own chunks
(:func:`ehafdi.bank.worker.build_chunks`) and the client only reads.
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

from ehafdi.bank.compute import compute_chunks, compute_stored, plant_group, warm_up
from ehafdi.bank.executors import InlineExecutor, available_cores, same_host
from ehafdi.bank.store import (
    CLAIM_TTL_S,
    Entry,
    Layout,
    ZarrStore,
    _blosc_one_thread,
    is_url,
    resolve_cache_dir,
)
from ehafdi.bank.transfer import Drop, compute_shared, receive
from ehafdi.bank.validate import expected_time_base
from ehafdi.errors import ConfigError, ExecutorError, PluginError
from ehafdi.estimators.base import Estimator
from ehafdi.progress import Progress
from ehafdi.scenario import FAULTS, NF, FaultCase, Scenario
from ehafdi.signals import SignalSet

__all__ = [
    "DEFAULT_CHUNK_RUNS",
    "DEFAULT_SAMPLE_CHUNK",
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
BANK_FORMAT = 2  # bump when the meaning of a stored chunk changes (2: Zarr v3 groups)
STORAGES = ("float64", "float32")
"""Storage dtypes of a bank's chunks (:class:`ResidualBank` ``storage``, ``$EHAFDI_BANK_STORAGE``)."""
# float32: tests/bank/test_storage.py shows it changes no rate, delay or D-matrix cell of the
# default studies (largest difference measured there and in CHANGELOG.md)
DEFAULT_STORAGE = "float32"
# samples per chunk along time: 3 s at 1 kHz, so the default scenario's 6 s before the fault's
# onset are two whole blocks that a fault entry leaves to NF's (docs/performance.md)
DEFAULT_SAMPLE_CHUNK = 3000

STAGE = "residuals"
"""The stage name the bank reports progress under (``progress(STAGE, done, total)``)."""


@dataclass(frozen=True)
class Request:
    """One batch the bank should deliver: ``runs`` of ``case`` under ``scenario``.

    ``residuals`` (optional) names the residuals wanted, a subset of the estimators'; they come
    back in estimator order, and on a warm bank only their chunks are decoded (an
    estimator none of whose residuals is wanted is dropped). ``None``: all of them.

    ``samples`` (optional) a ``slice`` of sample indices (step 1): only that time window is
    returned (``t0`` moved to its first sample), and on a warm bank only the chunks that cover
    it are decoded. ``None``: every sample.
    """

    scenario: Scenario
    case: FaultCase
    runs: int | range | Sequence[int]
    estimators: Sequence[Estimator]
    residuals: Sequence[str] | None = None
    samples: slice | None = None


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
    config, residual names, module source), the chunk size and the storage dtype (float32 and
    float64 entries never mix).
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
        Cache root: a folder or an fsspec URL (``s3://bucket/cache``, ``memory://x``); default
        ``$EHAFDI_CACHE`` or the user cache directory (``platformdirs``).
    chunk_runs
        Runs per chunk (part of every key: banks with different chunk sizes do not share chunks).
    storage
        ``"float32"`` (default: every value rounded to the nearest float32, relative error
        ≤ 2⁻²⁴, widened back to float64 on read) or ``"float64"`` (residuals stored exactly).
        ``None`` reads ``$EHAFDI_BANK_STORAGE``, else the default. Part of every key.
        ``tests/bank/test_storage.py`` shows what float32 changes in the default studies.
    sample_chunk
        Samples per chunk along time (a reader of a time window decodes only its chunks).
    shared
        Workers write their own chunks to the store and the client only reads (a store every
        worker can reach). ``None`` reads ``$EHAFDI_BANK_SHARED`` (``1``/``0``), else: on for a
        Dask executor with a URL store other than ``memory://``, off otherwise.
    max_bytes
        Size budget: after every build, least recently used entries are removed until the bank
        is at most this size (the entries of the build are kept). ``None`` reads
        ``$EHAFDI_BANK_MAX_SIZE`` (``5GB``, ``800MiB``), else no budget.
    """

    def __init__(
        self,
        cache_dir: str | Path | None = None,
        *,
        chunk_runs: int = DEFAULT_CHUNK_RUNS,
        storage: str | None = None,
        sample_chunk: int = DEFAULT_SAMPLE_CHUNK,
        shared: bool | None = None,
        max_bytes: int | None = None,
    ):
        from ehafdi.bank.store import parse_size

        if not isinstance(chunk_runs, int) or chunk_runs < 1:
            raise ConfigError(f"chunk_runs must be a positive integer, got {chunk_runs!r}")
        if isinstance(sample_chunk, bool) or not isinstance(sample_chunk, int) or sample_chunk < 1:
            raise ConfigError(f"sample_chunk must be a positive integer, got {sample_chunk!r}")
        where = "storage"
        if storage is None:
            where = "EHAFDI_BANK_STORAGE"
            storage = os.environ.get(where) or DEFAULT_STORAGE
        if storage not in STORAGES:
            raise ConfigError(f"{where}: {storage!r}; expected one of {', '.join(STORAGES)}")
        if shared is None:
            env = os.environ.get("EHAFDI_BANK_SHARED", "")
            if env not in ("", "0", "1"):
                raise ConfigError(f"EHAFDI_BANK_SHARED: {env!r}; expected 1 or 0")
            shared = {"1": True, "0": False}.get(env)
        if max_bytes is None:
            env = os.environ.get("EHAFDI_BANK_MAX_SIZE")
            if env:
                max_bytes = parse_size(env, "EHAFDI_BANK_MAX_SIZE")
        elif isinstance(max_bytes, bool) or not isinstance(max_bytes, int) or max_bytes < 0:
            raise ConfigError(f"max_bytes must be a size in bytes, got {max_bytes!r}")
        self.storage = storage
        self.root = resolve_cache_dir(cache_dir)
        self.chunk_runs = chunk_runs
        self.sample_chunk = sample_chunk
        self.shared = shared
        self.max_bytes = max_bytes
        self.store = ZarrStore(self.root)
        self.computed_chunks = 0  # chunks computed (not read) by this bank object, for tests/bench
        self.last_runs_computed = 0  # case-runs computed by the last residuals(_many) call
        self.last_prune: dict[str, Any] | None = None  # what the size budget removed last
        self._memo: dict[tuple[str, int], np.ndarray] | None = None
        self._entries: dict[str, tuple[Entry | None, set[int]]] = {}
        self._grow_to: dict[str, int] = {}
        self._layouts: dict[str, tuple[Layout | None, dict[str, Any]]] = {}
        self._scope: set[int] | None = None  # the chunks of the call in progress
        self._twins: dict[str, str] = {}  # a fault entry's key → its NF twin's
        self._workers_write = False
        self._waiting: set[tuple[str, int]] = set()  # (key, chunk) another builder holds
        self._blocks: dict[tuple[str, int, int, int], np.ndarray] = {}  # decoded, this call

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
        request starts no worker processes, and a single missing chunk is computed here.
        :attr:`last_runs_computed` tells how many case-runs (a run of one fault case) were
        computed.
        """
        # chunks computed during this call, and each entry opened at most once
        self._memo, self._entries, self._waiting, self._blocks = {}, {}, set(), {}
        try:
            plans = [self._plan(req) for req in requests]
            self._scope = self._chunks_of(plans)
            tasks = self._missing(plans, fill=True)
            self.last_runs_computed = sum(t.case_runs for t in tasks)
            if tasks:
                own = None
                # one missing chunk is computed in this process: a pool's start-up would cost
                # more than it saves (same bits: a chunk is a pure function of its arguments)
                if executor is None and executor_factory is not None and len(tasks) > 1:
                    own = executor = executor_factory()
                try:
                    self._workers_write = self._shared_with(executor)
                    if not self._workers_write:
                        self.store.ensure_writable()
                    self._run(tasks, executor, progress)
                finally:
                    self._workers_write = False
                    if own is not None:
                        own.shutdown()
            out = [self._assemble(plan) for plan in plans]
            used = {k for plan in plans for k, _ in plan["keys"]}
            used |= {self._twins[k] for k in used if k in self._twins}
            if not self._shared_with(executor):
                for key in used:
                    self.store.touch(key)
                if tasks and self.max_bytes is not None:
                    self.last_prune = self.store.prune(max_bytes=self.max_bytes, keep=used)
            return out
        finally:
            self._memo, self._entries, self._blocks, self._scope = None, {}, {}, None

    def missing_runs(self, requests: Sequence[Request]) -> int:
        """How many case-runs (whole chunks) the requests would compute; 0 when all cached."""
        self._entries = {}
        try:
            plans = [self._plan(r) for r in requests]
            self._scope = self._chunks_of(plans)
            return sum(t.case_runs for t in self._missing(plans))
        finally:
            self._entries, self._scope = {}, None

    def _chunks_of(self, plans: list[dict[str, Any]]) -> set[int]:
        """Every chunk the plans' runs fall in: the only chunks a call checks on disk."""
        return {r // self.chunk_runs for plan in plans for r in plan["runs"]}

    def entry_url(self, scenario: Scenario, case: FaultCase, estimator: Estimator) -> str:
        """Where the entry of ``estimator`` under ``case`` lives: what ``xarray.open_zarr`` takes."""
        key, _ = entry_key(scenario, case, estimator, self.chunk_runs, self.storage)
        return self.store.entry_url(key)

    def dataset(self, scenario: Scenario, case: FaultCase, estimator: Estimator) -> Any:
        """The entry of ``estimator`` under ``case`` as an :class:`xarray.Dataset`, complete.

        ``xarray.open_zarr(entry_url)`` of a fault entry shows NaN in the time blocks it leaves
        to its NF twin (``nf_blocks``, attribute ``nf_entry``); this fills them from NF's.
        Runs not built are NaN. Needs the optional ``xarray`` package.
        """
        import xarray as xr

        ds = xr.open_zarr(self.entry_url(scenario, case, estimator), consolidated=False)
        if "nf_entry" in ds.attrs.get("ehafdi", {}):
            nf = xr.open_zarr(
                self.store.entry_url(ds.attrs["ehafdi"]["nf_entry"]), consolidated=False
            )
            nf_res = nf["residuals"].reindex(run=ds["run"])
            shared = ds["nf_blocks"].isel(time_block=xr.DataArray(
                np.arange(ds.sizes["time"]) // self.sample_chunk, dims="time")) == 1  # fmt: skip
            ds["residuals"] = ds["residuals"].where(~shared, nf_res)
        return ds

    def info(self) -> dict[str, Any]:
        """What the cache holds (see :meth:`ZarrStore.info`)."""
        return self.store.info()

    def clear(self) -> int:
        """Remove every cached entry of this format; returns the bytes freed."""
        return self.store.clear()

    def prune(self, **kw: Any) -> dict[str, Any]:
        """Remove entries by age and size (see :meth:`ZarrStore.prune`)."""
        return self.store.prune(**kw)

    def prune_by(
        self, *, max_size: str | None = None, older_than: str | None = None, format_v1: bool = False
    ) -> dict[str, Any]:
        """:meth:`prune` with a size (``"5GB"``) and an age (``"30d"``) as text, both validated
        before anything is removed (:class:`~ehafdi.errors.ConfigError` naming ``--max-size`` or
        ``--older-than``)."""
        from ehafdi.bank.store import parse_age, parse_size

        max_bytes = parse_size(max_size, "--max-size") if max_size is not None else None
        age = parse_age(older_than, "--older-than") if older_than is not None else None
        return self.store.prune(max_bytes=max_bytes, older_than_s=age, format_v1=format_v1)

    def _shared_with(self, executor: Executor | None) -> bool:
        if executor is None or isinstance(executor, InlineExecutor):
            return False
        if self.shared is not None:
            return self.shared
        from ehafdi.bank.executors import DaskExecutor

        return (
            isinstance(executor, DaskExecutor)
            and is_url(self.root)
            and not str(self.root).startswith("memory://")
        )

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
        samples = req.samples
        if samples is not None and (
            not isinstance(samples, slice) or samples.step not in (None, 1)
        ):
            raise ConfigError(f"samples {samples!r}: expected a slice of sample indices, step 1")
        keys = [entry_key(req.scenario, req.case, e, self.chunk_runs, self.storage) for e in ests]
        for est, (key, info) in zip(ests, keys, strict=True):
            if key not in self._layouts:
                self._register(req.scenario, req.case, est, key, info)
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
        # "out" (runs, wanted residuals, window) float64 is allocated at the first chunk;
        # "filled" lists the (key, chunk) already copied into it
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

    def _register(
        self, scenario: Scenario, case: FaultCase, est: Estimator, key: str, info: dict[str, Any]
    ) -> None:
        """Remember the layout of entry ``key``, and for a fault entry its NF twin's."""
        twin = None
        if not effective_case(case, est).is_nominal:
            twin = entry_key(scenario, NF, est, self.chunk_runs, self.storage)
            if twin[0] not in self._layouts:
                self._layouts[twin[0]] = self._layout(scenario, est, twin[1], None)
            self._twins[key] = twin[0]
        self._layouts[key] = self._layout(scenario, est, info, twin[0] if twin else None)

    def _layout(
        self, scenario: Scenario, est: Estimator, info: dict[str, Any], nf_key: str | None
    ) -> tuple[Layout | None, dict[str, Any]]:
        """The entry's layout and group attributes (``None`` layout: the rate is invalid, and
        computing a chunk reports it). ``nf_key``: the NF twin of a fault entry."""
        try:
            n, dt, t0 = expected_time_base(scenario, est)
        except ConfigError:
            return None, info
        units = tuple(est.unit_of(r) for r in est.residuals)
        layout = Layout(
            tuple(est.residuals), units, n, dt, t0, self.storage, self.chunk_runs,
            min(self.sample_chunk, n), twin=nf_key is not None,
        )  # fmt: skip
        attrs = {
            **_jsonable(info),  # the key's content: floats as exact repr strings
            "format": BANK_FORMAT,
            "dt": float(dt),  # the time base as numbers, for a reader of the attributes
            "t0": float(t0),
            "n_samples": int(n),
            "units": dict(zip(est.residuals, units, strict=True)),
        }
        if nf_key is not None:  # time blocks flagged in nf_blocks are that entry's
            attrs["nf_entry"] = nf_key
        return layout, attrs

    def _entry(self, key: str, *, create: bool = False) -> tuple[Entry | None, set[int]]:
        """The entry of ``key`` (opened once per call) and its present chunks."""
        got = self._entries.get(key)
        if got is not None and (got[0] is not None or not create):
            return got
        layout, attrs = self._layouts[key]
        if layout is None:
            got = (None, set())
        elif create:
            entry = self.store.create_entry(key, layout, attrs)
            old = self._entries.get(key)
            got = (entry, old[1] if old else entry.present(self._scope))
        else:
            entry = self.store.open_entry(key, layout, attrs)
            got = (entry, entry.present(self._scope) if entry is not None else set())
        entry = got[0]
        if entry is not None and key in self._twins:
            entry.nf, entry.nf_present = self._entry(self._twins[key])
            if entry.nf is not None:  # keep NF's decoded blocks this twin shares, for the next
                entry.nf.block_cache = self._blocks
                entry.nf.cache_blocks.update(b for bs in entry.shared.values() for b in bs)
        self._entries[key] = got
        return got

    def _missing(self, plans: list[dict[str, Any]], *, fill: bool = False) -> list[_Task]:
        # with fill, every valid chunk on disk is copied into its plan's output
        tasks: dict[tuple[str, int], _Task] = {}
        jobs = []  # (plan, estimator index, its chunks, those present), every entry opened
        for plan in plans:
            chunks = sorted({r // self.chunk_runs for r in plan["runs"]})
            for j, (key, _) in enumerate(plan["keys"]):
                _entry, present = self._entry(key)
                jobs.append((plan, j, chunks, [c for c in chunks if c in present]))
        filled_all = self._fill_all(jobs) if fill else [have for *_, have in jobs]
        for (plan, j, chunks, _), filled in zip(jobs, filled_all, strict=True):
            req, est, (key, info) = plan["req"], plan["ests"][j], plan["keys"][j]
            case = effective_case(req.case, est)
            for c in set(chunks) - set(filled):
                # one task per plant simulation (compute.plant_group): NF and the sensor
                # biases F1–F3 share one
                group = plant_group(case)
                tkey = (_digest([scenario_fingerprint(req.scenario), group]), c)
                runs = tuple(range(c * self.chunk_runs, (c + 1) * self.chunk_runs))
                task = tasks.setdefault(tkey, _Task(req.scenario, c, runs, {}))
                ests = task.parts.setdefault(case, [])
                if all(k != key for _, k, _ in ests):
                    ests.append((est, key, info))
        # NF first, in every task and among tasks: a fault chunk's time blocks equal to NF's are
        # stored once (Entry.write), which needs NF's chunk when the fault's is written
        for t in tasks.values():
            t.parts = dict(sorted(t.parts.items(), key=lambda kv: not kv[0].is_nominal))
        return sorted(tasks.values(), key=lambda t: (not next(iter(t.parts)).is_nominal, t.chunk))

    def _alloc(self, plan: dict[str, Any], n_samples: int, dt: float, t0: float) -> np.ndarray:
        # n_samples, dt, t0: the entry's full time base; the plan's window is cut from it
        win = plan["req"].samples
        lo, hi, _ = (win or slice(None)).indices(n_samples)
        n = max(0, hi - lo)
        t0w = t0 + lo * dt
        out = plan["out"]
        if out is None:
            out = np.empty((len(plan["runs"]), plan["width"], n), dtype=np.float64)
            plan["out"], plan["dt"], plan["t0"], plan["n_full"] = out, dt, t0w, n_samples
        elif plan["n_full"] != n_samples or plan["dt"] != dt or plan["t0"] != t0w:
            raise PluginError(
                f"the residuals of {', '.join(e.name for e in plan['ests'])} differ in time "
                f"base ({n_samples} samples, dt {dt:g}; expected {plan['n_full']}, "
                f"dt {plan['dt']:g})"
            )
        return out

    def _fill_all(self, jobs: list[tuple[dict[str, Any], int, list[int], list[int]]]) -> list:
        """:meth:`_fill` of each job's present chunks, on up to 4 threads (the cores there are):
        reading, checksumming, decoding and widening a chunk release the GIL, and a warm read
        was one thread's work while the cores idled. Each job writes its own columns of its
        plan's output, allocated here first; the entries were all opened before (``_entry``
        is not called from the threads but to look one up). The chunks filled, per job."""
        work = [i for i, (*_, have) in enumerate(jobs) if have]
        for i in work:
            plan, j = jobs[i][0], jobs[i][1]
            entry, _ = self._entry(plan["keys"][j][0])
            if entry is not None:
                lay = entry.layout
                self._alloc(plan, lay.n_samples, lay.dt, lay.t0)
        out: list[list[int]] = [[] for _ in jobs]
        threads = min(4, available_cores(), len(work))
        if threads < 2:
            for i in work:
                plan, j, _, have = jobs[i]
                out[i] = self._fill(plan, j, plan["keys"][j][0], have)
            return out
        from concurrent.futures import ThreadPoolExecutor

        # Blosc's one-thread flag is process-wide: set once here, not toggled by each thread
        with _blosc_one_thread(), ThreadPoolExecutor(threads, "ehafdi-bank-read") as pool:
            futs = {}
            for i in work:
                plan, j, _, have = jobs[i]
                futs[i] = pool.submit(self._fill, plan, j, plan["keys"][j][0], have)
            for i, fut in futs.items():
                out[i] = fut.result()
        return out

    def _fill(self, plan: dict[str, Any], j: int, key: str, chunks: list[int]) -> list[int]:
        """Copy the present ``chunks`` of ``plan``'s estimator ``j`` into its output; the
        chunks copied (a chunk that fails to decode is rejected and left out)."""
        if not chunks:
            return []
        entry, present = self._entry(key)
        if entry is None:
            return []
        if key in self._twins:  # NF's entry as it is now (a write since replaces it)
            entry.nf, entry.nf_present = self._entry(self._twins[key])
        lay = entry.layout
        sel, col = plan["sels"][j], plan["cols"][j]
        self._alloc(plan, lay.n_samples, lay.dt, lay.t0)
        lo, hi, _ = (plan["req"].samples or slice(None)).indices(lay.n_samples)
        out, rows, n = plan["out"], plan["rows"], lay.chunk_runs
        placed: set[int] = set()

        def dest(c: int) -> np.ndarray | None:
            # a chunk whose runs are consecutive rows of the output decodes straight into them
            first = rows.get(c * n, ())
            if first and all(rows.get(c * n + i, ()) == [first[0] + i] for i in range(n)):
                placed.add(c)
                return out[first[0] : first[0] + n, col : col + len(sel)]
            return None

        blocks = entry.read(chunks, sel, slice(lo, max(lo, hi)), dest=dest)
        self._scatter(plan, col, {c: b for c, b in blocks.items() if c not in placed})
        for c in chunks:
            if c not in blocks:
                present.discard(c)
            else:
                plan["filled"].add((key, c))
        return sorted(blocks)

    def _scatter(self, plan: dict[str, Any], col: int, blocks: dict[int, np.ndarray]) -> None:
        out, rows = plan["out"], plan["rows"]
        for c, block in blocks.items():
            width = block.shape[1]
            base = c * self.chunk_runs
            first = rows.get(base, ())
            n = block.shape[0]
            if first and all(rows.get(base + i, ()) == [first[0] + i] for i in range(n)):
                # the chunk's runs are consecutive rows of the output: one copy
                out[first[0] : first[0] + n, col : col + width] = block
                continue
            for i in range(block.shape[0]):
                for row in rows.get(base + i, ()):
                    out[row, col : col + width] = block[i]  # float32 widened exactly

    def _scatter_memo(
        self, plan: dict[str, Any], col: int, c: int, values: np.ndarray, sel: Sequence[int]
    ) -> None:
        # memoised chunk c's residuals sel, one residual at a time: each a view of the chunk
        # (values[:, sel] with a list would first copy every selected residual of the chunk)
        lo, hi, _ = (plan["req"].samples or slice(None)).indices(values.shape[2])
        for i, r in enumerate(sel):
            self._scatter(plan, col + i, {c: values[:, r : r + 1, lo:hi]})

    # computing ----------------------------------------------------------------------------------
    def _run(
        self, tasks: list[_Task], executor: Executor | None, progress: Progress | None
    ) -> None:
        from ehafdi.bank.worker import build_chunks

        total = sum(t.case_runs for t in tasks)
        done = 0
        if progress:
            progress(STAGE, 0, total)
        workers_write = self._workers_write
        claimed: list[tuple[str, int]] = []
        self._grow_to = {}  # key → the runs its entry holds once this call's chunks are in
        for t in tasks:
            for ests in t.parts.values():
                for _, key, _ in ests:
                    end = (t.chunk + 1) * self.chunk_runs
                    self._grow_to[key] = max(self._grow_to.get(key, 0), end)

        def claim(t: _Task) -> bool:
            # claim each (entry, chunk) of the task; one another live process holds is left to
            # it, and read (or built, if its claim goes stale) at assembly
            nonlocal done
            for case in list(t.parts):
                mine = []
                for est, key, info in t.parts[case]:
                    if self.store.claim(key, t.chunk) and not self.store.built(key, t.chunk):
                        claimed.append((key, t.chunk))
                        mine.append((est, key, info))
                    else:  # another process holds it, or finished it since the plan
                        self.store.release(key, t.chunk)
                        self._waiting.add((key, t.chunk))
                        done += len(t.runs)
                if mine:
                    t.parts[case] = mine
                else:
                    del t.parts[case]
            return bool(t.parts)

        def finish(task: _Task, result) -> None:
            nonlocal done
            if workers_write:  # the worker wrote and validated them; what it left to others
                self._waiting.update(result)
            else:
                result = receive(result)  # a local worker's chunk through shared memory
                for ests, res in zip(task.parts.values(), result, strict=True):
                    for (_, key, _), (_, values, _, _) in zip(ests, res, strict=True):
                        # validated and at the bank's storage dtype where it was computed
                        # (compute_stored): stored and memoised as a warm read gives it, each
                        # chunk as soon as it exists (a killed build keeps it)
                        self._write(key, task.chunk, values, task.runs)
                        values.setflags(write=False)
                        if self._memo is not None:  # what was just written need not be read
                            self._memo[(key, task.chunk)] = values
                        self.store.release(key, task.chunk)
            self.computed_chunks += len(task.parts)
            done += task.case_runs
            if progress:
                progress(STAGE, done, total)

        # a local pool's workers hand their chunks over in shared memory, not the pipe
        drop = Drop() if same_host(executor) and not workers_write else None

        def args(task: _Task):
            parts = tuple((c, tuple(e for e, _, _ in ests)) for c, ests in task.parts.items())
            plain = (task.scenario, task.runs, parts, self.storage)
            return plain if drop is None else (drop.path, *plain)  # compute_shared's

        def wargs(task: _Task):
            parts = tuple(
                (c, tuple((e, k, self._layouts[k], self._twin_of(k)) for e, k, _ in ests))
                for c, ests in task.parts.items()
            )
            return (str(self.root), task.scenario, task.chunk, task.runs, parts)

        try:
            if executor is None or isinstance(executor, InlineExecutor):
                for task in tasks:  # one at a time, so each chunk is on disk before the next
                    # claimed just before it is computed: a second process building the same
                    # entries at the same time takes the chunks this one has not reached yet
                    if claim(task):
                        finish(task, compute_stored(*args(task)))
                return
            if not workers_write:  # the workers claim their own
                tasks = [t for t in tasks if claim(t)]
            if tasks:
                fn = build_chunks if workers_write else compute_shared if drop else compute_stored
                self._run_on(executor, tasks, finish, fn, wargs if workers_write else args)
        finally:
            if drop is not None:
                drop.close()
            for key, c in claimed:
                self.store.release(key, c)

    def _run_on(self, executor: Executor, tasks: list[_Task], finish, fn, args) -> None:
        futures: dict[Future, _Task] = {}
        try:
            if len(tasks) > 1:
                # compile the plant and each estimator in a worker of its own (the estimators
                # first: each is 25-40 s of CPU on an empty numba cache, the plant 14 s), so
                # that the workers share the compilation, then start the chunks
                ests = tuple({id(e): e for t in tasks for es in t.parts.values()
                              for e, _, _ in es}.values())  # fmt: skip
                sc, n = tasks[0].scenario, len(tasks[0].runs)
                warm = [executor.submit(warm_up, sc, (e,), "estimators", n) for e in ests]
                warm.append(executor.submit(warm_up, sc, (), "plant", n))
                for fut in warm:
                    fut.result()
            for task in tasks:
                futures[executor.submit(fn, *args(task))] = task
            for fut in as_completed(futures):
                # a finished future keeps its result (a chunk's residuals of every case) for
                # as long as it is referenced: dropped here, the call holds one at a time, not
                # every chunk of the call (8.5 GB at the peak of a 400-run design)
                finish(futures.pop(fut), fut.result())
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

    def _write(self, key: str, c: int, values: np.ndarray, runs: tuple[int, ...]) -> None:
        entry, present = self._entry(key, create=True)
        if entry is None:  # no layout: the estimator's rate is invalid (reported before this)
            raise PluginError(f"chunk {c} of entry {key[:12]} has no valid time base")
        nf = None
        twin = self._twins.get(key)
        if twin is not None:
            nf = (self._memo or {}).get((twin, c))
            if nf is None:  # NF's chunk on disk (computed by an earlier build)
                nf_entry, nf_present = self._entry(twin)
                if nf_entry is not None and c in nf_present:
                    lay = nf_entry.layout
                    nf = nf_entry.read([c], range(len(lay.names)), slice(0, lay.n_samples)).get(c)
        target = self._grow_to.pop(key, 0)
        if entry.n_runs < target:
            # sized once for every chunk this call writes, not once per chunk: each growth
            # rewrites the arrays' metadata files (3 of them for a twin)
            entry.n_runs = self.store.grow(entry, target).n_runs
        new = entry.write(c, values, runs, nf=nf)
        present.add(c)
        new.shared = {**entry.shared, c: frozenset(int(b) for b in new.last_shared)}
        self._entries[key] = (new, present)

    def _twin_of(self, key: str) -> tuple[str, Layout | None, dict[str, Any]] | None:
        twin = self._twins.get(key)
        return None if twin is None else (twin, *self._layouts[twin])

    def _wait_for(self, key: str, c: int) -> None:
        """Wait while another live process holds the claim on chunk ``c`` of ``key``."""
        import time

        end = time.monotonic() + CLAIM_TTL_S
        while time.monotonic() < end and self.store.claimed(key, c):
            time.sleep(0.2)

    # assembling ---------------------------------------------------------------------------------
    def _assemble(self, plan: dict[str, Any]) -> SignalSet:
        # chunks not copied into the output yet (computed in this call, or left to another
        # builder or to the workers) are copied from the memo or read from the store
        runs = plan["runs"]
        chunks = sorted({r // self.chunk_runs for r in runs})
        for j, (est, (key, info), col, sel) in enumerate(
            zip(plan["ests"], plan["keys"], plan["cols"], plan["sels"], strict=True)
        ):
            todo = [c for c in chunks if (key, c) not in plan["filled"]]
            if not todo:
                continue
            memo = self._memo or {}
            for c in [c for c in todo if (key, c) in memo]:
                values = memo[(key, c)]
                lay = self._layouts[key][0]
                self._alloc(plan, values.shape[2], lay.dt, lay.t0)
                self._scatter_memo(plan, col, c, values, sel)
                plan["filled"].add((key, c))
            todo = [c for c in todo if (key, c) not in plan["filled"]]
            if not todo:
                continue
            for c in todo:
                if (key, c) in self._waiting:
                    self._wait_for(key, c)
            self._entries.pop(key, None)  # written by others since: open again
            self._fill(plan, j, key, todo)
            todo = [c for c in todo if (key, c) not in plan["filled"]]
            if todo:  # removed or corrupted between build and read: build it again, here
                single = {**plan, "ests": [est], "keys": [(key, info)], "runs": [
                    r for r in runs if r // self.chunk_runs in todo]}  # fmt: skip
                tasks = self._missing([single])
                if not tasks:
                    continue
                self.store.ensure_writable()
                self._run(tasks, None, None)
                self._assemble_memo(plan, j, key, todo)
        names = tuple(
            est.residuals[k]
            for est, sel in zip(plan["ests"], plan["sels"], strict=True)
            for k in sel
        )
        if plan["out"] is None:
            raise PluginError(f"no residuals of {', '.join(e.name for e in plan['ests'])}")
        return SignalSet(names, plan["out"], plan["dt"], plan["t0"])

    def _assemble_memo(self, plan: dict[str, Any], j: int, key: str, todo: list[int]) -> None:
        memo = self._memo or {}
        sel, col = plan["sels"][j], plan["cols"][j]
        for c in todo:
            values = memo.get((key, c))
            if values is None:
                raise PluginError(
                    f"{plan['ests'][j].name}: chunk {c} could not be stored and read back from "
                    f"{self.store.entry_url(key)}"
                )
            lay = self._layouts[key][0]
            self._alloc(plan, values.shape[2], lay.dt, lay.t0)
            self._scatter_memo(plan, col, c, values, sel)
            plan["filled"].add((key, c))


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
