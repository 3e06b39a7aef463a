"""The public surface is explicit: ``ehafdi.__all__`` is sorted and every name in it exists."""

import ehafdi
from ehafdi.errors import HypothesisError, Span


def _isort_key(name: str) -> tuple[int, str]:
    # ruff RUF022 "isort-style": CONSTANTS, then Classes, then functions/modules
    kind = 0 if name.isupper() else 1 if name[:1].isupper() else 2
    return kind, name


def test_all_sorted_and_importable():
    assert list(ehafdi.__all__) == sorted(ehafdi.__all__, key=_isort_key)
    for name in ehafdi.__all__:
        assert hasattr(ehafdi, name), name


def test_hypothesis_error_renders_carets():
    src = "hypothesis X targets F1\n  Rx9 > T\n"
    err = HypothesisError("unknown residual 'Rx9'", Span(26, 29, 2, 3), src, "x.hyp")
    assert str(err) == "x.hyp:2:3: unknown residual 'Rx9'"
    lines = err.render().splitlines()
    assert lines[1].strip() == "Rx9 > T"
    assert lines[2] == "    " + "  " + "^^^"


def test_typer_exit_code_reaches_the_process(monkeypatch):
    import sys

    import pytest
    import typer

    from ehafdi.cli import app as app_module

    def boom() -> None:
        raise typer.Exit(code=2)

    sub = typer.Typer()
    sub.command("boom")(boom)
    sub.command("other")(lambda: None)
    monkeypatch.setattr(app_module, "app", sub)
    monkeypatch.setattr(sys, "argv", ["ehafdi", "boom"])
    with pytest.raises(SystemExit) as exc:
        app_module.main()
    assert exc.value.code == 2


def test_usage_error_is_one_message_and_exit_2():
    import subprocess
    import sys

    proc = subprocess.run(
        [sys.executable, "-c", "from ehafdi.cli.app import main; main()", "--no-such-option"],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
