"""Cheap, deterministic estimators and a short scenario for the bank tests (importable by workers)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ehafdi.estimators.base import Estimator, EstimatorConfig
from ehafdi.scenario import FaultTiming, Scenario, TimingSpec
from ehafdi.signals import SignalSet


def short_scenario(seed: int = 7) -> Scenario:
    """A 1.2 s run at a 100 µs plant step (cheap), fault ramp 0.4 → 0.6 s, steady from 0.8 s."""
    from ehafdi.scenario import MonteCarloSpec

    return Scenario(
        timing=TimingSpec(dt=1e-4, t_end=1.2, steady_start=0.8),
        faults=FaultTiming(onset=0.4, full=0.6),
        monte_carlo=MonteCarloSpec(seed=seed),
    )


@dataclass(frozen=True)
class PosConfig(EstimatorConfig):
    gain: float = 1.0


class PosResidual(Estimator):
    """Ra = x_m - x_c, Rb = a causal running mean of Ra (reads x_c, x_m only)."""

    name = "FAKEPOS"
    consumes = ("x_c", "x_m")
    residuals = ("Ra", "Rb")
    Config = PosConfig

    def run(self, measurements: SignalSet) -> SignalSet:
        ra = self.config.gain * (measurements["x_m"] - measurements["x_c"])
        rb = np.cumsum(ra, axis=-1) / np.arange(1, ra.shape[-1] + 1)
        return SignalSet(self.residuals, np.stack([ra, rb], axis=1), measurements.dt)


class CurrentResidual(Estimator):
    """Rc = i_cm minus its first sample (reads i_cm only)."""

    name = "FAKECUR"
    consumes = ("i_cm",)
    residuals = ("Rc",)

    def run(self, measurements: SignalSet) -> SignalSet:
        i = measurements["i_cm"]
        return SignalSet(self.residuals, (i - i[..., :1])[:, None, :], measurements.dt)
