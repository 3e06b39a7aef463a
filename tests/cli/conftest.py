"""Fixtures the CLI tests share: run ``ehafdi`` in-process or in a real process, check error lines."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Callable

import pytest

# the console script's entry point, for a real process with this interpreter
ENTRY = "from ehafdi.cli.app import main; main()"


@pytest.fixture(autouse=True)
def _bank_in_tmp(tmp_path_factory, monkeypatch):
    """Every command's residual bank in one temporary folder of this test session, never the
    user's cache (``ehafdi residuals`` reads its runs through the bank too)."""
    monkeypatch.setenv("EHAFDI_CACHE", str(tmp_path_factory.getbasetemp() / "bank"))


@pytest.fixture
def cli_process() -> Callable[..., subprocess.CompletedProcess]:
    """``cli_process(*args, env=None)``: run ``ehafdi *args`` in a real Python process.

    What a user sees: no in-process error handling can hide a traceback here. Returns the
    completed process (text stdout and stderr); a non-zero exit is not an exception.
    """

    def run(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
        return subprocess.run(
            [sys.executable, "-c", ENTRY, *args],
            capture_output=True,
            text=True,
            env=env,
            check=False,
        )

    return run


def _one_error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    assert lines[0].startswith("error: ")
    return lines[0]


@pytest.fixture
def one_error_line() -> Callable[[str], str]:
    """``one_error_line(stderr)``: assert stderr is one ``error: ...`` line, no traceback; return it."""
    return _one_error_line
