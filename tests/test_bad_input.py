"""Bad input to every command: one clear line, exit code 2, no traceback, no work, no cache file.

Each case is a command line a user might type (and the text the error must name: the option,
the file and line, or the scenario key). Every case runs ``ehafdi`` in-process through
``main()`` with the plant simulation and the residual bank replaced by a guard that fails the
test: a bad input must be refused before any work starts. The residual cache is a fresh folder
that must still hold no file afterwards.

The standard for stderr: exactly one ``error:`` line that names where the problem is; a
located ``.hyp`` error may add its two-line source excerpt (the line and the carets), cut to a
window of the line. ``test_count`` prints how many inputs were tried and how many met it.

The property tests feed random option values to every command: each value is either refused by
the validators with one line and exit 2, or accepted (the guard sees the work start); never a
traceback.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ehafdi.cli.app import main

ROOT = Path(__file__).resolve().parents[1]
DH1 = str(ROOT / "hypotheses" / "dh1.hyp")
PAPER_SYSTEM = str(ROOT / "hypotheses" / "systems" / "paper.toml")


class WorkStarted(Exception):
    """Raised by the guard where a simulation or the bank would start."""


@pytest.fixture
def guard(monkeypatch, tmp_path):
    """No simulation and no bank work in this test; the cache in an empty folder."""
    import ehafdi.bank
    import ehafdi.plant

    def stop(*a, **k):
        raise WorkStarted

    monkeypatch.setattr(ehafdi.plant, "simulate", stop)
    monkeypatch.setattr(ehafdi.bank.ResidualBank, "residuals_many", stop)
    cache = tmp_path / "bank"
    monkeypatch.setenv("EHAFDI_CACHE", str(cache))
    monkeypatch.chdir(tmp_path)
    return cache


def run_cli(monkeypatch, capsys, args: list[str]) -> tuple[int | str, str, str]:
    """``ehafdi *args`` in-process: (exit code or "work", stdout, stderr)."""
    monkeypatch.setattr(sys, "argv", ["ehafdi", *args])
    code: int | str = 0
    try:
        main()
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 0 if exc.code is None else 1
    except WorkStarted:
        code = "work"
    out, err = capsys.readouterr()
    return code, out, err


def one_line_error(err: str) -> bool:
    """Exactly one ``error:`` line; at most a two-line source excerpt under it (indented)."""
    lines = err.rstrip("\n").split("\n")
    if not lines or not lines[0].startswith("error: ") or "Traceback" in err:
        return False
    rest = lines[1:]
    if rest and not (len(rest) == 2 and all(r.startswith("    ") for r in rest)):
        return False
    # a value echoed from a huge input is cut: 400 characters of message, a window of source
    return len(lines[0]) <= 480 and all(len(r) <= 110 for r in rest)


def _write(tmp: Path, name: str, text: str) -> str:
    p = tmp / name
    p.write_text(text)
    return str(p)


def _files(tmp: Path) -> dict[str, str]:
    """Input files the cases refer to, written into the test's folder."""
    big = "x" * 1_000_000
    hyp_text = Path(DH1).read_text()
    return {
        "sigma0": _write(tmp, "sigma0.toml", "[sensors]\nsigma_x_m = 0.0\n"),
        "sigmaP0": _write(tmp, "sigmaP0.toml", "[sensors]\nsigma_P_mm = 0\n"),
        "deadzone": _write(tmp, "deadzone.toml", "[plant]\ndead_zone = 1000.0\n"),
        "bigtoml": _write(tmp, "big.toml", f'[plant]\nK_SD = "{big}"\n'),
        "bighyp": _write(tmp, "big.hyp", hyp_text.replace("fas NF", f"fas NF {big}")),
        "hyp_fas_f4": _write(tmp, "fas_f4.hyp", hyp_text.replace("fas NF", "fas NF, F4 = 1e9")),
        "hyp_fas_f5": _write(tmp, "fas_f5.hyp", hyp_text.replace("fas NF", "fas F5 = -9000")),
        "hyp_mag": _write(
            tmp, "mag.hyp", hyp_text.replace("magnitudes F1 = 0.07, 0.09", "magnitudes F1 = 9")
        ),
        "afile": _write(tmp, "afile.txt", "not a cache\n"),
        "adir_png": _mkdir(tmp / "adir.png"),
    }


