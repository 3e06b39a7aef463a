"""ehafdi-posloop: a dual EKF on a model declared by the plugin (estimator Q1).

ehafdi finds it through the entry point ``posloop = "ehafdi_posloop:register"`` (or, uninstalled,
through ``--plugins plugins/ehafdi-posloop/src``). Importing it does not import numba: the
model's equations are named by ``"module:function"`` and load when a filter runs.
"""

from __future__ import annotations

from typing import Any

from .estimator import POSLOOP, PosLoop, PosLoopConfig

__all__ = ["POSLOOP", "PosLoop", "PosLoopConfig", "register"]
__version__ = "0.1.0"


def register(registry: Any) -> None:
    """Called by ehafdi's registry once at load: add the estimator."""
    registry.add(PosLoop)
