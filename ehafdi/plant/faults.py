"""Fault profiles F1..F5 (Table 1): a linear ramp from ``faults.onset`` to full size at ``faults.full``.

F1-F3 are biases on the FDI measurement channels x_m, P_mm, i_cm (the loop uses the true x);
F4 adds to K_SD and F5 to β inside the plant. The kernel evaluates the same ramp at every RK4 stage.
"""

from __future__ import annotations

import numpy as np

from ehafdi.scenario.spec import FAULTS, FaultCase, Scenario

__all__ = ["fault_code", "fault_profile", "ramp"]

_CODES = {None: 0, "F1": 1, "F2": 2, "F3": 3, "F4": 4, "F5": 5}


def ramp(t: np.ndarray | float, onset: float, full: float) -> np.ndarray:
    """0 before ``onset``, linear to 1 at ``full``, 1 after; same shape as ``t``."""
    t = np.asarray(t, dtype=np.float64)
    return np.clip((t - onset) / (full - onset), 0.0, 1.0)


def fault_profile(scenario: Scenario, case: FaultCase, t: np.ndarray | float) -> np.ndarray:
    """The fault's size at times ``t`` (its unit, Table 1); zeros for NF."""
    if case.fault is None:
        return np.zeros_like(np.asarray(t, dtype=np.float64))
    return case.magnitude * ramp(t, scenario.faults.onset, scenario.faults.full)


def fault_code(case: FaultCase) -> int:
    """The kernel's integer code of a fault case (0 for NF, 1..5 for F1..F5)."""
    if case.fault is not None and case.fault not in FAULTS:
        raise KeyError(case.fault)
    return _CODES[case.fault]
