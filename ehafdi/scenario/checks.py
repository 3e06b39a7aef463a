"""Field and cross-section checks of the scenario specs (every failure a ConfigError naming the
key path).

The spec dataclasses call these on construction; this module imports no spec (it reads their
fields), so that :mod:`ehafdi.scenario.spec` can use it without an import circle.
"""

from __future__ import annotations

import math
import numbers
from typing import TYPE_CHECKING, Any

from ehafdi.errors import ConfigError

if TYPE_CHECKING:
    from ehafdi.scenario.spec import Scenario

__all__ = [
    "FIELD_RULES",
    "SENSOR_SPAN",
    "check_field",
    "check_for_residuals",
    "validate_scenario",
    "validate_section",
]


def check_for_residuals(sc: Scenario) -> None:
    """Checks a residual study adds to the scenario's own: every sensor noise σ > 0.

    A σ of 0 is a valid plant (noise-free measurements) but makes the filters' measurement
    covariance singular, and the residuals (normalised by it) NaN.

    Raises
    ------
    ConfigError
        Naming ``scenario`` and the key (``sensors.sigma_x_m = 0.0``).
    """
    for key in ("sigma_x_m", "sigma_P_mm", "sigma_i_cm"):
        value = getattr(sc.sensors, key)
        if not value > 0.0:
            raise ConfigError(
                f"scenario: sensors.{key} = {value!r}: residual studies need a sensor noise "
                f"σ > 0 (the filters' measurement covariance; 0 gives NaN residuals)",
                param="scenario",
            )


def _pos(what: str) -> tuple[str, float | None, bool, str]:
    return ("float", 0.0, False, what)


def _nonneg(what: str) -> tuple[str, float | None, bool, str]:
    return ("float", 0.0, True, what)


def _finite(what: str) -> tuple[str, float | None, bool, str]:
    return ("float", None, True, what)


# (kind, lower bound, lower inclusive, expectation text) per key path. kind: "float", "int",
# "choice:<a>|<b>", "floats6".
FIELD_RULES: dict[str, tuple[str, float | None, bool, str]] = {
    "plant.K_SD": _pos("a positive number [kgf·m/deg]"),
    "plant.beta": _pos("a positive number [kgf/cm²]"),
    "plant.P_s": _pos("a positive number [ksc]"),
    "plant.l_T": _pos("a positive number [cm]"),
    "plant.a": _pos("a positive number [cm²]"),
    "plant.m": _pos("a positive number [kg]"),
    "plant.b_eq": _nonneg("a number >= 0 [kgf/(cm/s)]"),
    "plant.V_o": _pos("a positive number [cm³]"),
    "plant.C_2g": _nonneg("a number >= 0 [cm³/s per ksc]"),
    "plant.Co": _pos("a positive number [cm⁴/(√kgf·s·mA)]"),
    "plant.omega_v": _pos("a positive number [rad/s]"),
    "plant.rks": _pos("a positive number [-]"),
    "plant.K_v": _pos("a positive number [mA/V]"),
    "plant.K_p": _nonneg("a number >= 0 [-]"),
    "plant.K_i": _nonneg("a number >= 0 [1/s]"),
    "plant.K_pfb": _pos("a positive number [V/cm]"),
    "plant.i_max": _pos("a positive number [mA]"),
    "plant.Q_max": _pos("a positive number [cm³/s]"),
    "plant.dead_zone": _nonneg("a number >= 0 [mA]"),
    "sensors.sigma_x_m": _nonneg("a noise σ >= 0 [V]"),
    "sensors.sigma_P_mm": _nonneg("a noise σ >= 0 [ksc]"),
    "sensors.sigma_i_cm": _nonneg("a noise σ >= 0 [mA]"),
    "sensors.noise_at": ("choice:output|plant", None, True, '"output" or "plant"'),
    "process_noise.q": (
        "floats6",
        0.0,
        True,
        "6 spectral densities >= 0 [units²/s] for w1..w6",
    ),
    "reference.mean": _finite("a finite number [cm]"),
    "reference.variance": _nonneg("a variance >= 0 [cm²]"),
    "reference.hold": _pos("a positive duration [s]"),
    "reference.cutoff_hz": _pos("a positive frequency [Hz]"),
    "reference.x0": _finite("a finite position [cm]"),
    "timing.dt": _pos("a positive plant step [s]"),
    "timing.integrator": ("choice:rk4|euler", None, True, '"rk4" or "euler"'),
    "timing.output_rate": _pos("a positive rate [Hz]"),
    "timing.t_end": _pos("a positive duration [s]"),
    "timing.steady_start": _nonneg("a time >= 0 [s]"),
    "faults.onset": _nonneg("a time >= 0 [s]"),
    "faults.full": _pos("a positive time [s]"),
    "monte_carlo.seed": ("int", 0.0, True, "an integer >= 0"),
    "monte_carlo.runs": ("int", 1.0, True, "an integer >= 1"),
}

