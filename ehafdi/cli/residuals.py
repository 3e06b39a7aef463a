"""``ehafdi residuals``: a fault and no fault on the same runs, through the residual bank (a
repeated command is read from the cache); per-residual statistics over the steady window, plot."""

from __future__ import annotations

from pathlib import Path

import typer

from ehafdi.cli._common import (
    MAX_MEMORY_HELP,
    PLOT_SUFFIXES,
    check_output,
    check_seed_and_runs,
    echo_json,
    make_session,
    one_fault,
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
        fault_opt: list[str] | None = typer.Option(
            None, "--fault", help="Fault case, e.g. F1=0.09 or NF (default F1=0.09)."
        ),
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
        jobs: int | None = typer.Option(
            None, "--jobs", help="Local worker processes (default: all cores)."
        ),
        cache_dir: Path | None = typer.Option(
            None, "--cache-dir", help="Residual cache (default: $EHAFDI_CACHE or the user cache)."
        ),
        max_memory: str | None = typer.Option(None, "--max-memory", help=MAX_MEMORY_HELP),
    ) -> None:
        """Residual mean and σ over the steady window, fault vs the same seed without fault."""
        from ehafdi.cli.estimators import print_load_errors
        from ehafdi.reports.residuals import check_plot_path
        from ehafdi.study.residuals import check_out_path, estimator_configs, save_study

        fault = one_fault(fault_opt, "F1=0.09")
        check_seed_and_runs(seed, runs)
        names = None if estimators is None else split_names(estimators, "--estimators", "E1,E3")
        if out is not None:
            check_out_path(out, "--out")
            check_output(out, "--out", (".npz",))
        if plot is not None:
            check_plot_path(plot, "--plot")
            check_output(plot, "--plot", PLOT_SUFFIXES)
        with ProgressBar(disable=as_json) as progress:
            session = make_session(
                scenario=scenario, plugins=plugins, cache_dir=cache_dir, jobs=jobs,
                progress=progress, max_memory=max_memory,
            )  # fmt: skip
            session.fault(fault)  # a bad --fault fails before the plugins load
            registry = session.registry
            run_names = names if names is not None else registry.names()
            configs = estimator_configs(registry, run_names, presets=preset or (), sets=set_ or ())
            with session:
                study = session.residuals(fault, runs, estimators=names, configs=configs, seed=seed)
        doc = study.as_dict()
        if out is not None:
            doc["npz"] = str(save_study(study, out, "--out"))
        if plot is not None:
            from ehafdi.reports.residuals import plot_residual_grid

            doc["plot"] = str(plot_residual_grid(study, plot, what="--plot"))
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
