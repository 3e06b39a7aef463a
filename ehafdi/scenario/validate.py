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


def parse_fault(text: str) -> FaultCase:
    """Parse ``"F1=0.09"`` (or ``"NF"``) into a :class:`FaultCase`; magnitudes in Table 1 units.

    Raises
    ------
    ConfigError
        Unknown code (lists F1–F5), a magnitude that is not a finite number, bad syntax.
    """
    s = text.strip()
    if s.upper() == "NF":
        return NF
    m = _FAULT_RE.match(s)
    codes = ", ".join(f"{c} ({FAULTS[c].description}, {FAULTS[c].unit})" for c in FAULTS)
    if m is None:
        raise ConfigError(
            f"fault {text!r}: expected CODE=MAGNITUDE such as F1=0.09 (codes: {codes}) or NF"
        )
    code, mag = m.group(1).upper(), m.group(2)
    if code not in FAULTS:
        raise ConfigError(
            f"fault {text!r}: unknown fault code {m.group(1)!r}; expected one of {codes}"
        )
    try:
        value = float(mag)
    except ValueError:
        raise ConfigError(
            f"fault {text!r}: magnitude {mag!r} is not a number; expected e.g. "
            f"{code}={FAULTS[code].largest:g} [{FAULTS[code].unit}]"
        ) from None
    if not math.isfinite(value):
        raise ConfigError(f"fault {text!r}: magnitude must be a finite number")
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
        raise ConfigError(f"fault {case.fault!r}: unknown fault code; expected one of {codes}")
    mag = case.magnitude
    info = FAULTS[case.fault]
    if not _is_number(mag) or not math.isfinite(mag):
        raise ConfigError(f"fault {case.label}: magnitude must be a finite number")
    if case.fault == "F4" and scenario.plant.K_SD + mag <= 0.0:
        raise ConfigError(
            f"fault {case.label}: K_SD would be {scenario.plant.K_SD + mag:g} {info.unit} after the "
            f"fault; expected a magnitude > {-scenario.plant.K_SD:g} (K_SD stays positive)"
        )
    if case.fault == "F5" and scenario.plant.beta + mag <= 0.0:
        raise ConfigError(
            f"fault {case.label}: β would be {scenario.plant.beta + mag:g} {info.unit} after the "
            f"fault; expected a magnitude > {-scenario.plant.beta:g} (β stays positive)"
        )
    if case.fault in SENSOR_SPAN and abs(mag) >= SENSOR_SPAN[case.fault]:
        span = SENSOR_SPAN[case.fault]
        raise ConfigError(
            f"fault {case.label}: a bias of {mag:g} {info.unit} takes {info.variable} out of its "
            f"sensor span; expected |magnitude| < {span:g} {info.unit}"
        )
    return case
