"""The dual EKF engine and the paper's Estimators 1-3, registered like any plugin.

A model is declared once (:class:`DekfModel`: states, input, outputs, parameters, ``fj``) and
the engine compiles its one-run and its 8-lane kernel from it; E1-E3 are three such
declarations (:mod:`.declarations`), and a plugin adds its own the same way (docs/plugins.md).

``register(registry)`` is the entry point ``ehafdi.estimators`` → ``ehafdi.estimators.dekf:register``.
Importing this package does not import numba; the engine loads it when a filter first runs.
"""

from __future__ import annotations

from typing import Any

from ehafdi.estimators.dekf.estimators import E1, E2, E3, DekfConfig, DualEKFEstimator
from ehafdi.estimators.dekf.model import DekfModel, Output, Param

__all__ = [
    "E1",
    "E2",
    "E3",
    "DekfConfig",
    "DekfModel",
    "DualEKFEstimator",
    "Output",
    "Param",
    "register",
]


def register(registry: Any) -> None:
    """Add E1, E2 and E3 to ``registry`` (anything with ``.add(estimator_class)``)."""
    for cls in (E1, E2, E3):
        registry.add(cls)
