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
    branch_sample,
    equilibrium,
    noise_streams,
    simulate,
    simulate_branches,
    timing_grid,
)

__all__ = [
    "MEASUREMENTS",
    "STATES",
    "Equilibrium",
    "Simulation",
    "branch_sample",
    "equilibrium",
    "fault_profile",
    "noise_streams",
    "ramp",
    "reference_draws",
    "reference_signal",
    "simulate",
    "simulate_branches",
    "timing_grid",
]
