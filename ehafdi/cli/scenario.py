"""``ehafdi scenario show`` / ``ehafdi scenario check FILE``."""

from __future__ import annotations

from pathlib import Path

import typer

from ehafdi.cli._common import echo_json

__all__ = ["register"]


def register(app: typer.Typer) -> None:
    """Add the ``scenario`` command group to ``app``."""
    group = typer.Typer(
        help="Show the paper's scenario as editable TOML, or check a scenario file.",
        no_args_is_help=True,
    )

    @group.command("show")
    def show(
        scenario: Path | None = typer.Option(
            None, "--scenario", help="Show this file (validated) instead of the default."
        ),
        as_json: bool = typer.Option(False, "--json", help="Print JSON instead of TOML."),
    ) -> None:
        """Print the scenario (default: the embedded paper scenario) as TOML that round-trips."""
        from ehafdi.scenario import load_scenario, scenario_to_toml

        sc = load_scenario(scenario)
        if as_json:
            echo_json({**sc.to_dict(), "fingerprint": sc.fingerprint()}, indent=2)
        else:
            typer.echo(scenario_to_toml(sc), nl=False)

    @group.command("check")
    def check(
        file: Path = typer.Argument(..., help="Scenario TOML file."),
        as_json: bool = typer.Option(False, "--json", help="Print JSON."),
    ) -> None:
        """Validate a scenario file: one line, exit 0 when valid, exit 2 with the error otherwise."""
        from ehafdi.scenario import load_scenario

        sc = load_scenario(file)
        if as_json:
            echo_json({"file": str(file), "valid": True, "fingerprint": sc.fingerprint()})
        else:
            typer.echo(f"{file}: valid scenario (fingerprint {sc.fingerprint()[:12]})")

    app.add_typer(group, name="scenario")
