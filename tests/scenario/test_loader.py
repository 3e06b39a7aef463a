"""Scenario TOML: the default round-trips, partial files keep defaults, every bad input is one
ConfigError naming file, line, key path, value and what was expected."""

from __future__ import annotations

import tomllib
from dataclasses import replace

import pytest

from ehafdi.errors import ConfigError
from ehafdi.scenario import (
    Scenario,
    load_scenario,
    scenario_from_toml,
    scenario_to_toml,
)
from ehafdi.scenario.spec import PlantParams, ProcessNoise, TimingSpec


def test_default_round_trips_exactly():
    text = scenario_to_toml(Scenario())
    assert scenario_from_toml(text) == Scenario()
    assert tomllib.loads(text)["plant"]["omega_v"] == Scenario().plant.omega_v  # bits of 2π·100


def test_edited_scenario_round_trips():
    sc = replace(
        Scenario(),
        plant=PlantParams(K_SD=812.5, beta=6543.21),
        timing=TimingSpec(dt=2e-5, integrator="euler", t_end=4.0, steady_start=3.0),
        process_noise=ProcessNoise(q=(0.0, 1e-3, 0.5, 0.0, 0.0, 2.0)),
    )
    assert scenario_from_toml(scenario_to_toml(sc)) == sc


def test_partial_file_keeps_defaults(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text("[plant]\nK_SD = 900\n[monte_carlo]\nseed = 5\n")
    sc = load_scenario(f)
    assert sc.plant.K_SD == 900.0 and isinstance(sc.plant.K_SD, float)
    assert sc.monte_carlo.seed == 5
    assert sc.timing == TimingSpec()
    assert load_scenario(None) == Scenario()


@pytest.mark.parametrize(
    ("text", "pieces"),
    [
        ("[plant]\nK_SD = -5\n", ["s.toml:2", "plant.K_SD = -5", "positive"]),
        ("[plant]\n\nbeta = nan\n", ["s.toml:3", "plant.beta = nan", "positive"]),
        ("[plant]\nK_XX = 1\n", ["s.toml:2", "unknown key plant.K_XX", "K_SD"]),
        ("[plants]\nK_SD = 1\n", ["s.toml:1", "unknown section 'plants'", "plant"]),
        ("[timing]\ndt = 3e-5\n", ["s.toml:2", "timing.dt = 3e-05", "divides the output period"]),
        ("[reference]\nhold = 0.100005\n", ["timing.dt = 1e-05", "reference.hold"]),
        ("[timing]\ndt = -1e-5\n", ["s.toml:2", "timing.dt = -1e-05", "positive"]),
        ("[timing]\nintegrator = 'rk5'\n", ["timing.integrator = 'rk5'", '"rk4" or "euler"']),
        ("[timing]\nt_end = 'long'\n", ["timing.t_end = 'long'", "positive duration"]),
        ("[timing]\nsteady_start = 20.0\n", ["timing.steady_start = 20.0", "before"]),
        ("[sensors]\nsigma_P_mm = -2.0\n", ["sensors.sigma_P_mm = -2.0", ">= 0"]),
        ("[sensors]\nnoise_at = 'adc'\n", ["sensors.noise_at", '"output" or "plant"']),
        ("[process_noise]\nq = [1.0, 2.0]\n", ["process_noise.q", "6 spectral densities"]),
        ("[monte_carlo]\nseed = 1.5\n", ["monte_carlo.seed = 1.5", "integer"]),
        ("[monte_carlo]\nruns = true\n", ["monte_carlo.runs = True", "integer"]),
        ("[faults]\nonset = 9.0\nfull = 8.0\n", ["faults.full = 8.0", "after faults.onset"]),
        ("[reference]\nx0 = 50.0\n", ["s.toml:2", "reference.x0 = 50.0", "supply pressure"]),
        ("plant = 3\n", ["plant = 3", "table"]),
        ("[plant\nK_SD = 1\n", ["s.toml:1:", "invalid TOML"]),
        ("[plant]\nK_SD = = 1\n", ["s.toml:2:", "invalid TOML"]),
    ],
)
def test_bad_files_name_file_line_key_value_and_expectation(tmp_path, text, pieces):
    f = tmp_path / "s.toml"
    f.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_scenario(f)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(str(f)[: -len("s.toml")])
    for piece in pieces:
        assert piece in msg, (piece, msg)


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_scenario(tmp_path / "nope.toml")
    with pytest.raises(ConfigError, match="directory"):
        load_scenario(tmp_path)
