"""ehafdi-observer: an example ehafdi estimator plugin (a fixed-gain observer, residual Rx3o).

ehafdi finds it through the entry point ``observer = "ehafdi_observer:register"`` in this
package's pyproject.toml (or, uninstalled, through ``--plugins plugins/ehafdi-observer/src``).
"""

from __future__ import annotations

from typing import Any

from .observer import FixedGainObserver, ObserverConfig, observer_design

__all__ = ["FixedGainObserver", "ObserverConfig", "observer_design", "register"]
__version__ = "0.1.0"


def register(registry: Any) -> None:
    """Called by ehafdi's registry once at load: add every estimator this package provides."""
    registry.add(FixedGainObserver)
