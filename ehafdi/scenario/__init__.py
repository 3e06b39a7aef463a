"""Scenario: frozen, validated specs of a study and their TOML form.

``Scenario()`` is the paper's scenario (the embedded default); :func:`load_scenario` reads a TOML
file, :func:`scenario_to_toml` writes one; :func:`parse_fault` / :func:`validate_fault` check a
``--fault F1=0.09`` option.
"""

from ehafdi.scenario.loader import load_scenario, scenario_from_toml, scenario_to_toml
from ehafdi.scenario.spec import (
    FAULTS,
    NF,
    PLANT_MODEL_VERSION,
    FaultCase,
    FaultInfo,
    FaultTiming,
    MonteCarloSpec,
    PlantParams,
    ProcessNoise,
    ReferenceSpec,
    Scenario,
    SensorSpec,
    TimingSpec,
)
from ehafdi.scenario.validate import parse_fault, validate_fault, validate_scenario

__all__ = [
    "FAULTS",
    "NF",
    "PLANT_MODEL_VERSION",
    "FaultCase",
    "FaultInfo",
    "FaultTiming",
    "MonteCarloSpec",
    "PlantParams",
    "ProcessNoise",
    "ReferenceSpec",
    "Scenario",
    "SensorSpec",
    "TimingSpec",
    "load_scenario",
    "parse_fault",
    "scenario_from_toml",
    "scenario_to_toml",
    "validate_fault",
    "validate_scenario",
]
