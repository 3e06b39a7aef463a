"""``ehafdi estimators``: the registered residual generators, where each came from, load errors."""

from __future__ import annotations

from pathlib import Path

import typer

from ehafdi.cli._common import echo_json, make_session, stderr_console

__all__ = ["print_load_errors", "register"]


def print_load_errors(registry, *, warn: bool) -> None:
    """One line per plugin that failed to load, on stderr (yellow warning or red error)."""
    from rich.markup import escape

    con = stderr_console()
    tag = "[yellow]warning:[/yellow]" if warn else "[red]error:[/red]"
    for err in registry.errors:
        con.print(f"{tag} {escape(str(err))}")


def register(app: typer.Typer) -> None:
    """Add the ``estimators`` command to ``app``."""

    @app.command("estimators")
    def estimators_cmd(
        plugins: list[Path] | None = typer.Option(
            None,
            "--plugins",
            metavar="DIR",
            help="Also load plugins from DIR (repeatable; also $EHAFDI_PLUGINS).",
        ),
        check: bool = typer.Option(
            False,
            "--check",
            help="Run the contract check on every estimator (2 nominal runs of 2 s).",
        ),
        as_json: bool = typer.Option(False, "--json", help="Print the list as JSON."),
    ) -> None:
        """List estimators: name, origin (package or file), consumed signals, residuals.

        Exits with code 2 when a plugin failed to load (or, with --check, broke the contract).
        """
        from ehafdi.errors import PluginError

        session = make_session(plugins=plugins)
        registry = session.registry
        checks: dict[str, str] = {}
        if check:
            from ehafdi.study.residuals import check_registered

            checks = check_registered(registry, session.scenario)
        if as_json:
            doc = {
                "estimators": [e.as_dict() for e in registry.entries()],
                "errors": [e.as_dict() for e in registry.errors],
            }
            if check:
                doc["checks"] = checks
            echo_json(doc, indent=2)
        else:
            _print_table(registry, checks)
        problems = [str(e) for e in registry.errors]
        problems += [msg for msg in checks.values() if msg != "ok"]
        if problems:
            # One line: main() prints it in red and exits with code 2.
            head = f"{len(problems)} problem{'s' if len(problems) != 1 else ''}: "
            raise PluginError(head + "; ".join(problems))

    del estimators_cmd


def _print_table(registry, checks: dict[str, str]) -> None:
    from rich.console import Console
    from rich.table import Table

    from ehafdi.reports.residuals import estimator_rows

    headers, rows = estimator_rows(registry)
    table = Table(title=f"{len(rows)} estimator{'s' if len(rows) != 1 else ''}")
    for h in headers:
        table.add_column(h, overflow="fold")
    if checks:
        table.add_column("contract")
    for row in rows:
        extra = (("ok" if checks[row[0]] == "ok" else "FAILED"),) if checks else ()
        table.add_row(*row, *extra)
    Console().print(table)
