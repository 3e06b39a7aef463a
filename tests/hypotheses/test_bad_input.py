"""Bad hypothesis input of issues 13 and 15: each a ``file:line:col`` error with carets under the
offending text, exit code 2, no traceback, fast; through the library and through ``ehafdi hyp check``.
"""

from __future__ import annotations

import subprocess
import sys

import pytest

from ehafdi.errors import HypothesisError
from ehafdi.hypotheses import parse_hyp

ENTRY = "from ehafdi.cli.app import main; main()"
PAPER = "Rx1,Rp1,K1,B1,Rx2,Rp2,K2,B2,Rx3,K3"
HEAD = "hypothesis H targets F1\n"

# (file text, line, column, width of the carets, message fragment)
CASES = [
    (HEAD + "  cusum(Rx3) > Tx3\nsweep Tx3 = 1\n", 2, 3, 10, "cusum() takes 2 arguments"),
    (HEAD + "  ewma(Rx3, 0) > Tx3\nsweep Tx3 = 1\n", 2, 13, 1, "is 0; expected 0 < lam <= 1"),
    (HEAD + "  ewma(Rx3, 1.5) > Tx3\nsweep Tx3 = 1\n", 2, 13, 3, "is 1.5; expected 0 < lam <= 1"),
    (HEAD + "  ewma(Rx3, -0.5) > Tx3\nsweep Tx3 = 1\n", 2, 13, 4, "expected 0 < lam <= 1"),
    (
        HEAD + "  cusum(Rx3 > T, 0.5) > 5\n",
        2,
        9,
        7,
        "cusum() argument 1 (x) must be a number, got a decision",
    ),
    (HEAD + "  latch(Rx3)\n", 2, 9, 3, "latch() argument 1 (b) must be a decision"),
    (HEAD + "  rise(Rx3 + 1)\n", 2, 8, 7, "rise() argument 1 (b) must be a decision"),
    (HEAD + "  cusum(Rx3, Rx1) > 5\n", 2, 14, 3, "must be a constant: a number or a threshold"),
    (HEAD + "  cusum(Rx3, T) > 5\n", 2, 14, 1, "a bare T names the threshold of a comparison"),
    (HEAD + "  glr(Rx3, 0.5) > 5\n", 2, 12, 3, "bad window 0.5 in glr()"),
    (HEAD + "  once(Rx3 > 1, Rx1)\n", 2, 17, 3, "bad window in once()"),
    (
        "let Rx3 = Rx1 / 0.05\n" + HEAD + "  cusum(Rx3, 0.5) > 5\n",
        1,
        5,
        3,
        "let Rx3 shadows the residual Rx3",
    ),
    ("let z = z + Rx3\n" + HEAD + "  cusum(z, 0.5) > 5\n", 1, 9, 1, "let z refers to itself"),
    (
        "let a = b * 2\nlet b = cusum(a, 0.5)\n" + HEAD + "  b > 5\n",
        1,
        9,
        1,
        "let b refers to itself (b -> a -> b; defined at 2:5)",
    ),
    ("let z = Rx3 > 1\n" + HEAD + "  cusum(z, 0.5) > 5\n", 3, 9, 1, "got z (a decision, defined"),
    ("let z = Rx3 +\n" + HEAD + "  z > 5\n", 1, 14, 1, "unexpected end"),
    ("let 3z = Rx3\n" + HEAD + "  Rx3 > 5\n", 1, 1, 12, "expected 'let NAME = expression'"),
    ("let z = Rx3\nlet z = Rx1\n" + HEAD + "  z > 5\n", 2, 5, 1, "a second let for z"),
    # numbers of extreme size or precision (issue 15)
    (HEAD + "  Rx3 > 1" + "0" * 5000 + "\n", 2, 9, 5001, "has 5001 characters (at most 40)"),
    (HEAD + "  mean(Rx3, 1" + "0" * 5000 + ") > 1\n", 2, 13, 5001, "has 5001 characters"),
    (HEAD + "  mean(Rx3, 1" + "0" * 4400 + "ms) > 1\n", 2, 13, 4403, "duration 1000"),
    (HEAD + "  Rx3 > Tx3\nsweep Tx3 = 1e400\n", 3, 13, 5, "out of range"),
    (HEAD + "  Rx3 > Tx3\nsweep Tx3 = 0 .. 1 step 1e-999999\n", 3, 25, 9, "out of range"),
    (HEAD + "  Rx3 > Tx3\nsweep Tx3 = 0 .. 1e300 step 1e-300\n", 3, 29, 6, "more than 100000"),
    (HEAD + "  Rx3 > Tx3\nsweep Tx3 = 0.1" + "1" * 5000 + "\n", 3, 13, 5003, "has 5003 chara"),
    (HEAD + "  Rx3 > 1e999\n", 2, 9, 5, "out of range"),
]


@pytest.mark.parametrize(("text", "line", "col", "width", "message"), CASES)
def test_library_error_is_located(text, line, col, width, message):
    with pytest.raises(HypothesisError) as info:
        parse_hyp(text, "h.hyp").compile()
    err = info.value
    assert message in err.message, err.message
    assert (err.span.line, err.span.column) == (line, col), str(err)
    head, src, carets = err.render().split("\n")
    assert head.startswith(f"h.hyp:{line}:{col}: ")
    assert carets.strip() == "^" * max(1, min(width, len(src) - 4 - col + 1))
    assert len(head) < 300  # a 5000-digit literal is not echoed in the message


@pytest.mark.parametrize(
    ("text", "line", "col", "width", "message"),
    [CASES[i] for i in (0, 1, 2, 4, 5, 11, 12, 18, 22)],
)
def test_cli_error_exit_2(tmp_path, text, line, col, width, message):
    path = tmp_path / "bad.hyp"
    path.write_text(text)
    proc = subprocess.run(
        [sys.executable, "-c", ENTRY, "hyp", "check", "--residuals", PAPER, str(path)],
        capture_output=True,
        text=True,
        check=False,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    first, _src, carets = proc.stderr.rstrip("\n").split("\n")
    assert first.startswith(f"error: {path}:{line}:{col}: ") and message in first
    assert set(carets.strip()) == {"^"}


@pytest.mark.parametrize(
    ("window", "col", "what"),
    [
        ("99999s", 13, "window 99999s (99999000 samples at 1000 Hz)"),
        ("1000000000", 13, "window 1000000000"),
    ],
)
def test_roc_rejects_a_window_longer_than_the_run_up_front(tmp_path, window, col, what):
    # checked against the run length (12 000 samples) before any simulation: no cache written
    path = tmp_path / "w.hyp"
    path.write_text(f"hypothesis W targets F1\n  mean(Rx3, {window}) > Tx3\nsweep Tx3 = 0.1\n")
    cache = tmp_path / "cache"
    args = [
        "roc",
        "--hyp",
        str(path),
        "--runs",
        "2",
        "--fault",
        "F1=0.09",
        "--cache-dir",
        str(cache),
    ]
    proc = subprocess.run(
        [sys.executable, "-c", ENTRY, *args],
        capture_output=True,
        text=True,
        check=False,
        timeout=300,
    )
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    first = proc.stderr.splitlines()[0]
    assert first.startswith(f"error: {path}:2:{col}: {what}")
    assert "longer than the run (12000 samples)" in first
    assert not cache.exists() or not any(p.is_file() for p in cache.rglob("*"))
