"""``ehafdi hyp check FILE...`` / ``ehafdi hyp explain FILE``: the hypothesis language's commands."""

from __future__ import annotations

from pathlib import Path

import typer

from ehafdi.cli._common import echo_json, make_session, split_names, stderr_console

__all__ = ["register"]


def _known(residuals: str | None, plugin_dirs: list[Path]) -> tuple[str, ...]:
    """``--residuals`` if given, else every residual a registered estimator produces."""
    from ehafdi.study.hyp import known_residuals

    names = None if residuals is None else split_names(residuals, "--residuals", "Rx1,Rp1")
    return known_residuals(make_session(plugins=plugin_dirs), names)


def register(app: typer.Typer) -> None:
    """Add the ``hyp`` command group to ``app``."""
    group = typer.Typer(
        help="Check detection-hypothesis (.hyp) files, or explain how one is compiled.",
        no_args_is_help=True,
    )
    residuals_opt = typer.Option(
        None,
        "--residuals",
        help="Comma-separated known residual names (default: those of the registered estimators).",
    )
    # --plugins as on every other command; --plugin-dir, its old name, stays as a hidden alias
    plugins_opt = typer.Option(
        [], "--plugins", metavar="DIR", help="Also load estimator plugins from DIR."
    )
    old_opt = typer.Option([], "--plugin-dir", hidden=True)

    @group.command("check")
    def check(
        files: list[Path] = typer.Argument(..., help=".hyp files to check."),
        residuals: str | None = residuals_opt,
        plugin_dir: list[Path] = plugins_opt,
        old_plugin_dir: list[Path] = old_opt,
        as_json: bool = typer.Option(False, "--json", help="Print JSON."),
    ) -> None:
        """Parse and check each file: exit 0 when all are valid, else one error per bad file, exit 2."""
        from rich.markup import escape

        from ehafdi.cli.app import cut_message
        from ehafdi.reports.hyp import check_line
        from ehafdi.study.hyp import check_files

        results = check_files(files, _known(residuals, [*plugin_dir, *old_plugin_dir]))
        bad = [r for r in results if not r["valid"]]
        if as_json:
            echo_json(results, indent=2)
        else:
            err_console = stderr_console()
            for r in results:
                if r["valid"]:
                    typer.echo(check_line(r))
                else:
                    err_console.print(
                        f"[red]error:[/red] {escape(cut_message(r['error']['text']))}"
                    )
        if bad:
            # SystemExit, not typer.Exit: app.main() runs click with standalone_mode=False, which
            # turns typer.Exit into a return value that main() drops
            raise SystemExit(2)

    @group.command("explain")
    def explain(
        file: Path = typer.Argument(..., help="A .hyp file."),
        residuals: str | None = residuals_opt,
        plugin_dir: list[Path] = plugins_opt,
        old_plugin_dir: list[Path] = old_opt,
        rate: float | None = typer.Option(
            None, "--rate", help="Residual sample rate in Hz, to convert duration windows."
        ),
        as_json: bool = typer.Option(False, "--json", help="Print JSON."),
    ) -> None:
        """Show the AST, the residuals and thresholds needed, and which thresholds sweep in one pass."""
        from ehafdi.reports.hyp import explain_lines
        from ehafdi.study.hyp import explain_file

        info = explain_file(file, _known(residuals, [*plugin_dir, *old_plugin_dir]), rate)
        if as_json:
            echo_json(info, indent=2)
            return
        typer.echo("\n".join(explain_lines(info)))

    app.add_typer(group, name="hyp")
