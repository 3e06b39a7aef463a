"""The reference input x_c: white noise N(mean, variance) held ``hold`` s, then a 0.5 Hz LPF.

The variance is that of the held samples, before the filter (eha-model.md §5.1). The filter is
first order (the paper gives only the cut-off), ``tau dz/dt = u - z``, and because ``u`` is constant
over a hold interval it is solved exactly: ``z(t) = u + (z0 - u) exp(-(t - t0)/tau)``.
"""

from __future__ import annotations

import math

import numpy as np

from ehafdi.scenario.spec import Scenario

__all__ = ["STREAM_REFERENCE", "reference_draws", "reference_signal"]

STREAM_REFERENCE = 0


def reference_draws(scenario: Scenario, run: int, n_hold: int) -> np.ndarray:
    """The held values of run ``run``: shape (n_hold,) [cm].

    Drawn from ``SeedSequence([seed, run, 0])``, so a run's reference does not depend on the fault
    case, the batch or the run length (a longer run extends the same sequence).
    """
    ss = np.random.SeedSequence([scenario.monte_carlo.seed, int(run), STREAM_REFERENCE])
    rng = np.random.Generator(np.random.PCG64(ss))
    ref = scenario.reference
    return ref.mean + math.sqrt(ref.variance) * rng.standard_normal(n_hold)


def reference_signal(scenario: Scenario, draws: np.ndarray, t: np.ndarray) -> np.ndarray:
    """x_c at times ``t`` (any shape, seconds) for held values ``draws``, by the exact solution.

    A plain loop over hold intervals; the numba kernel uses the same closed form per step.
    """
    ref = scenario.reference
    tau = 1.0 / (2.0 * math.pi * ref.cutoff_hz)
    t = np.asarray(t, dtype=np.float64)
    seg = np.floor(t / ref.hold + 1e-9).astype(np.int64)
    z_start = np.empty(int(seg.max()) + 1)
    z = ref.x0
    for i in range(len(z_start)):
        z_start[i] = z
        u = draws[i]
        z = u + (z - u) * math.exp(-ref.hold / tau)
    u = draws[seg]
    return u + (z_start[seg] - u) * np.exp(-(t - seg * ref.hold) / tau)
