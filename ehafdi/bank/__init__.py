"""The residual bank: cached Monte Carlo residuals and the executors that compute them."""

from ehafdi.bank.bank import (
    DEFAULT_CHUNK_RUNS,
    DEFAULT_STORAGE,
    STORAGES,
    Request,
    ResidualBank,
    effective_case,
    entry_key,
    scenario_fingerprint,
    source_hash,
)
from ehafdi.bank.cache import ChunkStore, default_cache_dir
from ehafdi.bank.executors import (
    DaskExecutor,
    InlineExecutor,
    available_cores,
    local_pool,
    make_executor,
)

__all__ = [
    "DEFAULT_CHUNK_RUNS",
    "DEFAULT_STORAGE",
    "STORAGES",
    "ChunkStore",
    "DaskExecutor",
    "InlineExecutor",
    "Request",
    "ResidualBank",
    "available_cores",
    "default_cache_dir",
    "effective_case",
    "entry_key",
    "local_pool",
    "make_executor",
    "scenario_fingerprint",
    "source_hash",
]
