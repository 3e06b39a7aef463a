"""``ehafdi estimators``: lists name, origin, consumed signals and residuals; bad plugins give one
error line naming the plugin and exit code 2 while the others are still listed."""

from __future__ import annotations

import json

import pytest
from cli_plugin_fakes import DIFF, RAISES, WRONG_SHAPE, plugin_dir


@pytest.fixture(autouse=True)
def _no_env_plugins(monkeypatch):
    monkeypatch.delenv("EHAFDI_PLUGINS", raising=False)


def test_json_lists_the_builtins_with_their_origin(cli):
    code, out, err = cli("estimators", "--json")
    assert code == 0, err
    doc = json.loads(out)
    by_name = {e["name"]: e for e in doc["estimators"]}
    assert by_name["E1"]["residuals"] == ["Rx1", "Rp1", "K1", "B1"]
    assert by_name["E2"]["residuals"] == ["Rx2", "Rp2", "K2", "B2"]
    assert by_name["E3"]["residuals"] == ["Rx3", "K3"]
    assert by_name["E3"]["origin"].startswith("ehafdi ") and by_name["E3"]["plugin"] == "dekf"
    assert set(by_name["E3"]["consumes"]) == {"x_m", "P_mm"}
    assert "fast" in by_name["E1"]["presets"]  # the fast-tracking preset
    assert doc["errors"] == []


def test_directory_plugin_listed_with_its_file(tmp_path, cli):
    d = plugin_dir(tmp_path / "p", diff=DIFF)
    code, out, _ = cli("estimators", "--plugins", str(d), "--json")
    assert code == 0
    (dx,) = [e for e in json.loads(out)["estimators"] if e["name"] == "Dx"]
    assert dx["origin"] == str((d / "diff.py").resolve())
    assert dx["consumes"] == ["x_m", "x_c"] and dx["residuals"] == ["Rdx"]
    assert dx["config"] == {"rate": None} and dx["presets"] == ["default"]
    code, out, _ = cli("estimators", "--plugins", str(d))
    assert code == 0 and "Dx" in out and "Rdx" in out and "E1" in out


def test_env_var_plugins(tmp_path, monkeypatch, cli):
    monkeypatch.setenv("EHAFDI_PLUGINS", str(plugin_dir(tmp_path / "e", diff=DIFF)))
    code, out, _ = cli("estimators", "--json")
    assert code == 0 and "Dx" in {e["name"] for e in json.loads(out)["estimators"]}


def test_missing_plugin_directory(tmp_path, cli, one_error_line):
    code, _out, err = cli("estimators", "--plugins", str(tmp_path / "no"))
    assert code == 2
    line = one_error_line(err)
    assert "plugin directory" in line and "does not exist" in line


def test_plugin_whose_register_raises(tmp_path, cli, one_error_line):
    d = plugin_dir(tmp_path / "p", diff=DIFF, raises=RAISES)
    code, out, err = cli("estimators", "--plugins", str(d))
    assert code == 2
    line = one_error_line(err)
    assert "plugin 'raises'" in line and "RuntimeError: boom in register" in line
    assert str(d / "raises.py") in line
    assert "Dx" in out and "E1" in out  # the others still load and are listed


def test_json_reports_load_errors(tmp_path, cli):
    d = plugin_dir(tmp_path / "p", raises=RAISES)
    code, out, _err = cli("estimators", "--plugins", str(d), "--json")
    assert code == 2
    (e,) = json.loads(out)["errors"]
    assert e["plugin"] == "raises" and "boom in register" in e["error"]


def test_check_catches_a_plugin_returning_the_wrong_shape(tmp_path, cli, one_error_line):
    d = plugin_dir(tmp_path / "p", wrong=WRONG_SHAPE)
    code, out, err = cli("estimators", "--plugins", str(d), "--check")
    assert code == 2
    line = one_error_line(err)
    assert "estimator Wrong (plugin 'wrong'" in line and "shape (2, 1, 1999)" in line
    assert "FAILED" in out and "ok" in out  # the built-ins pass, the plugin does not