def _mkdir(p: Path) -> str:
    p.mkdir(exist_ok=True)
    return str(p)


# (class, argv with {placeholders}, text the error line must contain)
CASES: list[tuple[str, list[str], str]] = [
    # --- limits checked before work: run counts against a stated memory estimate -------------
    ("limits", ["simulate", "--runs", "1000000000"], "--runs"),
    ("limits", ["residuals", "--runs", "1000000000"], "--runs"),
    ("limits", ["dmatrix", "--runs", "1000000000"], "--runs"),
    ("limits", ["logic", "--runs", "1000000000"], "--runs"),
    ("limits", ["roc", "--hyp", DH1, "--runs", "1000000000", "--jobs", "1"], "--runs"),
    (
        "limits",
        ["roc", "--residual", "Rx3", "--fault", "F1=0.07", "--runs", "1000000000"],
        "--runs",
    ),
    ("limits", ["simulate", "--runs", "10", "--max-memory", "1KiB"], "--max-memory"),
    ("limits", ["paper", "--runs", "1000000000", "--jobs", "1"], "--runs"),
    ("limits", ["paper", "--max-memory", "1MiB", "--jobs", "1"], "memory"),
    ("limits", ["paper", "--max-memory", "lots"], "--max-memory"),
    (
        "limits",
        ["roc", "--hyp", DH1, "--runs", "400", "--max-memory", "1MiB", "--jobs", "1"],
        "memory",
    ),
    ("limits", ["simulate", "--max-memory", "lots"], "--max-memory"),
    ("limits", ["simulate", "--max-memory", "0"], "--max-memory"),
    ("limits", ["roc", "--hyp", DH1, "--sweep", "Tx3=0:1:0.0000001"], "--sweep"),
    ("limits", ["roc", "--hyp", DH1, "--sweep", "Tx3=0:1e9:1"], "--sweep"),
    ("limits", ["roc", "--hyp", DH1, "--sweep", "Tx3=" + ",".join(["0.1"] * 100_001)], "--sweep"),
    ("limits", ["roc", "--hyp", DH1, "--sweep", "Tx3=0,nan"], "--sweep"),
    ("limits", ["roc", "--hyp", DH1, "--sweep", "Tx3=0:inf:1"], "--sweep"),
    # --- options validated before any work --------------------------------------------------
    ("options", ["roc", "--hyp", DH1, "--level", "2"], "--level"),
    ("options", ["roc", "--hyp", DH1, "--level", "0"], "--level"),
    ("options", ["roc", "--hyp", DH1, "--level", "nan"], "--level"),
    ("options", ["roc", "--residual", "Rx3", "--fault", "F1=0.07", "--level", "1"], "--level"),
    ("options", ["roc", "--hyp", DH1, "--run-interval", "bayes"], "--run-interval"),
    ("options", ["roc", "--hyp", DH1, "--sample-interval", "jackknife"], "--sample-interval"),
    ("options", ["roc", "--hyp", DH1, "--csv", "missing/out.csv"], "--csv"),
    ("options", ["roc", "--hyp", DH1, "--csv", "out.txt"], "--csv"),
    ("options", ["roc", "--hyp", DH1, "--plot", "roc.bmp"], "--plot"),
    ("options", ["roc", "--hyp", DH1, "--plot", "missing/roc.png"], "--plot"),
    ("options", ["roc", "--hyp", DH1, "--plot", "{adir_png}"], "--plot"),
    ("options", ["roc", "--residual", "Rx3", "--fault", "F1=0.07", "--plot", "r.gif"], "--plot"),
    ("options", ["roc", "--hyp", DH1, "--pd-min", "2"], "--pd-min"),
    ("options", ["roc", "--hyp", DH1, "--pfa-max", "-0.1"], "--pfa-max"),
    ("options", ["roc", "--hyp", DH1, "--rate", "hourly"], "--rate"),
    ("options", ["roc", "--hyp", DH1, "--window", "8s"], "--window"),
    ("options", ["roc", "--hyp", DH1, "--deadline", "forever"], "--deadline"),
    ("options", ["roc", "--hyp", DH1, "--runs", "1"], "--runs"),
    ("options", ["roc", "--hyp", DH1, "--tables", "--residual", "Rx3"], "--hyp"),
    ("options", ["dmatrix", "--csv", "missing/d.csv"], "--csv"),
    ("options", ["dmatrix", "--plot", "d.gif"], "--plot"),
    ("options", ["dmatrix", "--runs", "1"], "--runs"),
    ("options", ["logic", "--runs", "0"], "--runs"),
    ("options", ["simulate", "--out", "sim.txt"], "--out"),
    ("options", ["simulate", "--plot", "missing/s.png"], "--plot"),
    ("options", ["simulate", "--seed", "-1"], "--seed"),
    ("options", ["residuals", "--plot", "r.jpg"], "--plot"),
    ("options", ["residuals", "--out", "missing/r.npz"], "--out"),
    ("options", ["residuals", "--runs", "0"], "--runs"),
    # --- physically absurd faults, rejected with the physical range --------------------------
    ("physics", ["simulate", "--fault", "F5=1e9"], "β"),
    ("physics", ["simulate", "--fault", "F4=1e9"], "K_SD"),
    ("physics", ["simulate", "--fault", "F4=-800"], "K_SD"),
    ("physics", ["simulate", "--fault", "F5=-7000"], "β"),
    ("physics", ["simulate", "--fault", "F1=5"], "span"),
    ("physics", ["simulate", "--fault", "F2=1e6"], "span"),
    ("physics", ["residuals", "--fault", "F4=801"], "--fault"),
    ("physics", ["residuals", "--fault", "F3=-20"], "--fault"),
    ("physics", ["dmatrix", "--fault", "F5=20000"], "β"),
    ("physics", ["roc", "--residual", "Rx3", "--fault", "F1=0.07,9"], "--fault"),
    ("physics", ["roc", "--hyp", DH1, "--fas", "F4=1e9"], "--fas"),
    # --- a repeated fault is an error, not last-wins ------------------------------------------
    ("repeat", ["simulate", "--fault", "F1=0.1", "--fault", "F1=0.2"], "--fault"),
    ("repeat", ["simulate", "--fault", "NF", "--fault", "F2=1"], "--fault"),
    ("repeat", ["residuals", "--fault", "F1=0.1", "--fault", "F1=0.2"], "--fault"),
    ("repeat", ["dmatrix", "--fault", "F1=0.1", "--fault", "F1=0.2"], "--fault"),
    ("repeat", ["logic", "--fault", "F2=1", "--fault", "f2=3"], "--fault"),
    ("repeat", ["roc", "--hyp", DH1, "--fault", "F1=0.07", "--fault", "F1=0.07"], "--fault"),
    ("repeat", ["roc", "--hyp", DH1, "--fault", "F1=0.07,0.07"], "--fault"),
    ("repeat", ["roc", "--hyp", DH1, "--sweep", "Tx3=0.1", "--sweep", "Tx3=0.2"], "--sweep"),
    # --- a sensor σ of 0 (NaN residuals) ------------------------------------------------------
    ("sigma0", ["residuals", "--scenario", "{sigma0}"], "sensors.sigma_x_m"),
    ("sigma0", ["dmatrix", "--scenario", "{sigma0}"], "sensors.sigma_x_m"),
    ("sigma0", ["roc", "--hyp", DH1, "--scenario", "{sigmaP0}", "--jobs", "1"], "sigma_P_mm"),
    ("sigma0", ["logic", "--scenario", "{sigmaP0}"], "--scenario"),
    # --- smaller: huge echoes cut, the right key, the .hyp file and line, the cache path -----
    ("smaller", ["simulate", "--fault", "F1=" + "9" * 1_000_000], "--fault"),
    ("smaller", ["roc", "--hyp", DH1, "--window", "8s:" + "1" * 1_000_000], "--window"),
    ("smaller", ["simulate", "--scenario", "{bigtoml}"], "plant.K_SD"),
    ("smaller", ["hyp", "check", "{bighyp}"], "big.hyp"),
    ("smaller", ["roc", "--hyp", "{bighyp}"], "big.hyp"),
    ("smaller", ["simulate", "--scenario", "{deadzone}"], "plant.dead_zone"),
    ("smaller", ["roc", "--hyp", "{hyp_fas_f4}", "--jobs", "1"], "fas_f4.hyp:"),
    ("smaller", ["roc", "--hyp", "{hyp_fas_f5}", "--jobs", "1"], "fas_f5.hyp:"),
    ("smaller", ["roc", "--hyp", "{hyp_mag}", "--jobs", "1"], "mag.hyp:"),
    ("smaller", ["bank", "info", "--cache-dir", "{afile}"], "--cache-dir"),
    ("smaller", ["bank", "clear", "--cache-dir", "{afile}"], "--cache-dir"),
    ("smaller", ["dmatrix", "--cache-dir", "{afile}"], "--cache-dir"),
]


