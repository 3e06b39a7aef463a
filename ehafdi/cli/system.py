"""``ehafdi system check FILE``: validate an FDI system file (notes/fdi-system-evaluation.md §1)."""

from __future__ import annotations

from pathlib import Path

import typer

from ehafdi.cli._common import echo_json, make_session

__all__ = ["register"]


def register(app: typer.Typer) -> None:
    """Add the ``system`` command group to ``app``."""
    group = typer.Typer(
        help="Check an FDI system file (detectors with fixed thresholds and fault groups).",
        no_args_is_help=True,
    )

    @group.command("check")
    def check(
        file: Path = typer.Argument(..., help="System TOML file."),
        as_json: bool = typer.Option(False, "--json", help="Print JSON."),
        plugins: list[Path] | None = typer.Option(
            None, "--plugins", metavar="DIR", help="Also load estimator plugins from DIR."
        ),
    ) -> None:
        """Validate a system file: one line, exit 0 when valid, 2 with file:line:col if not."""
        from ehafdi.study.evaluate import check_system

        with make_session(plugins=plugins) as session:
            sy = check_system(session, file)
        groups = ", ".join("+".join(g) for g in sy.groups)
        if as_json:
            echo_json(
                {
                    "file": str(file),
                    "valid": True,
                    "name": sy.name,
                    "detectors": [
                        {
                            "name": d.name,
                            "group": d.label,
                            "expression": d.expression,
                            "thresholds": dict(d.thresholds),
                        }
                        for d in sy.detectors
                    ],
                    "groups": [list(g) for g in sy.groups],
                    "residuals": list(sy.residuals),
                    "persistence": sy.persistence,
                    "scenario": sy.scenario,
                    "design_runs": None
                    if sy.design is None
                    else [sy.design.runs_from, sy.design.stop - 1],
                }
            )
            return
        design = f"design runs {sy.design.describe()}" if sy.design else "no design runs stated"
        typer.echo(
            f"{file}: valid system {sy.name!r}: {len(sy.detectors)} detector(s), groups {groups}; "
            f"persistence {sy.persistence}; {design}"
        )

    app.add_typer(group, name="system")
