"""``ehafdi system check``, ``ehafdi evaluate`` and ``ehafdi design`` from the command line.

The bank-backed tests use 16 runs of the default scenario (two chunks of 8) on a bank shared by
this module (set EHAFDI_TEST_CACHE to reuse one between sessions).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
HYP = ROOT / "hypotheses"

ONE = """name = "one"
[[detector]]
name = "DH1"
hyp = "{hyp}"
group = "F1"
thresholds = {{ Tx3 = {tx3}, Tp1 = 2.4 }}
"""


@pytest.fixture(scope="module")
def bank_dir(tmp_path_factory) -> str:
    return os.environ.get("EHAFDI_TEST_CACHE") or str(tmp_path_factory.mktemp("sysbank"))


def _system(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_check_good_and_json(cli, tmp_path):
    p = _system(tmp_path, ONE.format(hyp=HYP / "dh1.hyp", tx3=0.12))
    code, out, err = cli("system", "check", str(p))
    assert code == 0, err
    assert out.strip() == (
        f"{p}: valid system 'one': 1 detector(s), groups F1; persistence 1; no design runs stated"
    )
    code, out, _ = cli("system", "check", str(p), "--json")
    doc = json.loads(out)
    assert doc["valid"] and doc["detectors"][0]["thresholds"] == {"Tx3": 0.12, "Tp1": 2.4}


def test_shipped_systems_check(cli):
    for p in sorted((HYP / "systems").glob("*.toml")):
        code, out, err = cli("system", "check", str(p))
        assert code == 0 and "valid system" in out, err


BAD = [
    # (replace, with, the start of the error line)
    ("Tp1 = 2.4", "Tp1 = 2.4, Tq = 1", "s.toml:6:39: detector DH1: Tq is not a threshold"),
    ("Tx3 = 0.12, ", "", "s.toml:6:1: detector DH1: threshold Tx3 has no value"),
    ('group = "F1"', 'group = "F1+F8"', "s.toml:5:9: detector DH1: group = 'F1+F8': unknown fault"),
    ('name = "one"\n', 'name = "one"\npersistence = 0\n', "s.toml:2:15: persistence = 0"),
]


@pytest.mark.parametrize(("old", "new", "start"), BAD, ids=[b[2][9:40] for b in BAD])
def test_check_bad_file_one_line(cli, tmp_path, one_error_line, old, new, start):
    text = ONE.format(hyp=HYP / "dh1.hyp", tx3=0.12)
    assert old in text
    p = _system(tmp_path, text.replace(old, new, 1))
    code, out, err = cli("system", "check", str(p))
    assert code == 2 and out == ""
    line = one_error_line(err)
    assert line.removeprefix("error: ").startswith(f"{tmp_path}/{start}"), line


def test_check_unknown_residual_and_parse_error(cli, tmp_path):
    text = ONE.format(hyp=HYP / "dh1.hyp", tx3=0.12).replace(
        f'hyp = "{HYP / "dh1.hyp"}"', 'expression = "consec(Rx9 > Tx3, 2) & Rp1 < Tp1"'
    )
    code, _, err = cli("system", "check", str(_system(tmp_path, text)))
    lines = err.strip().splitlines()
    # one message line, then the source line and carets under Rx9
    assert code == 2 and len(lines) == 3, err
    assert lines[0].startswith(f"error: {tmp_path}/s.toml:4:22: unknown residual 'Rx9'")
    assert "no registered estimator produces it" in lines[0]
    assert lines[2].strip() == "^^^"
    code, _, err = cli(
        "system", "check", str(_system(tmp_path, text.replace("Rx9 > Tx3", "Rx3 >> Tx3")))
    )
    assert code == 2 and f"{tmp_path}/s.toml:4:27: unexpected '>'" in err


def test_evaluate_refuses_overlap_before_any_work(cli, tmp_path, one_error_line):
    text = ONE.format(hyp=HYP / "dh1.hyp", tx3=0.12) + "\n[design]\nruns_from = 0\nruns = 400\n"
    p = _system(tmp_path, text)
    bank = tmp_path / "bank"
    code, out, err = cli(
        "evaluate", str(p), "--runs-from", "300", "--runs", "16", "--cache-dir", str(bank)
    )
    assert code == 2 and out == ""
    line = one_error_line(err)
    assert line.startswith("error: --runs-from 300: evaluation runs 300–315 overlap the design")
    assert not bank.exists() or not any(bank.iterdir())  # nothing simulated


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (("--faults", "F1=50"), "F1"),
        (("--faults", "F7=1"), "F7"),
        (("--runs", "1"), "--runs 1"),
        (("--persist", "0"), "--persist 0"),
        (("--faults", "table1", "--faults", "F1=0.05"), "table1 stands alone"),
    ],
)
def test_evaluate_bad_options_one_line(cli, tmp_path, one_error_line, args, needle):
    p = _system(tmp_path, ONE.format(hyp=HYP / "dh1.hyp", tx3=0.12))
    code, out, err = cli("evaluate", str(p), *args, "--cache-dir", str(tmp_path / "b"))
    assert code == 2 and out == ""
    assert needle in one_error_line(err)


def test_design_bad_options_one_line(cli, tmp_path, one_error_line):
    for args, needle in (
        (("--budget", "1.5"), "budget"),
        (("--rate", "hour"), "--rate 'hour'"),
        (("--deadline", "9s"), "--deadline 9"),
        (("--hyp", str(tmp_path / "none.hyp")), "--hyp"),
        (("--out", str(tmp_path / "no" / "x.toml")), "--out"),
    ):
        code, out, err = cli("design", *args, "--cache-dir", str(tmp_path / "b"))
        assert code == 2 and out == "", (args, err)
        assert needle in one_error_line(err), (args, err)


def test_nf_false_alarm_equals_roc_per_run_pfa(cli, tmp_path, bank_dir):
    """A one-detector system's NF per-run false-alarm rate is ``ehafdi roc``'s per-run P_FA at
    the same thresholds, window ([onset, t_end)) and runs (0..15), bounds included."""
    runs = ("--runs", "16")
    code, out, err = cli(
        "roc", "--hyp", str(HYP / "dh1.hyp"), "--sweep", "Tx3=0.12,0.14", "--sweep", "Tp1=2.4",
        "--fault", "F1=0.11", *runs, "--json", "--cache-dir", bank_dir, "--jobs", "1",
    )  # fmt: skip
    assert code == 0, err
    pfa = json.loads(out)["targets"][0]["rates"]["run"]["pfa"]["NF"]
    for i, tx3 in enumerate((0.12, 0.14)):
        p = _system(tmp_path, ONE.format(hyp=HYP / "dh1.hyp", tx3=tx3), f"s{i}.toml")
        code, out, err = cli(
            "evaluate", str(p), "--faults", "F1=0.11", *runs, "--runs-from", "0", "--json",
            "--cache-dir", bank_dir, "--jobs", "1",
        )  # fmt: skip
        assert code == 0, err
        doc = json.loads(out)["held_out"]
        assert doc["runs"] == {"first": 0, "last": 15, "per_mode": 16, "kind": "held-out"}
        fa = doc["false_alarm_per_run"]
        assert (fa["estimate"], fa["lo"], fa["hi"]) == (
            pfa["estimate"][i][0],
            pfa["lo"][i][0],
            pfa["hi"][i][0],
        )
        nf = doc["modes"][0]
        assert nf["mode"] == "NF"
        # the NF row's off-NF mass is the same rate
        assert 1.0 - nf["run_confusion"]["NF"]["rate"] == pytest.approx(fa["estimate"], abs=1e-12)
    assert 0.0 < pfa["estimate"][0][0] < 1.0  # the comparison has teeth at Tx3 = 0.12


def test_evaluate_json_lists_both_run_ranges_and_in_sample(cli, tmp_path, bank_dir):
    text = ONE.format(hyp=HYP / "dh1.hyp", tx3=0.12) + "\n[design]\nruns_from = 0\nruns = 16\n"
    p = _system(tmp_path, text)
    csv_path, plot = tmp_path / "e.csv", tmp_path / "e.png"
    common = ("--faults", "F1=0.11", "--runs", "16", "--cache-dir", bank_dir, "--jobs", "1")
    code, out, err = cli(
        "evaluate", str(p), *common, "--runs-from", "10000", "--also-in-sample", "--json",
        "--csv", str(csv_path), "--plot", str(plot),
    )  # fmt: skip
    assert code == 0, err
    doc = json.loads(out)
    assert doc["held_out"]["runs"]["first"] == 10000 and not doc["held_out"]["in_sample"]
    assert doc["held_out"]["design_runs"] == {"first": 0, "last": 15, "runs": 16}
    assert doc["in_sample"]["runs"]["first"] == 0 and doc["in_sample"]["in_sample"]
    assert csv_path.read_text().startswith("runs,first_run,mode,fault,magnitude,figure")
    assert plot.stat().st_size > 10_000
    # overlap allowed: labelled in-sample, in the summary too
    code, out, err = cli("evaluate", str(p), *common, "--runs-from", "8", "--allow-overlap")
    assert code == 0, err
    assert "in-sample (design) runs 8–23" in out and "overlap the design runs" in out
    assert max(len(line) for line in out.splitlines()) <= 100