def _ids() -> list[str]:
    return [f"{i:02d}-{c}-{' '.join(a)[:40]}" for i, (c, a, _) in enumerate(CASES)]


def _argv(args: list[str], files: dict[str, str]) -> list[str]:
    return [files[a[1:-1]] if a.startswith("{") and a.endswith("}") else a for a in args]


RESULTS: dict[int, bool] = {}


@pytest.mark.parametrize("i", range(len(CASES)), ids=_ids())
def test_bad_input(i, guard, tmp_path, monkeypatch, capsys):
    _kind, args, must = CASES[i]
    files = _files(tmp_path)
    code, _out, err = run_cli(monkeypatch, capsys, _argv(args, files))
    ok = code == 2 and one_line_error(err) and must in err.split("\n")[0]
    cached = [p for p in guard.rglob("*") if p.is_file()] if guard.exists() else []
    ok = ok and not cached
    RESULTS[i] = ok
    assert code == 2, (code, err[:500])
    assert "Traceback" not in err
    assert one_line_error(err), err[:1500]
    assert must in err.split("\n")[0], err[:500]
    assert not cached, cached


def test_count(capsys):
    """How many bad inputs were tried and how many met the standard (the goal: all)."""
    by_kind: dict[str, int] = {}
    for kind, _, _ in CASES:
        by_kind[kind] = by_kind.get(kind, 0) + 1
    assert len(CASES) >= 70 and all(n >= 4 for n in by_kind.values()), by_kind
    met = sum(RESULTS.values())
    with capsys.disabled():
        print(f"\nbad inputs: {len(CASES)} tried, {met} of {len(RESULTS)} run met the standard")
    if len(RESULTS) == len(CASES):
        assert met == len(CASES)


