"""Frozen specs of a study: plant parameters, sensors, noise, reference, timing, faults, Monte Carlo.

The defaults are the paper's scenario with the nominal parameter set of ``notes/eha-model.md`` §2
(the paper does not publish its values). Units follow the paper: x [cm], v [cm/s], P_m [kgf/cm² = ksc],
flows [cm³/s], currents [mA], K_SD [kgf·m/deg], β [kgf/cm²].
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from ehafdi.paper import TABLE1

__all__ = [
    "FAULTS",
    "NF",
    "PLANT_MODEL_VERSION",
    "FaultCase",
    "FaultInfo",
    "FaultTiming",
    "MonteCarloSpec",
    "PlantParams",
    "ProcessNoise",
    "ReferenceSpec",
    "Scenario",
    "SensorSpec",
    "TimingSpec",
]

# Bump when the plant equations or random streams change: it enters Scenario.fingerprint().
PLANT_MODEL_VERSION = 1


def _validate_section(section: str, spec: object) -> None:
    from ehafdi.scenario.checks import validate_section

    validate_section(section, spec)


def _config_error(message: str) -> Exception:
    from ehafdi.errors import ConfigError

    return ConfigError(message)


@dataclass(frozen=True)
class PlantParams:
    """Physical parameters of the EHA (eha-model.md §2)."""

    K_SD: float = 800.0  # seal stiffness [kgf·m/deg] (Table 1)
    beta: float = 7000.0  # effective bulk modulus [kgf/cm²] (Table 1)
    P_s: float = 210.0  # supply pressure [ksc]
    l_T: float = 60.0  # torque arm [cm]
    a: float = 40.0  # piston area [cm²]
    m: float = 400.0  # equivalent mass [kg]
    b_eq: float = 40.0  # viscous friction [kgf/(cm/s)]
    V_o: float = 600.0  # total entrapped volume [cm³]
    C_2g: float = 0.08  # leakage coefficient [cm³/s per ksc]
    Co: float = 6.9  # spool flow gain [cm⁴/(√kgf·s·mA)]
    omega_v: float = 2.0 * math.pi * 100.0  # servo-valve bandwidth [rad/s]
    rks: float = 1.0  # r·k_s, implied by Estimator 2 [-]
    K_v: float = 10.0  # servo amplifier gain [mA/V]
    K_p: float = 2.4  # PI proportional gain [-]
    K_i: float = 6.0  # PI integral gain [1/s]
    K_pfb: float = 1.0  # LVDT gain [V/cm]
    i_max: float = 10.0  # servo-current saturation ±[mA]
    Q_max: float = 1000.0  # flow saturation ±[cm³/s]
    dead_zone: float = 0.10  # spool overlap dead zone ±[mA-equivalent]

    def __post_init__(self) -> None:
        _validate_section("plant", self)


@dataclass(frozen=True)
class SensorSpec:
    """FDI sensor channels x_m, P_mm, i_cm (Table 1 noise, per output sample by default)."""

    sigma_x_m: float = 0.05  # LVDT noise σ [V]
    sigma_P_mm: float = 2.0  # pressure-sensor noise σ [ksc]
    sigma_i_cm: float = 0.032  # current-sensor noise σ [mA]
    # "output": σ per output sample (Table 1). "plant": σ at every plant step, averaged over each
    # output period as an anti-alias filter would (per-sample σ lower by √decimation).
    noise_at: str = "output"

    def __post_init__(self) -> None:
        _validate_section("sensors", self)


@dataclass(frozen=True)
class ProcessNoise:
    """Process noise w1..w6 of Eq. 1 as spectral densities [units²/s]; all zero (off) by default."""

    q: tuple[float, float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        _validate_section("process_noise", self)


@dataclass(frozen=True)
class ReferenceSpec:
    """x_c: white noise N(mean, variance) held ``hold`` s, then a first-order low-pass."""

    mean: float = 2.0  # [cm]
    variance: float = 0.5  # before the filter (eha-model.md §5.1) [cm²]
    hold: float = 0.1  # [s]
    cutoff_hz: float = 0.5  # first-order low-pass -3 dB [Hz]
    x0: float = 2.0  # initial filter state and equilibrium position [cm]

    def __post_init__(self) -> None:
        _validate_section("reference", self)


@dataclass(frozen=True)
class TimingSpec:
    """Integration and output timing."""

    dt: float = 1e-5  # plant step [s] (the paper's 10 µs)
    integrator: str = "rk4"  # "rk4" or "euler"
    output_rate: float = 1000.0  # measurement / estimator rate [Hz]
    t_end: float = 12.0  # run length [s]
    steady_start: float = 8.0  # start of the steady window [s]; it ends at t_end

    def __post_init__(self) -> None:
        _validate_section("timing", self)


@dataclass(frozen=True)
class FaultTiming:
    """Every fault ramps linearly from ``onset`` to full size at ``full`` and stays (Section 3.1)."""

    onset: float = 6.0  # [s]
    full: float = 8.0  # [s]

    def __post_init__(self) -> None:
        _validate_section("faults", self)


@dataclass(frozen=True)
class MonteCarloSpec:
    """Seed and default number of runs per case."""

    seed: int = 2019
    runs: int = 400

    def __post_init__(self) -> None:
        _validate_section("monte_carlo", self)


@dataclass(frozen=True)
class Scenario:
    """A whole study; the defaults are the paper's scenario."""

    plant: PlantParams = field(default_factory=PlantParams)
    sensors: SensorSpec = field(default_factory=SensorSpec)
    process_noise: ProcessNoise = field(default_factory=ProcessNoise)
    reference: ReferenceSpec = field(default_factory=ReferenceSpec)
    timing: TimingSpec = field(default_factory=TimingSpec)
    faults: FaultTiming = field(default_factory=FaultTiming)
    monte_carlo: MonteCarloSpec = field(default_factory=MonteCarloSpec)

    def __post_init__(self) -> None:
        for name, cls in _SECTIONS.items():
            if not isinstance(getattr(self, name), cls):
                raise _config_error(
                    f"{name}: expected a {cls.__name__}, got {type(getattr(self, name)).__name__}"
                )
        from ehafdi.scenario.checks import validate_scenario

        validate_scenario(self)

    def to_dict(self) -> dict[str, dict[str, object]]:
        """Section -> key -> value (floats, ints, strings, a list for ``process_noise.q``)."""
        out: dict[str, dict[str, object]] = {}
        for name in _SECTIONS:
            spec = getattr(self, name)
            out[name] = {
                k: (list(v) if isinstance(v, tuple) else v)
                for k, v in ((f, getattr(spec, f)) for f in spec.__dataclass_fields__)
            }
        return out

    def fingerprint(self) -> str:
        """A stable hash (sha256 hex) of everything that determines a run's simulated numbers.

        Covers every section and the plant-model version; leaves out ``monte_carlo.runs`` and
        ``timing.steady_start``, which choose how many runs and which samples are analysed, not
        the numbers of a run. Floats enter by their shortest round-trip repr.
        """
        import hashlib
        import json

        d = self.to_dict()
        d["monte_carlo"].pop("runs")
        d["timing"].pop("steady_start")
        payload = json.dumps(
            {"model": PLANT_MODEL_VERSION, "scenario": d}, sort_keys=True, separators=(",", ":")
        )
        return hashlib.sha256(payload.encode()).hexdigest()


