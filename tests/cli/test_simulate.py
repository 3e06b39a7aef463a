"""`ehafdi simulate`: summary (rich and JSON), npz, plot, and one-line errors with exit code 2."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ehafdi.plant import simulate
from ehafdi.scenario import FaultCase, load_scenario


@pytest.fixture
def short_file(tmp_path):
    f = tmp_path / "short.toml"
    f.write_text("[timing]\nt_end = 9.0\nsteady_start = 8.5\n")
    return f


def test_json_summary_npz_and_plot(tmp_path, short_file, cli):
    npz, png = tmp_path / "o.npz", tmp_path / "o.png"
    code, out, err = cli(
        "simulate",
        "--scenario",
        str(short_file),
        "--fault",
        "F2=5",
        "--runs",
        "2",
        "--seed",
        "11",
        "--out",
        str(npz),
        "--plot",
        str(png),
        "--json",
    )
    assert code == 0, err
    summary = json.loads(out)
    assert summary["fault"] == "F2=+5" and summary["runs"] == [0, 1] and summary["seed"] == 11
    # the npz holds exactly what the Python API gives for the same inputs
    sc = load_scenario(short_file)
    from dataclasses import replace

    sc = replace(sc, monte_carlo=replace(sc.monte_carlo, seed=11))
    sim = simulate(sc, FaultCase("F2", 5.0), runs=2)
    data = np.load(npz)
    assert np.array_equal(data["P_mm"], sim.measurements["P_mm"])
    assert np.array_equal(data["x"], sim.states["x"])
    assert data["t"][1] == pytest.approx(1e-3)
    r = summary["ranges"]["P_m"]
    assert r["min"] == pytest.approx(float(sim.states["P_m"].min()))
    assert summary["time"]["spool in dead zone"]["max_s"] == pytest.approx(
        float(sim.time_in_dead_zone.max())
    )
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_rich_summary(short_file, cli):
    code, out, _ = cli("simulate", "--scenario", str(short_file))
    assert code == 0
    for word in ("x_m", "P_m", "i_c", "saturated", "dead zone"):
        assert word in out


@pytest.mark.parametrize(
    ("args", "piece"),
    [
        (["--fault", "F9=1"], "F1"),
        (["--fault", "F1=abc"], "not a number"),
        (["--fault", "F4=-5000"], "K_SD would be"),
        (["--scenario", "/nonexistent/s.toml"], "not found"),
        (["--runs", "0"], "--runs 0"),
        (["--seed", "-3"], "--seed -3"),
    ],
)
def test_bad_input_is_one_line_exit_2(args, piece, cli):
    code, _out, err = cli("simulate", *args)
    assert code == 2
    assert err.startswith("error:") and err.count("\n") == 1
    assert piece in err


def test_malformed_scenario_in_a_subprocess(tmp_path, cli_process):
    f = tmp_path / "bad.toml"
    f.write_text("[timing]\nt_end = 9.0\nintegrator = rk4\n")  # unquoted string
    p = cli_process("simulate", "--scenario", str(f))
    assert p.returncode == 2
    assert "Traceback" not in p.stderr
    assert "bad.toml:3:" in p.stderr and p.stderr.strip().count("\n") == 0
