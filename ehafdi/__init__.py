"""ehafdi: fault detection and isolation design for an electro-hydraulic actuator."""

from ehafdi.errors import (
    BankError,
    ConfigError,
    EhafdiError,
    ExecutorError,
    HypothesisError,
    PluginError,
)
from ehafdi.scenario import FAULTS, NF, FaultCase, Scenario
from ehafdi.signals import SignalSet

__version__ = "0.1.0"

__all__ = [
    "FAULTS",
    "NF",
    "BankError",
    "ConfigError",
    "EhafdiError",
    "ExecutorError",
    "FaultCase",
    "HypothesisError",
    "PluginError",
    "Scenario",
    "SignalSet",
    "__version__",
]
