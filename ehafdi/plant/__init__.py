"""The EHA plant: numba kernels (Eq. 1, RK4 / Euler), reference input, faults, :func:`simulate`.

numba is imported only when a run is simulated (``ehafdi --help`` stays fast).
"""

from ehafdi.plant.faults import fault_profile, ramp
from ehafdi.plant.reference import reference_draws, reference_signal
from ehafdi.plant.simulate import (
    MEASUREMENTS,
    STATES,
    Equilibrium,
    Simulation,
    equilibrium,
    noise_streams,
    simulate,
    timing_grid,
)

__all__ = [
    "MEASUREMENTS",
    "STATES",
    "Equilibrium",
    "Simulation",
    "equilibrium",
    "fault_profile",
    "noise_streams",
    "ramp",
    "reference_draws",
    "reference_signal",
    "simulate",
    "timing_grid",
]
