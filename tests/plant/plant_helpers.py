"""Shared helpers of the plant tests: the default scenario, a noise-free sensor spec, short runs,
bit views."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ehafdi.scenario import Scenario
from ehafdi.scenario.spec import SensorSpec, TimingSpec

DEFAULT = Scenario()
QUIET = SensorSpec(sigma_x_m=0.0, sigma_P_mm=0.0, sigma_i_cm=0.0)


def short(t_end: float, **timing) -> Scenario:
    """The default scenario cut to ``t_end`` seconds (steady window at t_end/2)."""
    return replace(DEFAULT, timing=TimingSpec(t_end=t_end, steady_start=t_end / 2, **timing))


def bits(a: np.ndarray) -> np.ndarray:
    """The float64 array's bits, for bit-for-bit comparisons."""
    return np.ascontiguousarray(a).view(np.uint64)
