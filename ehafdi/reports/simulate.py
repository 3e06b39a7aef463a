"""Summary, npz and plot of a :class:`~ehafdi.plant.Simulation` (no rich, no typer here).

The CLI renders :func:`summarize` as a rich table or JSON; notebooks can call all three directly.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ehafdi.errors import ConfigError
from ehafdi.plant.simulate import Simulation

__all__ = ["plot_simulation", "save_npz", "summarize"]

# (signal set, name, unit) of the ranges in the summary
_RANGES = (
    ("states", "x", "cm"),
    ("measurements", "x_m", "V"),
    ("states", "P_m", "ksc"),
    ("measurements", "P_mm", "ksc"),
    ("states", "i_c", "mA"),
    ("measurements", "i_cm", "mA"),
)


def summarize(sim: Simulation) -> dict[str, Any]:
    """Plain-data summary: ranges of x, x_m, P_m, P_mm, i_c, i_cm over all runs; time in
    saturation and in the dead zone (mean and max over runs, seconds and % of the run).
    """
    t_end = sim.scenario.timing.t_end
    ranges = {}
    for where, name, unit in _RANGES:
        arr = getattr(sim, where)[name]
        ranges[name] = {
            "unit": unit,
            "min": float(arr.min()),
            "max": float(arr.max()),
            "mean": float(arr.mean()),
        }
    times = {}
    for key, arr in (
        ("i_c saturated", sim.time_current_saturated),
        ("Q_d saturated", sim.time_flow_saturated),
        ("spool in dead zone", sim.time_in_dead_zone),
    ):
        times[key] = {
            "mean_s": float(arr.mean()),
            "max_s": float(arr.max()),
            "mean_percent": float(100.0 * arr.mean() / t_end),
        }
    return {
        "fault": sim.fault.label,
        "runs": list(sim.runs),
        "seed": sim.scenario.monte_carlo.seed,
        "t_end_s": t_end,
        "output_rate_hz": sim.scenario.timing.output_rate,
        "plant_step_s": sim.scenario.timing.dt,
        "integrator": sim.scenario.timing.integrator,
        "fingerprint": sim.scenario.fingerprint(),
        "ranges": ranges,
        "time": times,
    }


def save_npz(sim: Simulation, path: str | Path) -> Path:
    """Write measurements and states to ``path`` (.npz): one (runs, samples) array per signal,
    plus ``t`` (samples,), ``runs``, ``fault`` and the scenario fingerprint.
    """
    p = Path(path)
    arrays: dict[str, Any] = {"t": sim.measurements.time, "runs": np.asarray(sim.runs)}
    arrays.update({n: np.asarray(v) for n, v in sim.measurements.items()})
    arrays.update({n: np.asarray(v) for n, v in sim.states.items()})
    arrays["fault"] = np.asarray(sim.fault.label)
    arrays["fingerprint"] = np.asarray(sim.scenario.fingerprint())
    try:
        np.savez_compressed(p, **arrays)
    except OSError as exc:
        raise ConfigError(f"{p}: cannot write the npz file ({exc.strerror or exc})") from None
    return p


def plot_simulation(sim: Simulation, path: str | Path, run: int = 0) -> Path:
    """Plot x_c / x_m, P_mm, i_cm of one run (axis index ``run``) against time, fault ramp shaded."""
    import matplotlib

    matplotlib.use("Agg")  # files only, no display
    import matplotlib.pyplot as plt

    m = sim.measurements.run(run) if sim.measurements.batched else sim.measurements
    t = m.time
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(9, 7))
    axes[0].plot(t, m["x_m"], lw=0.5, color="0.6", label="x_m [V]")
    axes[0].plot(t, m["x_c"], lw=1.2, color="C0", label="x_c [cm]")
    axes[0].set_ylabel("position")
    axes[1].plot(t, m["P_mm"], lw=0.5, color="C1")
    axes[1].set_ylabel("P_mm [ksc]")
    axes[2].plot(t, m["i_cm"], lw=0.5, color="C2")
    axes[2].set_ylabel("i_cm [mA]")
    axes[2].set_xlabel("t [s]")
    ft = sim.scenario.faults
    for i, ax in enumerate(axes):
        if not sim.fault.is_nominal:
            label = f"{sim.fault.label} ramp" if i == 0 else None
            ax.axvspan(ft.onset, ft.full, color="red", alpha=0.12, lw=0, label=label)
            ax.axvline(ft.full, color="red", lw=0.8, alpha=0.5)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    fig.suptitle(f"ehafdi simulate: {sim.fault.label}, run {sim.runs[run]}")
    fig.tight_layout()
    p = Path(path)
    try:
        fig.savefig(p, dpi=110)
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{p}: cannot write the plot ({exc})") from None
    finally:
        plt.close(fig)
    return p
