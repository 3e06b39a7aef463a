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


def busy(flag_dir: str, seconds: float, hold_gil: bool) -> int:
    """Mark ``flag_dir/started-<pid>``, then keep busy for ``seconds``; returns the pid.

    ``hold_gil``: one C-level loop that never releases the GIL (as a compiled kernel does), so
    that only a signal can end the process early; else sleeps (the GIL free for a watchdog).
    """
    import os
    import time
    from pathlib import Path

    Path(flag_dir, f"started-{os.getpid()}").touch()
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if hold_gil:
            sum(range(30_000_000))  # builtin sum over a range: C loop, GIL held throughout
        else:
            time.sleep(0.05)
    return os.getpid()


@dataclass(frozen=True)
class BadConfig(EstimatorConfig):
    mode: str = "nan"


class BadResidual(Estimator):
    """Rbad = x_m with one defect chosen by ``config.mode``:

    "nan"/"inf" put one non-finite value at run 1, sample 5; "short" drops the last sample;
    "wide" returns two residual rows for one declared; "names" returns another name.
    """

    name = "FAKEBAD"
    consumes = ("x_m",)
    residuals = ("Rbad",)
    Config = BadConfig

    def run(self, measurements: SignalSet) -> SignalSet:
        x = np.array(measurements["x_m"], dtype=np.float64)[:, None, :]
        mode = self.config.mode
        if mode in ("nan", "inf"):
            x[min(1, x.shape[0] - 1), 0, 5] = np.nan if mode == "nan" else -np.inf
        elif mode == "short":
            x = x[..., :-1]
        elif mode == "unbatched":
            return SignalSet(self.residuals, x[0], measurements.dt)
        elif mode == "names":
            return SignalSet(("Rother",), x, measurements.dt)
        elif mode == "slow":  # a wrong sample period: twice the measurements'
            return SignalSet(self.residuals, x, 2 * measurements.dt)
        return SignalSet(self.residuals, x, measurements.dt)


# --- the store's files, for tests that damage them -------------------------------------------


def markers(root) -> list:
    """Every chunk's commit marker (``<entry>/run/c/<chunk>``) under a local bank ``root``."""
    from pathlib import Path

    return sorted(p for p in Path(root).rglob("run/c/*") if p.is_file())


def data_chunks(root, estimator: str | None = None) -> list:
    """Every residuals chunk file (``<entry>/residuals/c/<chunk>/<residual>/<block>``), of one
    estimator's entries if given, in (entry, chunk, residual, block) order."""
    import json
    from pathlib import Path

    out = []
    for p in Path(root).rglob("residuals/c/*/*/*"):
        if not p.is_file():
            continue
        if estimator is not None:
            group = json.loads((p.parents[4] / "zarr.json").read_text())
            if group["attributes"]["ehafdi"]["estimator"] != estimator:
                continue
        out.append(p)
    return sorted(out, key=lambda p: (p.parents[4].name, *(int(x) for x in p.parts[-3:])))


class SlowResidual(PosResidual):
    """FAKEPOS's residuals, 0.4 s late per call: two builders of the same entry overlap."""

    name = "FAKESLOW"
    residuals = ("Rs", "Rt")

    def run(self, measurements: SignalSet) -> SignalSet:
        import time

        time.sleep(0.4)
        out = super().run(measurements)
        return SignalSet(self.residuals, out.values, out.dt)