# Sensor spans (Table 1): a bias must be smaller than the span, or the channel leaves it
# whatever the true value.
SENSOR_SPAN = {"F1": 5.0, "F2": 208.0, "F3": 10.0}


def _is_number(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def check_field(path: str, value: Any) -> Any:
    """Check one value against the rule of key path ``path``; return it normalised.

    Raises
    ------
    ConfigError
        ``"<path> = <value>: expected <what>"``.
    """
    kind, low, incl, what = FIELD_RULES[path]

    def bad() -> ConfigError:
        return ConfigError(f"{path} = {value!r}: expected {what}")

    if kind.startswith("choice:"):
        if not isinstance(value, str) or value not in kind[7:].split("|"):
            raise bad()
        return value
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            raise bad()
        if low is not None and value < low:
            raise bad()
        return int(value)
    if kind == "floats6":
        if isinstance(value, str) or not hasattr(value, "__len__") or len(value) != 6:
            raise bad()
        out = []
        for v in value:
            if not _is_number(v) or not math.isfinite(v) or v < 0.0:
                raise bad()
            out.append(float(v))
        return tuple(out)
    if not _is_number(value) or not math.isfinite(value):
        raise bad()
    if low is not None and (value < low or (value == low and not incl)):
        raise bad()
    return float(value)


def validate_section(section: str, spec: Any) -> None:
    """Validate (and normalise in place) every field of one frozen spec instance."""
    for name, rule_path in ((n, f"{section}.{n}") for n in spec.__dataclass_fields__):
        if rule_path not in FIELD_RULES:
            continue
        value = check_field(rule_path, getattr(spec, name))
        object.__setattr__(spec, name, value)


def _divides(step: float, period: float) -> bool:
    n = round(period / step)
    return n >= 1 and abs(n * step - period) <= 1e-9 * period


def validate_scenario(sc: Scenario) -> None:
    """Checks across sections (each section validated itself on construction).

    Raises
    ------
    ConfigError
        A plant step that does not divide the output period or the reference hold, a run length
        that is not a whole number of output periods, a steady window or fault ramp out of order,
        an equilibrium the plant cannot hold.
    """
    t = sc.timing
    period = 1.0 / t.output_rate
    if not _divides(t.dt, period):
        raise ConfigError(
            f"timing.dt = {t.dt!r}: expected a step that divides the output period "
            f"1/timing.output_rate = {period!r} s a whole number of times"
        )
    if not _divides(t.dt, sc.reference.hold):
        raise ConfigError(
            f"timing.dt = {t.dt!r}: expected a step that divides reference.hold = "
            f"{sc.reference.hold!r} s a whole number of times"
        )
    if not _divides(period, t.t_end):
        raise ConfigError(
            f"timing.t_end = {t.t_end!r}: expected a whole number of output periods ({period!r} s)"
        )
    if t.steady_start >= t.t_end:
        raise ConfigError(
            f"timing.steady_start = {t.steady_start!r}: expected a time before timing.t_end = "
            f"{t.t_end!r}"
        )
    if sc.faults.full <= sc.faults.onset:
        raise ConfigError(
            f"faults.full = {sc.faults.full!r}: expected a time after faults.onset = "
            f"{sc.faults.onset!r}"
        )
    if t.t_end / t.dt > 5e8:
        raise ConfigError(
            f"timing.dt = {t.dt!r}: expected at most 5e8 plant steps per run "
            f"(timing.t_end / timing.dt = {t.t_end / t.dt:.3g})"
        )
    from ehafdi.scenario.equilibrium import equilibrium

    equilibrium(sc)  # raises when the plant cannot hold x0
