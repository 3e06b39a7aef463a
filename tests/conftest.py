"""Fixtures every test folder shares."""

from __future__ import annotations

import sys
from collections.abc import Callable

import pytest

from ehafdi.cli.app import main


@pytest.fixture
def cli(monkeypatch, capsys) -> Callable[..., tuple[int, str, str]]:
    """``cli(*args)``: run ``ehafdi *args`` in-process through ``main()``.

    Returns (exit code, stdout, stderr); a run that ends without ``SystemExit`` counts as exit 0.
    """

    def run(*args: str) -> tuple[int, str, str]:
        monkeypatch.setattr(sys, "argv", ["ehafdi", *args])
        code = 0
        try:
            main()
        except SystemExit as exc:
            code = exc.code or 0
        out, err = capsys.readouterr()
        return code, out, err

    return run
