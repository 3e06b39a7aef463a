"""``ehafdi residuals``: fault vs the same seed without fault over the steady window, npz, plot,
and one-line errors (exit code 2) for unknown estimators and broken plugins."""

from __future__ import annotations

import json

import numpy as np
import pytest
from cli_plugin_fakes import DIFF, RAISES, WRONG_SHAPE, plugin_dir


@pytest.fixture
def plugins(tmp_path, monkeypatch):
    monkeypatch.delenv("EHAFDI_PLUGINS", raising=False)
    return plugin_dir(tmp_path / "plugins", diff=DIFF)


def test_sensor_bias_shift_is_exact_and_files_are_written(plugins, tmp_path, cli, monkeypatch):
    # exact residuals (the bank's default float32 storage rounds each value by ≤ 2⁻²⁴ relative)
    monkeypatch.setenv("EHAFDI_BANK_STORAGE", "float64")
    npz, png = tmp_path / "r.npz", tmp_path / "r.png"
    args = ["residuals", "--fault", "F1=0.09", "--estimators", "Dx", "--plugins", str(plugins)]
    args += ["--runs", "2", "--seed", "7", "--json", "--out", str(npz), "--plot", str(png)]
    code, out, err = cli(*args)
    assert code == 0, err
    doc = json.loads(out)
    assert doc["fault"] == "F1=+0.09" and doc["seed"] == 7 and doc["runs"] == [0, 1]
    assert doc["window"] == {"start": 8.0, "end": 12.0}
    r = doc["residuals"]["Rdx"]
    # F1 biases x_m only and the noise is common to both cases, so Rdx = x_m − x_c moves by
    # exactly the full bias over the steady window (1e-12: float rounding of the subtraction).
    assert r["shift"] == pytest.approx(0.09, abs=1e-12)
    assert r["fault_mean"] - r["nominal_mean"] == pytest.approx(0.09, abs=1e-12)
    assert r["fault_std"] == pytest.approx(r["nominal_std"], rel=1e-9)
    assert r["shift_se"] == pytest.approx(0.0, abs=1e-12) and r["identical"] is False
    assert r["estimator"] == "Dx" and doc["estimators"]["Dx"]["origin"].endswith("diff.py")

    z = np.load(npz)
    assert z["fault"].shape == (2, 1, 12000) and list(z["names"]) == ["Rdx"]
    assert str(z["case"]) == "F1=+0.09" and int(z["seed"]) == 7
    d = z["fault"] - z["nominal"]
    np.testing.assert_allclose(d[..., 8000:], 0.09, atol=1e-12)
    np.testing.assert_array_equal(d[..., :6000], 0.0)  # before the onset: bit-identical
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_no_fault_compares_with_itself(plugins, cli):
    args = ["residuals", "--fault", "NF", "--estimators", "Dx", "--plugins", str(plugins)]
    code, out, _ = cli(*args, "--json")
    r = json.loads(out)["residuals"]["Rdx"]
    assert code == 0 and r["shift"] == 0.0 and r["identical"] is True


def test_table_marks_residuals_identical_to_nf(plugins, cli):
    args = ["residuals", "--fault", "F3=1", "--estimators", "Dx", "--plugins", str(plugins)]
    code, out, _ = cli(*args)
    assert code == 0
    assert "F3=+1 vs NF" in out and "Rdx" in out and "= NF" in out


def test_builtin_e3_is_bit_identical_under_a_current_sensor_fault(cli):
    # E3 reads x_m and P_mm only; F3 biases i_cm, which the plant's loop does not use.
    args = ["residuals", "--fault", "F3=1.0", "--estimators", "E3", "--json"]
    code, out, err = cli(*args)
    assert code == 0, err
    res = json.loads(out)["residuals"]
    assert list(res) == ["Rx3", "K3"] and all(r["identical"] for r in res.values())


def test_unknown_estimator_lists_the_known_ones(cli, one_error_line):
    code, _, err = cli("residuals", "--estimators", "E1,E9")
    assert code == 2
    line = one_error_line(err)
    assert "unknown estimator 'E9'" in line and "known estimators: E1, E2, E3" in line


def test_plugin_returning_the_wrong_shape(plugins, cli, one_error_line):
    plugin_dir(plugins, wrong=WRONG_SHAPE)
    args = ["residuals", "--estimators", "Wrong", "--plugins", str(plugins), "--runs", "2"]
    code, _, err = cli(*args)
    assert code == 2
    line = one_error_line(err)
    assert "estimator Wrong (plugin" in line and "wrong.py" in line
    # the bank computes whole chunks (8 runs) even when 2 are asked for
    assert "shape (8, 1, 11999), expected (8, 1, 12000)" in line


def test_plugin_whose_register_raises(plugins, cli, one_error_line):
    plugin_dir(plugins, raises=RAISES)
    # asking for what the broken plugin should have provided: one line naming it
    args = ["residuals", "--estimators", "Boom", "--plugins", str(plugins)]
    code, _, err = cli(*args)
    assert code == 2
    line = one_error_line(err)
    assert "unknown estimator 'Boom'" in line and "plugin 'raises'" in line
    # the others still work; the broken plugin is reported after the results
    args = ["residuals", "--estimators", "Dx", "--plugins", str(plugins), "--json"]
    code, out, err = cli(*args)
    assert code == 0 and "Rdx" in json.loads(out)["residuals"]
    assert err.startswith("warning: plugin 'raises'") and "boom in register" in err


