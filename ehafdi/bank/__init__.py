"""The residual bank: cached Monte Carlo residuals and the executors that compute them."""

from ehafdi.bank.bank import (
    DEFAULT_CHUNK_RUNS,
    DEFAULT_SAMPLE_CHUNK,
    DEFAULT_STORAGE,
    STORAGES,
    Request,
    ResidualBank,
    effective_case,
    entry_key,
    scenario_fingerprint,
    source_hash,
)
from ehafdi.bank.executors import (
    DaskExecutor,
    InlineExecutor,
    available_cores,
    local_pool,
    make_executor,
)
from ehafdi.bank.store import ZarrStore, default_cache_dir, parse_age, parse_size

__all__ = [
    "DEFAULT_CHUNK_RUNS",
    "DEFAULT_SAMPLE_CHUNK",
    "DEFAULT_STORAGE",
    "STORAGES",
    "DaskExecutor",
    "InlineExecutor",
    "Request",
    "ResidualBank",
    "ZarrStore",
    "available_cores",
    "default_cache_dir",
    "effective_case",
    "entry_key",
    "local_pool",
    "make_executor",
    "parse_age",
    "parse_size",
    "scenario_fingerprint",
    "source_hash",
]
