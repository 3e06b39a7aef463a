"""`ehafdi scenario show` prints TOML that round-trips; `scenario check` validates a file."""

from __future__ import annotations

import json

from ehafdi.scenario import Scenario, scenario_from_toml


def test_show_round_trips(tmp_path, cli):
    code, out, _ = cli("scenario", "show")
    assert code == 0
    assert scenario_from_toml(out) == Scenario()
    f = tmp_path / "s.toml"
    f.write_text(out.replace("K_SD = 800.0", "K_SD = 850.0"))
    code, out, _ = cli("scenario", "check", str(f))
    assert code == 0 and "valid scenario" in out
    code, out, _ = cli("scenario", "show", "--scenario", str(f), "--json")
    assert json.loads(out)["plant"]["K_SD"] == 850.0


def test_check_bad_file_is_one_line_exit_2(tmp_path, cli):
    f = tmp_path / "bad.toml"
    f.write_text("[timing]\ndt = 3e-5\n")
    code, _out, err = cli("scenario", "check", str(f))
    assert code == 2
    assert err.count("\n") == 1 and "bad.toml:2" in err and "timing.dt" in err


def test_malformed_toml_in_a_subprocess_has_no_traceback(tmp_path, cli_process):
    f = tmp_path / "broken.toml"
    f.write_text("[plant]\nK_SD = 800\n[timing\n")
    p = cli_process("scenario", "check", str(f))
    assert p.returncode == 2
    assert "Traceback" not in p.stderr
    assert "broken.toml:3:" in p.stderr and "invalid TOML" in p.stderr
    assert p.stderr.strip().count("\n") == 0