# --- property tests: random option values to every command's validators ---------------------

# option → strategy of text values; every option a command takes a value for
_TEXT = st.text(st.characters(codec="utf-8", exclude_categories=("Cs",)), max_size=30)
_NUMBERISH = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-(10**12), 10**12).map(str),
    _TEXT,
)
COMMANDS: dict[str, list[str]] = {
    "design": [
        "--budget",
        "--rate",
        "--deadline",
        "--magnitudes",
        "--hyp",
        "--runs",
        "--out",
        "--plot",
    ],
    "evaluate": [
        "--faults",
        "--runs",
        "--runs-from",
        "--persist",
        "--level",
        "--csv",
        "--plot",
    ],
    "paper": ["--out", "--runs", "--max-memory", "--scenario"],
    "simulate": ["--fault", "--seed", "--runs", "--out", "--plot", "--max-memory"],
    "residuals": ["--fault", "--estimators", "--seed", "--runs", "--plot", "--out", "--preset"],
    "dmatrix": ["--runs", "--fault", "--residuals", "--csv", "--plot", "--max-memory"],
    "logic": ["--runs", "--fault", "--residuals", "--write-hyp"],
    "roc": [
        "--fault",
        "--fas",
        "--runs",
        "--rate",
        "--window",
        "--deadline",
        "--sweep",
        "--pd-min",
        "--pfa-max",
        "--level",
        "--run-interval",
        "--sample-interval",
        "--csv",
        "--plot",
        "--max-memory",
    ],
}
_BASE = {
    "design": ["design", "--jobs", "1"],
    "evaluate": ["evaluate", PAPER_SYSTEM, "--jobs", "1"],
    "paper": ["paper", "--jobs", "1"],
    "simulate": ["simulate"],
    "residuals": ["residuals", "--jobs", "1"],
    "dmatrix": ["dmatrix", "--jobs", "1"],
    "logic": ["logic", "--jobs", "1"],
    "roc": ["roc", "--hyp", DH1, "--jobs", "1"],
}