_SECTIONS: dict[str, type] = {
    "plant": PlantParams,
    "sensors": SensorSpec,
    "process_noise": ProcessNoise,
    "reference": ReferenceSpec,
    "timing": TimingSpec,
    "faults": FaultTiming,
    "monte_carlo": MonteCarloSpec,
}


@dataclass(frozen=True)
class FaultInfo:
    """One row of Table 1."""

    code: str
    variable: str  # the faulty channel or parameter
    kind: str  # "bias" (sensor channel) or "parameter" (plant)
    unit: str
    magnitudes: tuple[float, ...]  # Table 1 range and step, without the 0
    description: str

    @property
    def largest(self) -> float:
        """The largest Table 1 magnitude (used by the D-matrix by default)."""
        return max(self.magnitudes, key=abs)


FAULTS: dict[str, FaultInfo] = {
    code: FaultInfo(code, *row) for code, row in TABLE1.items()
}  # Table 1, from ehafdi.paper (the one place the paper's numbers are typed)


@dataclass(frozen=True)
class FaultCase:
    """One fault at one magnitude, or no fault (``fault=None``)."""

    fault: str | None = None
    magnitude: float = 0.0

    @property
    def is_nominal(self) -> bool:
        return self.fault is None

    @property
    def label(self) -> str:
        """``"NF"`` or ``"F1=+0.09"``."""
        return "NF" if self.fault is None else f"{self.fault}={self.magnitude:+g}"

    def __str__(self) -> str:
        return self.label


NF = FaultCase()