def test_a_real_process_prints_one_line_and_exits_2(tmp_path, cli_process, one_error_line):
    d = plugin_dir(tmp_path / "p", raises=RAISES)
    env = {"PATH": "/usr/bin:/bin", "COLUMNS": "200"}
    proc = cli_process("estimators", "--plugins", str(d), env=env)
    assert proc.returncode == 2, proc.stderr
    assert "plugin 'raises'" in one_error_line(proc.stderr)


# --- presets, config validation, residual units -------------------------------------------------

TUNED = """
from dataclasses import dataclass
from ehafdi.errors import ConfigError
from ehafdi.estimators import Estimator, EstimatorConfig

@dataclass(frozen=True)
class Cfg(EstimatorConfig):
    tau: float = 0.5  # low-pass time constant [s]
    PRESETS = {"default": {}, "slow": {"tau": 2.0}}

    def validate(self):
        super().validate()
        if not self.tau > 0:
            raise ConfigError(f"tau = {self.tau!r}: expected a time constant > 0 s")

class Tuned(Estimator):
    name = "P1"
    consumes = ("x_m", "x_c")
    residuals = ("Rt",)
    Config = Cfg
    units = {"Rt": "V"}
    descriptions = {"Rt": "x_m minus x_c, low-passed"}

    def run(self, measurements):
        u = self.inputs(measurements)
        return self.output((u["x_m"] - u["x_c"])[:, None, :], u)

def register(registry):
    registry.add(Tuned)
"""

PRESETS_ON_CLASS = TUNED.replace(
    "    Config = Cfg\n", '    Config = Cfg\n    PRESETS = {"fast": {"tau": 0.1}}\n'
)
BAD_PRESET = TUNED.replace('"slow": {"tau": 2.0}', '"slow": {"tau": -2.0}')
BAD_UNITS = TUNED.replace('units = {"Rt": "V"}', 'units = {"Rq": "V"}')


def test_units_descriptions_and_presets_listed(tmp_path, cli):
    d = plugin_dir(tmp_path / "p", tuned=TUNED)
    code, out, err = cli("estimators", "--plugins", str(d), "--json")
    assert code == 0, err
    (p1,) = [e for e in json.loads(out)["estimators"] if e["name"] == "P1"]
    assert p1["units"] == {"Rt": "V"} and p1["descriptions"] == {"Rt": "x_m minus x_c, low-passed"}
    assert p1["presets"] == ["default", "slow"] and p1["config"] == {"rate": None, "tau": 0.5}


@pytest.mark.parametrize(
    "source, needle",
    [
        (PRESETS_ON_CLASS, "PRESETS is set on the Estimator class"),
        (BAD_PRESET, "preset 'slow' is invalid: tau = -2.0"),
        (BAD_UNITS, "units names ['Rq']"),
    ],
)
def test_misplaced_or_invalid_presets_and_units_are_load_errors(
    source, needle, tmp_path, cli, one_error_line
):
    d = plugin_dir(tmp_path / "p", tuned=source)
    code, _out, err = cli("estimators", "--plugins", str(d))
    assert code == 2
    line = one_error_line(err)
    assert needle in line and "P1" in line


@pytest.mark.parametrize(
    "setting, needle",
    [("P1.tau=-1", "tau = -1.0: expected a time constant > 0 s"), ("P1.tau=nan", "finite")],
)
def test_set_is_validated_by_the_config_hook(setting, needle, tmp_path, cli, one_error_line):
    d = plugin_dir(tmp_path / "p", tuned=TUNED)
    code, _, err = cli(
        "residuals", "--plugins", str(d), "--estimators", "P1", "--set", setting, "--jobs", "1"
    )
    assert code == 2
    line = one_error_line(err)
    assert line.startswith("error: --set") and needle in line
