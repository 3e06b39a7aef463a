"""``ehafdi bank info`` / ``ehafdi bank clear``: what the residual cache holds; empty it."""

from __future__ import annotations

from pathlib import Path

import typer

from ehafdi.cli._common import echo_json, make_session

__all__ = ["register"]

_CACHE = typer.Option(
    None, "--cache-dir", help="Residual cache (default: $EHAFDI_CACHE or the user cache)."
)


def _human(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{int(n)} B"
        n /= 1024
    return f"{n:.1f} GiB"


def _check_cache_dir(cache_dir: Path | None) -> None:
    """A ``--cache-dir`` that exists must be a folder (a file there is never the bank)."""
    from ehafdi.errors import ConfigError

    if cache_dir is not None and cache_dir.exists() and not cache_dir.is_dir():
        raise ConfigError(f"--cache-dir {cache_dir}: is a file; expected a folder (the cache)")


def register(app: typer.Typer) -> None:
    """Add the ``bank`` command group to ``app``."""
    bank_app = typer.Typer(help="The residual bank's on-disk cache.", no_args_is_help=True)

    @bank_app.command("info")
    def info_cmd(
        cache_dir: Path | None = _CACHE,
        as_json: bool = typer.Option(False, "--json", help="Print as JSON."),
    ) -> None:
        """Entries (case × estimator), chunks and bytes in the cache."""
        _check_cache_dir(cache_dir)
        info = make_session(cache_dir=cache_dir).bank.info()
        if as_json:
            echo_json(info, indent=1)
            return
        from rich.console import Console
        from rich.table import Table

        con = Console()
        con.print(f"cache {info['path']}: {len(info['entries'])} entries, {_human(info['bytes'])}")
        if info["entries"]:
            t = Table()
            for h in ("key", "case", "seed", "estimator", "residuals", "chunks", "size"):
                t.add_column(h)
            for e in info["entries"]:
                t.add_row(
                    e["key"][:12],
                    str(e["case"]),
                    str(e["seed"]),
                    str(e["estimator"]),
                    " ".join(e["residuals"] or []),
                    str(e["chunks"]),
                    _human(e["bytes"]),
                )
            con.print(t)

    @bank_app.command("clear")
    def clear_cmd(cache_dir: Path | None = _CACHE) -> None:
        """Remove every cached residual chunk (only ehafdi's own folder inside the cache)."""
        _check_cache_dir(cache_dir)
        bank = make_session(cache_dir=cache_dir).bank
        freed = bank.clear()
        typer.echo(f"cleared {bank.root}: {_human(freed)} freed")

    app.add_typer(bank_app, name="bank")
