"""``ehafdi residuals``: simulate a fault and no fault with the same seed, run the estimators,
print per-residual statistics over the steady window, plot the residual grid."""

from __future__ import annotations

from pathlib import Path

import typer

from ehafdi.cli._common import (
    check_seed_and_runs,
    echo_json,
    load_plugins,
    print_written,
    split_names,
    stdout_console,
)
from ehafdi.cli._progress import ProgressBar

__all__ = ["register"]


def register(app: typer.Typer) -> None:
    """Add the ``residuals`` command to ``app``."""

    @app.command("residuals")
    def residuals_cmd(
        fault: str = typer.Option("F1=0.09", "--fault", help="Fault case, e.g. F1=0.09 or NF."),
        estimators: str | None = typer.Option(
            None,
            "--estimators",
            metavar="E1,E3",
            help="Comma-separated estimator names (default: every registered one).",
        ),
        seed: int | None = typer.Option(None, "--seed", help="Override monte_carlo.seed."),
        runs: int = typer.Option(1, "--runs", help="Number of runs (indices 0..N-1)."),
        plot: Path | None = typer.Option(
            None, "--plot", help="Plot the residual grid of run 0 to FILE.png."
        ),
        out: Path | None = typer.Option(
            None, "--out", help="Write both cases' residuals to FILE.npz."
        ),
        as_json: bool = typer.Option(False, "--json", help="Print the statistics as JSON."),
        scenario: Path | None = typer.Option(
            None, "--scenario", help="Scenario TOML (default: the paper's scenario)."
        ),
        preset: list[str] | None = typer.Option(
            None,
            "--preset",
            metavar="[NAME=]PRESET",
            help="Named tuning, e.g. fast (every estimator that has it) or E1=fast (repeatable).",
        ),
        set_: list[str] | None = typer.Option(
            None,
            "--set",
            metavar="NAME.FIELD=VALUE",
            help="Override one config field, e.g. E3.tau_K=50 (repeatable).",
        ),
        plugins: list[Path] | None = typer.Option(
            None,
            "--plugins",
            metavar="DIR",
            help="Also load plugins from DIR (repeatable; also $EHAFDI_PLUGINS).",
        ),
    ) -> None:
        """Residual mean and σ over the steady window, fault vs the same seed without fault."""
        from ehafdi.cli.estimators import print_load_errors
        from ehafdi.reports.residuals import check_plot_path
        from ehafdi.scenario import load_scenario, parse_fault, validate_fault
        from ehafdi.study.residuals import (
            check_out_path,
            estimator_configs,
            residual_study,
            save_study,
        )

        sc = load_scenario(scenario)
        check_seed_and_runs(seed, runs)
        case = validate_fault(parse_fault(fault), sc)
        names = None if estimators is None else split_names(estimators, "--estimators", "E1,E3")
        if out is not None:
            check_out_path(out)
        if plot is not None:
            check_plot_path(plot)
        registry = load_plugins(plugins)
        run_names = names if names is not None else registry.names()
        configs = estimator_configs(registry, run_names, presets=preset or (), sets=set_ or ())
        with ProgressBar(disable=as_json, unit="steps") as progress:
            study = residual_study(
                sc,
                case,
                estimators=names,
                configs=configs,
                runs=runs,
                seed=seed,
                registry=registry,
                progress=progress,
            )
        doc = study.as_dict()
        if out is not None:
            doc["npz"] = str(save_study(study, out))
        if plot is not None:
            from ehafdi.reports.residuals import plot_residual_grid

            doc["plot"] = str(plot_residual_grid(study, plot))
        if as_json:
            echo_json(doc, indent=2)
        else:
            _print_stats(study, doc)
        # After the results: when the study fails instead, its one error line names these.
        if registry.errors:
            print_load_errors(registry, warn=True)

    del residuals_cmd


def _print_stats(study, doc: dict) -> None:
    from rich.table import Table

    from ehafdi.reports.residuals import stats_rows

    headers, rows = stats_rows(study)
    n = len(study.runs)
    title = (
        f"{study.case.label} vs NF: {n} run{'s' if n != 1 else ''}, seed {study.seed}, "
        f"steady window {study.window[0]:g}–{study.window[1]:g} s at {study.fault.rate:g} Hz"
    )
    table = Table(title=title)
    for h in headers:
        table.add_column(h, justify="left" if h in ("residual", "est.") else "right")
    for row in rows:
        table.add_row(*row)
    con = stdout_console(width=140)  # piped: do not squeeze nine numeric columns into 80
    con.print(table)
    print_written(con, doc, ("npz", "plot"))
