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
    "MAX_MEMORY_HELP",
    "PARAM_FLAGS",
    "check_choice",
    "check_level",
    "check_output",
    "check_seed_and_runs",
    "echo_json",
    "make_session",
    "one_fault",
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


PLOT_SUFFIXES = (".png", ".pdf", ".svg")
"""What matplotlib's Agg backend writes for every ``--plot``."""

MAX_MEMORY_HELP = (
    "Memory a study may hold, e.g. 64GiB (default: $EHAFDI_MAX_MEMORY or 80 % of the memory "
    "available); a bigger study is refused before it starts."
)


def check_output(path: Path | None, option: str, suffixes: Iterable[str]) -> None:
    """ConfigError unless ``path`` (when given) ends in one of ``suffixes`` and can be written:
    its folder exists and is writable, and the path itself is not a folder. Checked before any
    work, so a long study never fails at its last step."""
    import os

    from ehafdi.errors import ConfigError

    if path is None:
        return
    suffixes = tuple(suffixes)
    p = Path(path)
    if p.suffix.lower() not in suffixes:
        raise ConfigError(
            f"{option} {_short(str(p))}: expected a file ending in {' or '.join(suffixes)}"
        )
    if p.is_dir():
        raise ConfigError(f"{option} {_short(str(p))}: is a folder; expected a file name")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise ConfigError(
            f"{option} {_short(str(p))}: folder {_short(str(parent))} does not exist; "
            f"expected a file in an existing folder"
        )
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ConfigError(
            f"{option} {_short(str(p))}: folder {_short(str(parent))} is not writable"
        )


def check_level(level: float, option: str = "--level") -> None:
    """ConfigError unless ``0 < level < 1`` (a confidence level)."""
    import math

    from ehafdi.errors import ConfigError

    if not (math.isfinite(level) and 0.0 < level < 1.0):
        raise ConfigError(
            f"{option} {level!r}: expected a confidence level between 0 and 1, e.g. 0.95"
        )


def check_choice(value: str, choices: Iterable[str], option: str) -> None:
    """ConfigError unless ``value`` is one of ``choices``."""
    from ehafdi.errors import ConfigError

    choices = tuple(choices)
    if value not in choices:
        raise ConfigError(f"{option} {_short(value)!r}: expected one of {', '.join(choices)}")


def one_fault(values: list[str] | None, default: str, option: str = "--fault") -> str:
    """The one ``--fault`` of a single-case command; a repeated option is an error, not last-wins."""
    from ehafdi.errors import ConfigError

    values = list(values or ())
    if len(values) > 1:
        raise ConfigError(
            f"{option} given {len(values)} times ({', '.join(_short(v, 20) for v in values)}); "
            f"expected one fault case"
        )
    return values[0] if values else default


def unique_faults(values: Iterable[str], option: str = "--fault") -> None:
    """ConfigError when two ``--fault`` values name the same fault code (F1=0.1 and F1=0.2):
    a per-fault magnitude given twice is ambiguous, not last-wins."""
    from ehafdi.errors import ConfigError

    seen: dict[str, str] = {}
    for v in values:
        code = v.split("=", 1)[0].strip().upper()
        if code in seen:
            raise ConfigError(
                f"{option} {_short(v, 30)}: {code} is already given ({_short(seen[code], 30)}); "
                f"expected each fault once"
            )
        seen[code] = v


def _short(text: str, limit: int = 80) -> str:
    """``text`` cut to ``limit`` characters (an echoed value never floods the one error line)."""
    return text if len(text) <= limit else f"{text[:limit]}… ({len(text)} characters)"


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
    "max_memory": "--max-memory",
    "level": "--level",
    "sample_method": "--sample-interval",
    "run_method": "--run-interval",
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
    max_memory: str | None = None,
) -> Any:
    """The one :class:`ehafdi.session.Session` a command runs its study on.

    ``scenario`` is loaded (a TOML path, default the paper's); ``plugins`` are extra plugin
    folders; ``max_memory`` the ``--max-memory`` text (``64GiB``). Nothing is built until the
    study needs it (registry, bank, executor).
    """
    from ehafdi.errors import ConfigError
    from ehafdi.scenario import load_scenario
    from ehafdi.session import Session, parse_bytes

    limit = parse_bytes(max_memory, "--max-memory") if max_memory is not None else None
    if cache_dir is not None and Path(cache_dir).exists() and not Path(cache_dir).is_dir():
        raise ConfigError(f"--cache-dir {_short(str(cache_dir))}: is a file; expected a folder")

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
        max_memory=limit,
    )


def print_written(con: Any, doc: Mapping[str, Any], keys: Iterable[str]) -> None:
    """``wrote PATH`` for each of ``keys`` (output files) that ``doc`` holds."""
    for key in keys:
        if key in doc:
            con.print(f"wrote {doc[key]}")
