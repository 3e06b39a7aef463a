"""``ehafdi simulate``: Monte Carlo runs of the plant (measurements; the bank caches residuals)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

from ehafdi.errors import ConfigError
from ehafdi.scenario import FaultCase

if TYPE_CHECKING:
    from ehafdi.plant import Simulation
    from ehafdi.session import Session

__all__ = ["simulate_study"]


def simulate_study(
    session: Session, fault: FaultCase | str, runs: int | Sequence[int] = 1
) -> Simulation:
    """Simulate ``runs`` of ``fault`` under the session's scenario.

    Parameters
    ----------
    session
        Where the scenario comes from.
    fault
        A :class:`FaultCase` or its text (``"F1=0.09"``, ``"NF"``).
    runs
        A count (runs ``0..n-1``) or run indices.

    Returns
    -------
    Simulation
        States and measurements ``(n_runs, n_signals, n)`` at the output rate.
    """
    from ehafdi.plant import simulate
    from ehafdi.plant.simulate import MEASUREMENTS, STATES

    if isinstance(runs, int) and not isinstance(runs, bool) and runs < 1:
        raise ConfigError(f"runs {runs!r}: expected a positive number of runs", param="runs")
    case = session.fault(fault)
    n_runs = runs if isinstance(runs, int) else len(runs)
    t = session.scenario.timing
    n_out = round(t.t_end * t.output_rate)
    # measurements and states kept, plus the 3 sensor and 6 process noise streams drawn per run
    per_run = (len(MEASUREMENTS) + len(STATES) + 9) * n_out * 8
    session.check_memory(float(n_runs) * per_run, f"{n_runs} simulated runs")
    return simulate(session.scenario, case, runs)
