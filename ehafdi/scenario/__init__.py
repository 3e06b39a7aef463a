"""Scenario: frozen, validated specs of a study and their TOML form."""

from ehafdi.scenario.spec import (
    FAULTS,
    NF,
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

__all__ = [
    "FAULTS",
    "NF",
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
]
