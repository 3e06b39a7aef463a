"""The equilibrium the plant starts from: x = x0 held under a constant reference x_c = x0.

A property of the scenario (the validator checks the plant can hold it); the plant re-exports it
as :func:`ehafdi.plant.equilibrium`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ehafdi.errors import ConfigError

if TYPE_CHECKING:
    from ehafdi.scenario.spec import Scenario

__all__ = ["Equilibrium", "equilibrium"]


@dataclass(frozen=True)
class Equilibrium:
    """The steady state at x = x0 under a constant reference x_c = x0 (eha-model.md §2)."""

    x: float  # [cm]
    v: float  # [cm/s]
    P_m: float  # [ksc]
    d_a: float  # [mA-equivalent]
    d_b: float  # [mA/s]
    x_n: float  # [V]
    i_c: float  # [mA]
    Q_d: float  # [cm³/s]

    def vector(self) -> np.ndarray:
        """(x, v, P_m, d_a, d_b, x_n), shape (6,)."""
        return np.array([self.x, self.v, self.P_m, self.d_a, self.d_b, self.x_n])


def equilibrium(scenario: Scenario) -> Equilibrium:
    """Derive the equilibrium at ``x = scenario.reference.x0``.

    v = 0; the seal spring is held by the pressure (a P_m = k_seal x); the valve supplies the
    leakage (Q_d = C_2g P_m); the spool opening s solves the orifice law for that flow and d_a sits
    outside the dead zone by dz; the valve at rest gives i_c = d_a / (r k_s); x_n makes the PI
    law produce that current at x_c = x0 (and dx_n/dt = 0 there).
    """
    p = scenario.plant
    x0 = scenario.reference.x0
    k_seal = 5730.0 * p.K_SD / p.l_T**2
    P0 = k_seal * x0 / p.a
    Q0 = p.C_2g * P0
    drop = p.P_s - abs(P0)
    if drop <= 0.0:
        raise ConfigError(
            f"reference.x0 = {x0!r}: the seal load needs P_m = {P0:.4g} ksc, beyond plant.P_s = "
            f"{p.P_s!r}; expected a position the supply pressure can hold"
        )
    s0 = Q0 / (p.Co * math.sqrt(drop))
    d_a = s0 + math.copysign(p.dead_zone, s0) if s0 != 0.0 else 0.0
    i_c = d_a / p.rks
    if abs(p.dead_zone / p.rks) >= p.i_max:
        # the dead zone alone saturates the valve current, whatever the position
        raise ConfigError(
            f"plant.dead_zone = {p.dead_zone!r}: the valve needs i_c ≥ dead_zone / plant.rks = "
            f"{p.dead_zone / p.rks:.4g} mA to open, beyond plant.i_max = {p.i_max!r}; expected "
            f"plant.dead_zone < {p.i_max * p.rks:.4g} mA"
        )
    if abs(Q0) >= p.Q_max:
        raise ConfigError(
            f"reference.x0 = {x0!r}: holding it needs Q_d = {Q0:.4g} cm³/s, beyond "
            f"plant.Q_max = {p.Q_max!r}; expected a position the valve's flow can hold"
        )
    if abs(i_c) >= p.i_max:
        raise ConfigError(
            f"reference.x0 = {x0!r}: holding it needs i_c = {i_c:.4g} mA (with plant.dead_zone = "
            f"{p.dead_zone!r}), beyond plant.i_max = {p.i_max!r}; expected a smaller x0"
        )
    x_n = i_c / p.K_v - p.K_p * p.K_pfb * x0
    return Equilibrium(x=x0, v=0.0, P_m=P0, d_a=d_a, d_b=0.0, x_n=x_n, i_c=i_c, Q_d=Q0)
