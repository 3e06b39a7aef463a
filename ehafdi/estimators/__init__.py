"""Residual generators: the estimator contract, the registry, and the paper's dual EKFs."""

from ehafdi.estimators.base import Estimator, EstimatorConfig

__all__ = ["Estimator", "EstimatorConfig"]
