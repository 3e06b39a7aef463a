"""`ehafdi hyp check` / `ehafdi hyp explain`: results, --json, located errors and exit code 2."""

from __future__ import annotations

import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = sorted(str(p) for p in (ROOT / "hypotheses").glob("*.hyp"))
PAPER = "Rx1,Rp1,K1,B1,Rx2,Rp2,K2,B2,Rx3,K3"


def test_check_all_shipped_files(cli):
    code, out, err = cli("hyp", "check", *SHIPPED)
    assert code == 0, err
    assert out.count(": ok: ") == len(SHIPPED)
    code, out, _ = cli("hyp", "check", "--json", *SHIPPED)
    results = json.loads(out)
    assert code == 0 and all(r["valid"] for r in results)
    dh1 = next(r for r in results if r["name"] == "DH1")
    assert dh1["thresholds"] == ["Tx3", "Tp1"] and dh1["fas"] == ["NF"]


def test_check_reports_each_bad_file_and_exits_2(tmp_path, cli):
    bad1 = tmp_path / "bad1.hyp"
    bad1.write_text("hypothesis H targets F1\n  Rx9 > T\nsweep Tx9 = 1\n")
    bad2 = tmp_path / "bad2.hyp"
    bad2.write_text("hypothesis H targets F1\n  mean(Rx3, 2.5) > T\nsweep Tx3 = 1\n")
    code, out, err = cli("hyp", "check", "--residuals", PAPER, str(bad1), SHIPPED[0], str(bad2))
    assert code == 2
    assert out.count(": ok: ") == 1
    assert f"{bad1}:2:3: unknown residual 'Rx9' (did you mean 'Rx3'?)" in err
    assert f"{bad2}:2:13: bad window 2.5 in mean()" in err
    assert "\n      ^^^\n" in err and "Traceback" not in err
    code, out, _ = cli("hyp", "check", "--json", str(bad2))
    assert code == 2
    (res,) = json.loads(out)
    assert res["valid"] is False and (res["error"]["line"], res["error"]["column"]) == (2, 13)


def test_explain(cli):
    dh1 = next(p for p in SHIPPED if p.endswith("dh1.hyp"))
    code, out, _ = cli("hyp", "explain", dh1)
    assert code == 0
    assert "sweep Tx3: 41 values 0 .. 0.2 (one pass)" in out
    assert "warm-up     29 samples" in out and "Call consec" in out
    code, out, _ = cli("hyp", "explain", "--json", dh1)
    info = json.loads(out)
    assert info["one_pass"] == ["Tx3", "Tp1"] and info["direct"] == {}
    assert info["residuals"] == ["Rx3", "Rp1", "B1"] and info["warmup_samples"] == 29


def test_explain_direct_and_duration(tmp_path, cli):
    f = tmp_path / "d.hyp"
    f.write_text(
        "hypothesis D targets F1\n  Rx3 > Tx3 | mean(Rp1, 30ms) > Tp1\n"
        "sweep Tx3 = 0, 1\nsweep Tp1 = 0, 1\n"
    )
    code, out, _ = cli("hyp", "explain", "--residuals", PAPER, str(f))
    assert code == 0 and "needs --rate" in out
    assert "sweep Tp1: 2 values 0 .. 1 (direct: Tp1 shares one conjunct with Tx3" in out
    code, out, _ = cli(
        "hyp",
        "explain",
        "--json",
        "--rate",
        "1000",
        "--residuals",
        PAPER,
        str(f),
    )
    assert json.loads(out)["warmup_samples"] == 29


def test_explain_error_is_one_located_message_exit_2(tmp_path, cli):
    f = tmp_path / "e.hyp"
    f.write_text("hypothesis E targets F1\n  Rx3 - Rp1 > T\nsweep Tx3 = 1\n")
    code, _, err = cli("hyp", "explain", "--residuals", PAPER, str(f))
    assert code == 2
    assert err.startswith(f"error: {f}:2:15: ambiguous bare T")
    code, _, err = cli("hyp", "explain", str(tmp_path / "none.hyp"))
    assert code == 2 and "cannot read hypothesis file" in err


def test_subprocess_exit_code(tmp_path, cli_process):
    f = tmp_path / "s.hyp"
    f.write_text("hypothesis S targets F9\n  Rx3 > T\n")
    proc = cli_process("hyp", "check", str(f))
    assert proc.returncode == 2
    assert "s.hyp:1:22: unknown fault 'F9'" in proc.stderr and "Traceback" not in proc.stderr
