"""Specs validate themselves; --fault parsing and physical fault checks; the fingerprint."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from ehafdi.errors import ConfigError
from ehafdi.scenario import (
    NF,
    FaultCase,
    Scenario,
    parse_fault,
    validate_fault,
)
from ehafdi.scenario.spec import MonteCarloSpec, PlantParams, TimingSpec


def test_specs_reject_bad_values_on_construction():
    with pytest.raises(ConfigError, match=r"plant\.m = 0.0: expected a positive number"):
        PlantParams(m=0.0)
    with pytest.raises(ConfigError, match=r"timing\.dt = inf"):
        TimingSpec(dt=math.inf)
    with pytest.raises(ConfigError, match=r"timing\.dt = 3e-05: expected a step that divides"):
        Scenario(timing=TimingSpec(dt=3e-5))
    with pytest.raises(ConfigError, match="plant: expected a PlantParams"):
        Scenario(plant={"K_SD": 1.0})  # type: ignore[arg-type]
    # ints are accepted for floats and normalised
    assert PlantParams(K_SD=900).K_SD == 900.0


@pytest.mark.parametrize(
    ("text", "case"),
    [
        ("F1=0.09", FaultCase("F1", 0.09)),
        (" f4 = 100 ", FaultCase("F4", 100.0)),
        ("F5=-2000", FaultCase("F5", -2000.0)),
        ("NF", NF),
        ("nf", NF),
    ],
)
def test_parse_fault(text, case):
    assert parse_fault(text) == case


@pytest.mark.parametrize(
    ("text", "pieces"),
    [
        ("F9=1", ["unknown fault code 'F9'", "F1", "F2", "F3", "F4", "F5"]),
        ("F1=abc", ["'abc' is not a number", "F1=0.11"]),
        ("F1=nan", ["finite"]),
        ("F1", ["CODE=MAGNITUDE"]),
        ("=3", ["CODE=MAGNITUDE"]),
    ],
)
def test_parse_fault_errors(text, pieces):
    with pytest.raises(ConfigError) as info:
        parse_fault(text)
    for p in pieces:
        assert p in str(info.value)


@pytest.mark.parametrize(
    ("case", "piece"),
    [
        (FaultCase("F4", -5000.0), "K_SD would be -4200"),
        (FaultCase("F4", -800.0), "K_SD would be 0"),
        (FaultCase("F5", -7000.0), "β would be 0"),
        (FaultCase("F1", 5.0), "|magnitude| < 5 V"),
        (FaultCase("F2", -300.0), "|magnitude| < 208 ksc"),
        (FaultCase("F3", 10.0), "|magnitude| < 10 mA"),
        (FaultCase("F7", 1.0), "unknown fault code"),
    ],
)
def test_non_physical_faults(case, piece):
    with pytest.raises(ConfigError) as info:
        validate_fault(case, Scenario())
    assert piece in str(info.value)


def test_table1_magnitudes_are_all_valid():
    from ehafdi.scenario import FAULTS

    for code, info in FAULTS.items():
        for m in info.magnitudes:
            assert validate_fault(FaultCase(code, m), Scenario()) == FaultCase(code, m)
    assert validate_fault(FaultCase("F4", 150.0), Scenario())  # Fig. 11 uses +150


def test_fingerprint_is_stable_and_covers_what_determines_the_numbers():
    base = Scenario()
    fp = base.fingerprint()
    assert len(fp) == 64 and fp == Scenario().fingerprint()
    # what a run's numbers depend on changes it ...
    assert replace(base, plant=PlantParams(K_SD=801.0)).fingerprint() != fp
    assert replace(base, monte_carlo=MonteCarloSpec(seed=1)).fingerprint() != fp
    assert replace(base, timing=TimingSpec(integrator="euler")).fingerprint() != fp
    # ... the number of runs and the analysis window do not
    assert replace(base, monte_carlo=MonteCarloSpec(runs=3)).fingerprint() == fp
    assert replace(base, timing=TimingSpec(steady_start=9.0)).fingerprint() == fp
