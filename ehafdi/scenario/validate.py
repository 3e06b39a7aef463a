"""Validation of scenario specs and fault cases; every failure is a ConfigError naming the key path.

Each spec dataclass validates itself on construction (``plant.K_SD = -5.0: expected ...``); the
scenario adds the checks that involve several sections (the plant step must divide the output
period and the reference hold). :func:`parse_fault` / :func:`validate_fault` serve every command
that takes ``--fault F1=0.09``.
"""

from __future__ import annotations

import math
import re

from ehafdi.errors import ConfigError
from ehafdi.scenario.checks import (
    FIELD_RULES,
    SENSOR_SPAN,
    _is_number,
    check_field,
    validate_scenario,
    validate_section,
)
from ehafdi.scenario.spec import FAULTS, NF, FaultCase, Scenario

__all__ = [
    "FIELD_RULES",
    "SENSOR_SPAN",
    "check_field",
    "parse_fault",
    "validate_fault",
    "validate_scenario",
    "validate_section",
]


_FAULT_RE = re.compile(r"^\s*([A-Za-z0-9_]+)\s*=\s*(.*?)\s*$")

K_SD_MAX_FACTOR = 2.0
"""F4 may at most double the seal stiffness K_SD: the paper's F4 goes to +12.5 %; beyond twice
the nominal the loaded pressure leaves the supply range (F4 = +5000 puts P_m at 264 ksc with
P_s = 210 ksc)."""

BETA_MAX = 17000.0
"""Largest effective bulk modulus after F5 [kgf/cm²]: about 1.7 GPa, degassed mineral oil in a
rigid line (entrained air and hose compliance only lower it). F5 = +1e9 made the plant stiff
beyond its RK4 step and gave NaN signals."""


def _shown(text: str, limit: int = 40) -> str:
    """``repr(text)``, cut to ``limit`` characters (an echoed value never floods the line)."""
    return repr(text) if len(text) <= limit else f"{text[:limit]!r}… ({len(text)} characters)"


def parse_fault(text: str) -> FaultCase:
    """Parse ``"F1=0.09"`` (or ``"NF"``) into a :class:`FaultCase`; magnitudes in Table 1 units.

    Raises
    ------
    ConfigError
        Unknown code (lists F1–F5), a magnitude that is not a finite number, bad syntax.
    """
    if not isinstance(text, str):
        raise ConfigError(f"fault {text!r}: expected text such as F1=0.09 or NF", param="fault")
    s = text.strip()
    if s.upper() == "NF":
        return NF
    m = _FAULT_RE.match(s)
    codes = ", ".join(f"{c} ({FAULTS[c].description}, {FAULTS[c].unit})" for c in FAULTS)
    if m is None:
        raise ConfigError(
            f"fault {_shown(text)}: expected CODE=MAGNITUDE such as F1=0.09 (codes: {codes}) or NF",
            param="fault",
        )
    code, mag = m.group(1).upper(), m.group(2)
    if code not in FAULTS:
        raise ConfigError(
            f"fault {_shown(text)}: unknown fault code {_shown(m.group(1), 10)}; "
            f"expected one of {codes}",
            param="fault",
        )
    try:
        value = float(mag)
    except ValueError:
        raise ConfigError(
            f"fault {_shown(text)}: magnitude {_shown(mag, 20)} is not a number; expected e.g. "
            f"{code}={FAULTS[code].largest:g} [{FAULTS[code].unit}]",
            param="fault",
        ) from None
    if not math.isfinite(value):
        raise ConfigError(f"fault {_shown(text)}: magnitude must be a finite number", param="fault")
    return FaultCase(code, value)


def validate_fault(case: FaultCase, scenario: Scenario) -> FaultCase:
    """Check that a fault case is physical for ``scenario``; return it unchanged.

    K_SD and β must stay positive after the fault; a sensor bias must be smaller than the span of
    its sensor (0–5 V, 0–208 ksc, ±10 mA), or the channel leaves its span whatever the plant does.

    Raises
    ------
    ConfigError
        Naming the fault, its value and the admissible range.
    """
    if case.fault is None:
        return case
    if case.fault not in FAULTS:
        codes = ", ".join(FAULTS)
        raise ConfigError(
            f"fault {case.fault!r}: unknown fault code; expected one of {codes}", param="fault"
        )
    mag = case.magnitude
    info = FAULTS[case.fault]
    if not _is_number(mag) or not math.isfinite(mag):
        raise ConfigError(f"fault {case.label}: magnitude must be a finite number", param="fault")
    k_sd, beta = scenario.plant.K_SD, scenario.plant.beta
    if case.fault == "F4" and not 0.0 < k_sd + mag <= K_SD_MAX_FACTOR * k_sd:
        raise ConfigError(
            f"fault {case.label}: K_SD would be {k_sd + mag:g} {info.unit} after the fault; "
            f"expected {-k_sd:g} < magnitude ≤ {(K_SD_MAX_FACTOR - 1) * k_sd:g} {info.unit} "
            f"(K_SD stays positive and at most {K_SD_MAX_FACTOR:g}× its {k_sd:g})",
            param="fault",
        )
    if case.fault == "F5" and not 0.0 < beta + mag <= max(BETA_MAX, beta):
        raise ConfigError(
            f"fault {case.label}: β would be {beta + mag:g} {info.unit} after the fault; "
            f"expected {-beta:g} < magnitude ≤ {max(BETA_MAX, beta) - beta:g} {info.unit} "
            f"(β stays positive and at most {BETA_MAX:g} {info.unit}, about 1.7 GPa, degassed oil)",
            param="fault",
        )
    if case.fault in SENSOR_SPAN and abs(mag) >= SENSOR_SPAN[case.fault]:
        span = SENSOR_SPAN[case.fault]
        raise ConfigError(
            f"fault {case.label}: a bias of {mag:g} {info.unit} takes {info.variable} out of its "
            f"sensor span; expected |magnitude| < {span:g} {info.unit}",
            param="fault",
        )
    return case
