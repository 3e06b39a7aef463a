"""Residual generators: the estimator contract, the registry, the contract check, the dual EKFs."""

from ehafdi.estimators.base import Estimator, EstimatorConfig, decimation_factor
from ehafdi.estimators.checks import check_estimator, validate_output
from ehafdi.estimators.registry import (
    EstimatorInfo,
    PluginLoadError,
    Registry,
    load_registry,
)

__all__ = [
    "Estimator",
    "EstimatorConfig",
    "EstimatorInfo",
    "PluginLoadError",
    "Registry",
    "check_estimator",
    "decimation_factor",
    "load_registry",
    "validate_output",
]
