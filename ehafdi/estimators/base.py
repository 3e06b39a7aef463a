"""The estimator (residual generator) contract.

An estimator declares its ``name``, the measurement signals it ``consumes``, the ``residuals`` it
produces and its tunables as one frozen ``Config`` dataclass. It is built from a scenario (whose
nominal plant parameters and sensor noise its model uses) and a config, and turns a batch of
measurement runs into a batch of residual runs::

    est = SomeEstimator(scenario, SomeEstimator.Config(...))
    residuals = est.run(measurements)      # SignalSet (runs, len(est.residuals), samples)

Measurement residuals are measured − predicted; parameter residuals are nominal − estimated.
Estimators run at their own ``rate`` (default: the scenario's output rate, 1 kHz), decimating the
measurements when the measurement rate is an integer multiple of it.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, ClassVar

from ehafdi.scenario import Scenario
from ehafdi.signals import SignalSet

__all__ = ["Estimator", "EstimatorConfig"]


@dataclass(frozen=True)
class EstimatorConfig:
    """Base of every estimator's frozen tunables. ``rate`` of ``None`` means the measurement rate."""

    rate: float | None = None


class Estimator(ABC):
    """Base class of residual generators. Subclasses set the class attributes and ``run``."""

    name: ClassVar[str]
    consumes: ClassVar[tuple[str, ...]]
    residuals: ClassVar[tuple[str, ...]]
    Config: ClassVar[type[EstimatorConfig]] = EstimatorConfig

    def __init__(self, scenario: Scenario, config: EstimatorConfig | None = None) -> None:
        self.scenario = scenario
        self.config = config if config is not None else self.Config()

    @abstractmethod
    def run(self, measurements: SignalSet) -> SignalSet:
        """Residuals for a batch of measurement runs.

        Parameters
        ----------
        measurements
            Batched ``SignalSet`` holding at least :attr:`consumes`, shape
            ``(n_runs, n_signals, n_samples)``.

        Returns
        -------
        SignalSet
            Shape ``(n_runs, len(residuals), n_out)`` with names :attr:`residuals`, on the
            estimator's time base.
        """

    def fingerprint(self) -> dict[str, Any]:
        """Everything that determines this estimator's numbers besides the data (for cache keys)."""
        from dataclasses import asdict

        return {
            "estimator": self.name,
            "class": type(self).__qualname__,
            "config": asdict(self.config),
        }
