"""What a sensor fault does to a simulation: the plant's fault semantics, for whoever reuses runs.

Sensor faults (F1–F3) bias one FDI channel and leave the plant and the other channels
bit-identical (the plant contract: run streams do not depend on the fault case). A sensor-bias
case therefore needs no simulation of its own: :func:`plant_case` says which simulation gives its
measurements (NF's) and :func:`sensor_biased` adds the bias to NF's channel as the plant kernel
adds it, bit for bit. The residual bank uses both to share one plant simulation per chunk.
"""

from __future__ import annotations

import numpy as np

from ehafdi.plant.faults import fault_profile
from ehafdi.plant.simulate import timing_grid
from ehafdi.scenario.spec import FAULTS, NF, FaultCase, Scenario
from ehafdi.signals import SignalSet

__all__ = ["plant_case", "sensor_biased"]


def plant_case(case: FaultCase) -> FaultCase:
    """The case the plant must be simulated under to give ``case``'s measurements.

    NF for a sensor bias (F1–F3 act on an FDI channel only; the plant and the other channels are
    NF's, see :func:`sensor_biased`), else ``case`` itself.
    """
    info = FAULTS.get(case.fault or "")
    return NF if info is not None and info.kind == "bias" else case


def sensor_biased(scenario: Scenario, case: FaultCase, nf: SignalSet) -> SignalSet:
    """``case``'s measurements (a sensor bias F1–F3) from the NF measurements of the same runs.

    Parameters
    ----------
    scenario
        The scenario both were simulated under.
    case
        A sensor-bias case (``plant_case(case) == NF``).
    nf
        NF measurements ``(n_runs, n_signals, n)`` of the same runs (not modified).

    Notes
    -----
    The plant kernel writes a biased channel as ``(signal + noise) + b(t_k)`` with
    ``b = magnitude · ramp(t_k)`` and ``t_k = k·decim·h``, and NF as ``(signal + noise) + 0.0``;
    adding the same ``b`` in the same order to NF's value gives the same bits
    (``tests/bank/test_bank.py`` checks it against :func:`ehafdi.plant.simulate` for F1–F3).
    """
    info = FAULTS[case.fault]
    n_out, decim, _ = timing_grid(scenario)
    t_k = (np.arange(n_out, dtype=np.int64) * decim) * scenario.timing.dt  # the kernel's t_k
    values = np.array(nf.values)  # a writable copy; NF's own array is shared with its estimators
    ch = nf.names.index(info.variable)
    values[..., ch, :] += fault_profile(scenario, case, t_k)
    return SignalSet(nf.names, values, nf.dt, nf.t0)
