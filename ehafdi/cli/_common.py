"""Helpers the command modules share: consoles, ``--json`` output, option parsing, plugins.

rich and the study layer are imported inside the functions, so ``ehafdi --help`` stays fast.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import typer

__all__ = [
    "check_seed_and_runs",
    "echo_json",
    "load_plugins",
    "print_written",
    "split_names",
    "stderr_console",
    "stdout_console",
]


def stdout_console(width: int) -> Any:
    """A rich console on stdout; ``width`` columns wide when stdout is not a terminal.

    rich falls back to 80 columns when piped, which squeezes the wide tables; ``width`` is the
    width the command's widest table needs.
    """
    from rich.console import Console

    con = Console()
    if not con.is_terminal:
        con = Console(width=width)
    return con


def stderr_console() -> Any:
    """A rich console on stderr for one-line messages: no highlighting, lines never wrapped."""
    from rich.console import Console

    return Console(stderr=True, highlight=False, soft_wrap=True)


def echo_json(doc: Any, indent: int | None = None) -> None:
    """Print ``doc`` as JSON on stdout (``indent`` as in :func:`json.dumps`)."""
    typer.echo(json.dumps(doc, indent=indent))


def split_names(text: str, option: str, example: str) -> list[str]:
    """``"E1, E3"`` → ``["E1", "E3"]``; a ConfigError naming ``option`` when no name is left."""
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        from ehafdi.errors import ConfigError

        raise ConfigError(f"{option} {text!r}: expected names such as {example}")
    return names


def check_seed_and_runs(seed: int | None, runs: int) -> None:
    """ConfigError for ``--seed`` < 0 or ``--runs`` < 1 (checked in that order)."""
    from ehafdi.errors import ConfigError

    if seed is not None and seed < 0:
        raise ConfigError(f"--seed {seed}: expected an integer >= 0")
    if runs < 1:
        raise ConfigError(f"--runs {runs}: expected a positive number of runs")


def load_plugins(plugins: Iterable[Path] | None) -> Any:
    """The estimator registry: the installed estimators plus those in the ``--plugins`` folders."""
    from ehafdi.estimators.registry import load_registry

    return load_registry([str(p) for p in plugins or ()])


def print_written(con: Any, doc: Mapping[str, Any], keys: Iterable[str]) -> None:
    """``wrote PATH`` for each of ``keys`` (output files) that ``doc`` holds."""
    for key in keys:
        if key in doc:
            con.print(f"wrote {doc[key]}")
