"""``ehafdi bank info|prune|clear``: what the residual cache holds; trim it; empty it."""

from __future__ import annotations

import time
from typing import Any

import typer

from ehafdi.cli._common import echo_json

__all__ = ["register"]

_CACHE = typer.Option(
    None,
    "--cache-dir",
    help="Residual cache: a folder or an fsspec URL (default: $EHAFDI_CACHE or the user cache).",
)


def _human(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{int(n)} B"
        n /= 1024
    return f"{n:.1f} GiB"


def _ago(t: float | None, now: float) -> str:
    if t is None:
        return "?"
    s = max(0.0, now - t)
    for unit, size in (("d", 86400), ("h", 3600), ("m", 60)):
        if s >= size:
            return f"{s / size:.0f}{unit} ago"
    return f"{s:.0f}s ago"


def _bank(cache_dir: str | None) -> Any:
    """The bank of ``--cache-dir`` (a folder or an fsspec URL), through the session."""
    from pathlib import Path

    from ehafdi.cli._common import make_session

    where = None if cache_dir is None else (cache_dir if "://" in cache_dir else Path(cache_dir))
    return make_session(cache_dir=where).bank


def _legacy_lines(info: dict[str, Any]) -> list[str]:
    # the cache root is printed before: the folder is named by its format
    return [
        f"an older cache format ({leg['format']}, {leg['entries']} entries), "
        f"{_human(leg['bytes'])}, never read; `ehafdi bank prune --format-v1` removes it"
        for leg in info.get("legacy", [])
    ]


def register(app: typer.Typer) -> None:
    """Add the ``bank`` command group to ``app``."""
    bank_app = typer.Typer(help="The residual bank's cache.", no_args_is_help=True)

    @bank_app.command("info")
    def info_cmd(
        cache_dir: str | None = _CACHE,
        as_json: bool = typer.Option(False, "--json", help="Print as JSON."),
    ) -> None:
        """Entries (case × estimator): runs held, size, last use; older formats found."""
        info = _bank(cache_dir).info()
        if as_json:
            echo_json(info, indent=1)
            return
        from rich.console import Console
        from rich.table import Table

        con = Console(width=100)
        n = len(info["entries"])
        con.print(f"cache {info['path']}: {n} entries, {_human(info['bytes'])} ({info['format']})")
        for line in _legacy_lines(info):
            con.print(line, highlight=False)
        if info["entries"]:
            now = time.time()
            t = Table()
            for h in ("key", "case", "seed", "estimator", "residuals", "runs", "storage", "size",
                      "last use"):  # fmt: skip
                t.add_column(h)
            for e in info["entries"]:
                t.add_row(
                    e["key"][:12],
                    str(e["case"]),
                    str(e["seed"]),
                    str(e["estimator"]),
                    " ".join(e["residuals"] or []),
                    str(e["runs"]),
                    str(e["storage"]),
                    _human(e["bytes"]),
                    _ago(e["last_use"], now),
                )
            con.print(t)

    @bank_app.command("prune")
    def prune_cmd(
        cache_dir: str | None = _CACHE,
        max_size: str | None = typer.Option(
            None, "--max-size", help="Remove least recently used entries down to this (5GB)."
        ),
        older_than: str | None = typer.Option(
            None, "--older-than", help="Remove entries unused for this long (30d, 12h)."
        ),
        format_v1: bool = typer.Option(
            False, "--format-v1", help="Remove the older cache format's folder (bank-v1)."
        ),
        as_json: bool = typer.Option(False, "--json", help="Print as JSON."),
    ) -> None:
        """Remove entries by age and by size (least recently used first), or an older format."""
        from ehafdi.errors import ConfigError

        if max_size is None and older_than is None and not format_v1:
            raise ConfigError("bank prune: give --max-size, --older-than or --format-v1")
        bank = _bank(cache_dir)
        # the bank validates both before anything is removed
        got = bank.prune_by(max_size=max_size, older_than=older_than, format_v1=format_v1)
        if as_json:
            echo_json(got, indent=1)
            return
        typer.echo(
            f"pruned {bank.root}: {len(got['removed'])} entries removed, "
            f"{_human(got['bytes_freed'])} freed, {_human(got['bytes_left'])} left"
        )
        for p in got["legacy_removed"]:
            typer.echo(f"removed the older cache format {p}")
        if not format_v1:
            for line in _legacy_lines(bank.info()):
                typer.echo(line)

    @bank_app.command("clear")
    def clear_cmd(cache_dir: str | None = _CACHE) -> None:
        """Remove every cached entry (only ehafdi's own folder inside the cache)."""
        bank = _bank(cache_dir)
        freed = bank.clear()
        typer.echo(f"cleared {bank.root}: {_human(freed)} freed")
        for line in _legacy_lines(bank.info()):
            typer.echo(line)

    app.add_typer(bank_app, name="bank")
