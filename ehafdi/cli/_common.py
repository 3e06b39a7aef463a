"""Helpers the command modules share: consoles, ``--json`` output, option parsing, the Session.

rich and the study layer are imported inside the functions, so ``ehafdi --help`` stays fast.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import typer

__all__ = [
    "PARAM_FLAGS",
    "check_seed_and_runs",
    "echo_json",
    "make_session",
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


PARAM_FLAGS: dict[str, str] = {
    # library parameter (ConfigError.param) → the option that sets it
    "scenario": "--scenario",
    "fault": "--fault",
    "faults": "--fault",
    "fas": "--fas",
    "runs": "--runs",
    "seed": "--seed",
    "window": "--window",
    "deadline": "--deadline",
    "sweeps": "--sweep",
    "residual": "--residual",
    "residuals": "--residuals",
    "estimators": "--estimators",
    "presets": "--preset",
    "sets": "--set",
    "jobs": "--jobs",
    "scheduler": "--scheduler",
    "cache_dir": "--cache-dir",
}
"""How :func:`ehafdi.cli.app.main` renames a library error's parameter to the flag that set it."""


def make_session(
    *,
    scenario: Path | None = None,
    plugins: Iterable[Path] | None = None,
    cache_dir: Path | None = None,
    jobs: int | None = None,
    scheduler: str | None = None,
    progress: Any = None,
) -> Any:
    """The one :class:`ehafdi.session.Session` a command runs its study on.

    ``scenario`` is loaded (a TOML path, default the paper's); ``plugins`` are extra plugin
    folders. Nothing is built until the study needs it (registry, bank, executor).
    """
    from ehafdi.errors import ConfigError
    from ehafdi.scenario import load_scenario
    from ehafdi.session import Session

    if jobs is not None and scheduler is not None:
        raise ConfigError("give --jobs or --scheduler, not both")
    if jobs is not None and jobs < 1:
        raise ConfigError(f"--jobs {jobs}: expected a positive number of worker processes")
    return Session(
        load_scenario(scenario),
        plugin_dirs=[str(p) for p in plugins or ()],
        cache_dir=cache_dir,
        jobs=jobs,
        scheduler=scheduler,
        progress=progress,
    )


def print_written(con: Any, doc: Mapping[str, Any], keys: Iterable[str]) -> None:
    """``wrote PATH`` for each of ``keys`` (output files) that ``doc`` holds."""
    for key in keys:
        if key in doc:
            con.print(f"wrote {doc[key]}")
