"""Workers that write their own chunks: what an executor runs when the store is shared.

:func:`build_chunks` claims each (entry, chunk) of its task in the store, computes the claimed
ones with :func:`ehafdi.bank.compute.compute_stored` (one plant simulation; validated by
:func:`~ehafdi.bank.validate.check_residuals`), writes them (marker last) and releases the
claims. It returns only the (key, chunk) pairs it left to another live builder: the client
receives no residuals and writes nothing; it reads the chunks from the store when it assembles.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ehafdi.bank.compute import compute_stored
from ehafdi.bank.store import Layout, ZarrStore
from ehafdi.errors import PluginError
from ehafdi.estimators.base import Estimator
from ehafdi.scenario import FaultCase, Scenario

__all__ = ["build_chunks"]

LayoutAttrs = tuple[Layout | None, dict[str, Any]]
Twin = tuple[str, Layout | None, dict[str, Any]] | None
Part = tuple[FaultCase, tuple[tuple[Estimator, str, LayoutAttrs, Twin], ...]]


def build_chunks(
    root: str, scenario: Scenario, chunk: int, runs: tuple[int, ...], parts: tuple[Part, ...]
) -> list[tuple[str, int]]:
    """Compute and store chunk ``chunk`` (``runs``) of every (case, estimator) in ``parts``.

    Parameters
    ----------
    root
        The store's root (a folder or a URL every worker reaches).
    scenario, runs
        What to simulate (one plant simulation for all parts: they share its plant case).
    parts
        Per case, ``(estimator, entry key, (layout, group attributes), twin)``; ``twin`` is a
        fault entry's NF twin ``(key, layout, attributes)`` (``None`` for NF): a time block
        equal to NF's is stored once, in NF's entry (NF's part comes first in ``parts``).

    Returns
    -------
    list of (key, chunk)
        The chunks another live builder had claimed (left to it).
    """
    store = ZarrStore(root)
    mine: list[tuple[FaultCase, list[tuple[Estimator, str, Any, Twin]]]] = []
    others: list[tuple[str, int]] = []
    claimed: list[str] = []
    try:
        for case, ests in parts:
            keep = []
            for est, key, lay, twin in ests:
                if store.claim(key, chunk) and not store.built(key, chunk):
                    claimed.append(key)
                    keep.append((est, key, lay, twin))
                else:
                    store.release(key, chunk)
                    others.append((key, chunk))
            if keep:
                mine.append((case, keep))
        if not mine:
            return others
        # validated and cast as a client-writing bank's workers do (every layout has the
        # bank's storage dtype; an estimator without a layout fails below, after its check)
        storage = next(
            (e[2][0].dtype for _, ests in mine for e in ests if e[2][0] is not None), "float64"
        )
        result = compute_stored(
            scenario, runs, tuple((case, tuple(e[0] for e in ests)) for case, ests in mine), storage
        )
        done: dict[str, np.ndarray] = {}  # key → this chunk's values as stored
        for (_case, ests), res in zip(mine, result, strict=True):
            for (est, key, (layout, attrs), twin), (_, values, _, _) in zip(ests, res, strict=True):
                if layout is None:
                    raise PluginError(f"estimator {est.name}: no valid time base for the bank")
                stored = np.ascontiguousarray(values, dtype=layout.dtype)
                entry = store.create_entry(key, layout, attrs)
                entry.write(chunk, stored, runs, nf=_nf_values(store, twin, chunk, done))
                done[key] = stored
                store.release(key, chunk)
        return others
    finally:
        for key in claimed:
            store.release(key, chunk)


def _nf_values(
    store: ZarrStore, twin: Twin, chunk: int, done: dict[str, np.ndarray]
) -> np.ndarray | None:
    """NF's values of ``chunk`` for a fault entry's write: computed here, or on the store."""
    if twin is None:
        return None
    key, layout, attrs = twin
    if key in done:
        return done[key]
    if layout is None:
        return None
    entry = store.open_entry(key, layout, attrs)
    if entry is None or chunk not in entry.present():
        return None
    return entry.read([chunk], range(len(layout.names)), slice(0, layout.n_samples)).get(chunk)
