"""ehafdi: fault detection and isolation design for an electro-hydraulic actuator.

The pipeline, one stage per subpackage (data flows one way)::

    scenario ─► plant ─► estimators ─► bank ─► hypotheses ─► analysis ─► reports / cli
                                                                   └─ study: the whole pipeline

:class:`Session` is the composition root (scenario, registry, bank, executor, progress); every
study is one of its methods::

    s = Session(cache_dir="cache")
    dm = s.dmatrix(runs=20)
    roc = s.roc("hypotheses/dh1.hyp", runs=400)

The names below are the public surface; numba, lark and matplotlib load only when first used.
"""

from ehafdi.bank import ResidualBank, make_executor
from ehafdi.errors import (
    BankError,
    ConfigError,
    EhafdiError,
    ExecutorError,
    HypothesisError,
    PluginError,
)
from ehafdi.estimators import Estimator, EstimatorConfig
from ehafdi.estimators.registry import Registry, load_registry
from ehafdi.hypotheses import HypFile, Hypothesis, Sweep, compile_hypothesis, load_hyp
from ehafdi.plant import Simulation, simulate
from ehafdi.scenario import (
    FAULTS,
    NF,
    FaultCase,
    Scenario,
    load_scenario,
    parse_fault,
    scenario_to_toml,
)
from ehafdi.session import Session
from ehafdi.signals import SignalSet

__version__ = "0.1.0"

__all__ = [
    "FAULTS",
    "NF",
    "BankError",
    "ConfigError",
    "EhafdiError",
    "Estimator",
    "EstimatorConfig",
    "ExecutorError",
    "FaultCase",
    "HypFile",
    "Hypothesis",
    "HypothesisError",
    "PluginError",
    "Registry",
    "ResidualBank",
    "Scenario",
    "Session",
    "SignalSet",
    "Simulation",
    "Sweep",
    "__version__",
    "compile_hypothesis",
    "load_hyp",
    "load_registry",
    "load_scenario",
    "make_executor",
    "parse_fault",
    "scenario_to_toml",
    "simulate",
]