def test_missing_plugin_directory(tmp_path, cli, one_error_line):
    code, _, err = cli("residuals", "--plugins", str(tmp_path / "x"))
    assert code == 2 and "does not exist" in one_error_line(err)


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["--fault", "F9=1"], "unknown fault code"),
        (["--fault", "F1=abc"], "is not a number"),
        (["--runs", "0"], "--runs 0"),
        (["--seed", "-1"], "--seed -1"),
        (["--estimators", ","], "expected names"),
        (["--out", "r.txt"], "ending in .npz"),
        (["--plot", "r.bmp"], ".png, .svg or .pdf"),
    ],
)
def test_bad_options(args, match, plugins, tmp_path, monkeypatch, cli, one_error_line):
    monkeypatch.chdir(tmp_path)
    base = ["residuals", "--estimators", "Dx", "--plugins", str(plugins)]
    code, _, err = cli(*base, *args)
    assert code == 2
    assert match in one_error_line(err)


def test_set_changes_a_config_field(plugins, cli, monkeypatch):
    monkeypatch.setenv("EHAFDI_BANK_STORAGE", "float64")  # exact residuals
    args = ["residuals", "--estimators", "Dx", "--plugins", str(plugins), "--json"]
    code, out, err = cli(*args, "--set", "Dx.rate=500")
    assert code == 0, err
    doc = json.loads(out)
    assert doc["rate"] == 500.0 and doc["samples"] == 6000  # decimated by 2
    assert doc["residuals"]["Rdx"]["shift"] == pytest.approx(0.09, abs=1e-12)


def test_fast_preset_reaches_the_builtins(cli):
    args = ["residuals", "--estimators", "E3", "--fault", "F4=100", "--json"]
    shifts = {}
    for extra in ([], ["--preset", "fast"], ["--preset", "E3=fast"]):
        code, out, err = cli(*args, *extra)
        assert code == 0, err
        shifts[" ".join(extra)] = json.loads(out)["residuals"]["K3"]["shift"]
    # issue 3: with the fast-tracking preset F4 +100 moves K3 to about −100 (within ±25 %)
    assert -125 < shifts["--preset fast"] < -75
    assert shifts["--preset fast"] == shifts["--preset E3=fast"] != shifts[""]


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["--set", "Dx.rate"], "expected NAME.FIELD=VALUE"),
        (["--set", "Dx.gain=1"], "Dx has no setting 'gain'; settings: rate"),
        (["--set", "E1.rate=1"], "estimator 'E1' is not run"),
        (["--set", "Dx.rate=fast"], "--set Dx.rate=fast: expected None or a number"),
        (["--set", "Dx.rate=300"], "must divide the measurement rate"),
        (["--preset", "turbo"], "no estimator among ['Dx'] has a preset 'turbo'"),
        (["--preset", "Dx=turbo"], "--preset Dx=turbo: unknown estimator preset 'turbo'"),
    ],
)
def test_bad_config_options(args, match, plugins, cli, one_error_line):
    base = ["residuals", "--estimators", "Dx", "--plugins", str(plugins)]
    code, _, err = cli(*base, *args)
    assert code == 2
    assert match in one_error_line(err)


def test_scenario_file_sets_the_window_and_length(plugins, tmp_path, cli, monkeypatch):
    monkeypatch.setenv("EHAFDI_BANK_STORAGE", "float64")  # exact residuals
    toml = tmp_path / "short.toml"
    toml.write_text(
        "[timing]\nt_end = 4.0\nsteady_start = 3.0\n\n[faults]\nonset = 1.0\nfull = 2.0\n"
    )
    args = ["residuals", "--scenario", str(toml), "--estimators", "Dx", "--plugins", str(plugins)]
    code, out, err = cli(*args, "--json")
    assert code == 0, err
    doc = json.loads(out)
    assert doc["window"] == {"start": 3.0, "end": 4.0} and doc["samples"] == 4000
    assert doc["residuals"]["Rdx"]["shift"] == pytest.approx(0.09, abs=1e-12)  # default F1=0.09


def test_a_repeated_command_is_read_from_the_bank(plugins, tmp_path, cli):
    bank = tmp_path / "bank"
    args = ["residuals", "--fault", "F4=60", "--estimators", "Dx", "--plugins", str(plugins)]
    args += ["--runs", "3", "--json", "--cache-dir", str(bank)]
    code, out1, _ = cli(*args)
    assert code == 0
    chunks = sorted(bank.rglob("run/c/*"))
    assert len(chunks) == 2  # F4 and NF, one chunk of 8 runs each
    stamps = [p.stat().st_mtime_ns for p in chunks]
    code, out2, _ = cli(*args)
    assert code == 0 and out2 == out1
    assert sorted(bank.rglob("run/c/*")) == chunks
    assert [p.stat().st_mtime_ns for p in chunks] == stamps  # read, not written again
    code, info, _ = cli("bank", "info", "--cache-dir", str(bank), "--json")
    cases = sorted(e["case"] for e in json.loads(info)["entries"])
    assert cases == ["F4=+60", "NF"]