def _check_outcome(code, err) -> None:
    assert "Traceback" not in err
    if code == "work":  # accepted: the validators let it through to the work
        return
    if code == 2 and err.startswith("error: "):
        assert one_line_error(err), err[:800]
        return
    # click's own usage errors (a value of the wrong type): exit 2, a short usage block
    assert code == 2 and ("Usage:" in err or "Invalid value" in err), (code, err[:800])


@pytest.mark.parametrize("command", sorted(COMMANDS))
@settings(
    max_examples=25,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(data=st.data())
def test_random_option_values(command, data, guard, monkeypatch, capsys):
    option = data.draw(st.sampled_from(COMMANDS[command]), label="option")
    value = data.draw(_NUMBERISH, label="value")
    if value.startswith("-"):  # a value that reads as an option is click's business
        value = " " + value
    code, _, err = run_cli(monkeypatch, capsys, [*_BASE[command], option, value])
    _check_outcome(code, err)
    cached = [p for p in guard.rglob("*") if p.is_file()] if guard.exists() else []
    assert not cached


@settings(
    max_examples=40,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(text=_TEXT)
def test_random_validator_text(text, guard):
    """The pure validators: a value or one ConfigError, nothing else."""
    from ehafdi.cli.roc import parse_duration, parse_fault_list, parse_sweep, parse_window
    from ehafdi.errors import ConfigError
    from ehafdi.session import parse_bytes

    for fn in (
        lambda t: parse_duration(t, "--deadline"),
        parse_window,
        parse_sweep,
        lambda t: parse_fault_list(t, "--fault"),
        lambda t: parse_bytes(t, "--max-memory"),
    ):
        try:
            fn(text)
        except ConfigError as exc:
            assert "\n" not in str(exc) and len(str(exc)) < 600


@pytest.mark.parametrize("value", ["\n", "a\nb.toml", "x\x1b[31m.toml", "dir\u2028name"])
@pytest.mark.parametrize("command", ["paper", "dmatrix", "roc"])
def test_a_value_with_a_control_character_is_echoed_on_one_line(
    command, value, guard, monkeypatch, capsys
):
    # found by test_random_option_values: `--scenario '\n'` printed its path raw, splitting
    # the error over two lines; every error's text now escapes non-printable characters
    code, _, err = run_cli(monkeypatch, capsys, [*_BASE[command], "--scenario", value])
    assert code == 2 and one_line_error(err), err[:400]
    assert "\x1b" not in err and "\u2028" not in err
