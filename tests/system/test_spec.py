"""The system file: round trip, and bad files give one line with file:line:col."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from ehafdi.errors import ConfigError, EhafdiError, HypothesisError
from ehafdi.system import load_system, system_from_toml, system_to_toml

ROOT = Path(__file__).resolve().parents[2]

GOOD = """name = "s"
persistence = 2

[design]
runs_from = 0
runs = 40

[[detector]]
name = "A"
expression = "consec(Rx3 > Tx3, 2) & abs(B1) < 200"
group = "F1"
thresholds = { Tx3 = 0.12 }

[[detector]]
name = "B"
hyp = "dh2.hyp"
group = "F2+F4"
thresholds = { Tx3 = 0.1, Tp1 = 2.5 }

[[detector]]
name = "B2"
expression = "mean(Rp1, 30) > Tp1"
group = ["F4", "F2"]
[detector.thresholds]
Tp1 = 3.0
"""


def load(text: str):
    return system_from_toml(text, "s.toml", base_dir=ROOT / "hypotheses")


def test_good_file_and_round_trip(tmp_path):
    sy = load(GOOD)
    assert [d.name for d in sy.detectors] == ["A", "B", "B2"]
    assert sy.groups == (("F1",), ("F2", "F4"))  # B and B2 declare the same group
    assert sy.detectors[1].thresholds == {"Tx3": 0.1, "Tp1": 2.5}
    assert sy.persistence == 2 and sy.design.runs == 40
    out = tmp_path / "sub" / "copy.toml"
    out.parent.mkdir()
    sy2 = system_from_toml(system_to_toml(sy, out.parent), str(out), base_dir=out.parent)
    for a, b in zip(sy.detectors, sy2.detectors, strict=True):
        assert (a.name, a.group, dict(a.thresholds), a.expression) == (
            b.name,
            b.group,
            dict(b.thresholds),
            b.expression,
        )
    assert sy2.persistence == 2 and sy2.design == sy.design


# (replace this, with that, expected "file:line:col: ..." start)
BAD = [
    (
        "consec(Rx3 > Tx3, 2)",
        "consec(Rx9 > Tx3, 2)",
        HypothesisError,
        "s.toml:10:22: unknown residual 'Rx9'",
    ),
    ("{ Tx3 = 0.12 }", "{ }", ConfigError, "s.toml:12:1: detector A: threshold Tx3 has no value"),
    ("{ Tx3 = 0.12 }", "{ Tx3 = }", ConfigError, "s.toml:12:22: invalid TOML"),
    (
        "{ Tx3 = 0.12 }",
        '{ Tx3 = "high" }',
        ConfigError,
        "s.toml:12:22: detector A: Tx3 = 'high': expected a number",
    ),
    (
        'group = "F1"',
        'group = "F1+F9"',
        ConfigError,
        "s.toml:11:9: detector A: group = 'F1+F9': unknown fault 'F9'",
    ),
    (
        '["F4", "F2"]',
        '["F4", "F6"]',
        ConfigError,
        "s.toml:23:9: detector B2: group = ['F4', 'F6']: unknown fault 'F6'",
    ),
    ("consec(Rx3 > Tx3, 2)", "consec(Rx3 >, 2)", HypothesisError, "s.toml:10:27: unexpected ','"),
    (
        "{ Tx3 = 0.12 }",
        "{ Tx3 = 0.12, Tq = 1 }",
        ConfigError,
        "s.toml:12:28: detector A: Tq is not a threshold",
    ),
    ("Tp1 = 3.0", "Tp2 = 3.0", ConfigError, "s.toml:25:1: detector B2: Tp2 is not a threshold"),
    (
        'hyp = "dh2.hyp"',
        'hyp = "nope.hyp"',
        ConfigError,
        "s.toml:16:7: detector B: hypothesis file",
    ),
    (
        "persistence = 2",
        "persistence = 0",
        ConfigError,
        "s.toml:2:15: persistence = 0: expected a whole number",
    ),
    ("runs = 40", "runs = -4", ConfigError, "s.toml:6:8: design.runs = -4"),
    ('name = "B2"', 'name = "A"', ConfigError, "s.toml:21:8: a second detector named 'A'"),
    (
        'group = "F1"\n',
        'group = "F1"\ncolour = "red"\n',
        ConfigError,
        "s.toml:12:1: unknown key 'colour' in detector 1",
    ),
    ('name = "s"', 'name = "s"\nowner = "me"', ConfigError, "s.toml:2:1: unknown key 'owner'"),
]


@pytest.mark.parametrize(("old", "new", "cls", "prefix"), BAD, ids=[b[3][:40] for b in BAD])
def test_bad_file_one_located_line(old, new, cls, prefix):
    assert old in GOOD
    with pytest.raises(cls) as info:
        load(GOOD.replace(old, new, 1))
    msg = str(info.value)
    assert msg.startswith(prefix), msg
    assert "\n" not in msg  # one line (render() may add the source line and carets)
    assert isinstance(info.value, EhafdiError)


def test_hyp_errors_point_into_the_hyp_file(tmp_path):
    (tmp_path / "bad.hyp").write_text("hypothesis X targets F1\n  Rx3 > Tx3 & Rq > 1\n")
    text = GOOD.replace('hyp = "dh2.hyp"', f'hyp = "{tmp_path / "bad.hyp"}"')
    with pytest.raises(HypothesisError, match=r"bad\.hyp:2:15: unknown residual 'Rq'"):
        load(text)


def test_no_detector_and_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="no detector"):
        load('name = "x"\n')
    with pytest.raises(ConfigError, match="system file not found"):
        load_system(tmp_path / "none.toml")


def test_shipped_systems_check():
    for path in sorted((ROOT / "hypotheses" / "systems").glob("*.toml")):
        load_system(path)


def test_system_package_imports_no_pipeline_stage():
    # notes/DESIGN: system/ works on arrays and evaluators, like analysis/
    forbidden = (
        "ehafdi.plant",
        "ehafdi.estimators",
        "ehafdi.bank",
        "ehafdi.study",
        "ehafdi.cli",
        "ehafdi.reports",
        "typer",
        "rich",
    )
    for f in (ROOT / "ehafdi" / "system").glob("*.py"):
        for node in ast.walk(ast.parse(f.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            for n in names:
                assert not n.startswith(forbidden), f"{f.name} imports {n}"
