"""``ehafdi dmatrix``: the simulated D-matrix (Table 2), its effect sizes and non-isolable groups."""

from __future__ import annotations

from pathlib import Path

import typer

from ehafdi.cli._common import (
    MAX_MEMORY_HELP,
    PLOT_SUFFIXES,
    check_output,
    echo_json,
    make_session,
    print_written,
    split_names,
    stdout_console,
    unique_faults,
)
from ehafdi.cli._progress import ProgressBar

__all__ = ["StudyOptions", "register", "run_study"]


class StudyOptions:
    """The options ``dmatrix`` and ``logic`` share, as typer parameters."""

    scenario = typer.Option(None, "--scenario", help="Scenario TOML (default: the paper's).")
    runs = typer.Option(None, "--runs", help="Monte Carlo runs per case (default 20).")
    fault = typer.Option(
        None,
        "--fault",
        metavar="F1=0.09",
        help="Magnitude for a fault (repeatable; default: the largest of Table 1).",
    )
    residuals = typer.Option(
        None,
        "--residuals",
        metavar="Rx1,Rp1,...",
        help="Residual columns (default: every registered one, the paper's ten first).",
    )
    jobs = typer.Option(None, "--jobs", help="Local worker processes (default: all cores).")
    scheduler = typer.Option(
        None, "--scheduler", metavar="ADDRESS", help="Dask scheduler, e.g. tcp://host:8786."
    )
    cache_dir = typer.Option(
        None, "--cache-dir", help="Residual cache (default: $EHAFDI_CACHE or the user cache)."
    )
    plugins = typer.Option(None, "--plugins", metavar="DIR", help="Also load plugins from DIR.")
    max_memory = typer.Option(None, "--max-memory", help=MAX_MEMORY_HELP)


def run_study(
    scenario: Path | None,
    runs: int | None,
    fault: list[str] | None,
    residuals: str | None,
    jobs: int | None,
    scheduler: str | None,
    cache_dir: Path | None,
    plugins: list[Path] | None,
    quiet: bool,
    *,
    logic: bool = False,
    max_memory: str | None = None,
):
    """Validate the shared options, build the Session, run its ``dmatrix`` (or ``logic``) study."""
    from ehafdi.errors import ConfigError
    from ehafdi.scenario import parse_fault

    unique_faults(fault or ())
    cases = []
    for text in fault or ():
        case = parse_fault(text)
        if case.fault is None:
            raise ConfigError("--fault NF: NF is always the reference row; name a fault F1..F5")
        cases.append(case)
    if runs is not None and runs < 2:
        raise ConfigError(f"--runs {runs}: expected at least 2 runs (a run-to-run spread)")
    names = None if residuals is None else split_names(residuals, "--residuals", "Rx1,Rp1")
    with ProgressBar(disable=quiet) as bar:
        session = make_session(
            scenario=scenario,
            plugins=plugins,
            cache_dir=cache_dir,
            jobs=jobs,
            scheduler=scheduler,
            progress=bar,
            max_memory=max_memory,
        )
        with session:
            study = session.logic if logic else session.dmatrix
            return study(runs=runs, faults=cases, residuals=names)


def register(app: typer.Typer) -> None:
    """Add the ``dmatrix`` command to ``app``."""

    @app.command("dmatrix")
    def dmatrix_cmd(
        scenario: Path | None = StudyOptions.scenario,
        runs: int | None = StudyOptions.runs,
        fault: list[str] | None = StudyOptions.fault,
        residuals: str | None = StudyOptions.residuals,
        effects: bool = typer.Option(False, "--effects", help="Also print the effect sizes."),
        as_json: bool = typer.Option(False, "--json", help="Print the result as JSON."),
        csv_file: Path | None = typer.Option(None, "--csv", help="Write every cell to FILE.csv."),
        plot: Path | None = typer.Option(None, "--plot", help="Heatmap to FILE.png."),
        jobs: int | None = StudyOptions.jobs,
        scheduler: str | None = StudyOptions.scheduler,
        cache_dir: Path | None = StudyOptions.cache_dir,
        plugins: list[Path] | None = StudyOptions.plugins,
        max_memory: str | None = StudyOptions.max_memory,
    ) -> None:
        """The D-matrix of the scenario (like the paper's Table 2) and the non-isolable groups."""
        from ehafdi.reports.dmatrix import plot_heatmap, write_csv

        check_output(csv_file, "--csv", (".csv",))
        check_output(plot, "--plot", PLOT_SUFFIXES)
        study = run_study(
            scenario, runs, fault, residuals, jobs, scheduler, cache_dir, plugins, as_json,
            max_memory=max_memory,
        )  # fmt: skip
        doc = study.to_json()
        if csv_file is not None:
            doc["csv"] = str(write_csv(study.dmatrix, csv_file))
        if plot is not None:
            doc["plot"] = str(plot_heatmap(study.dmatrix, plot))
        if as_json:
            echo_json(doc, indent=1)
            return
        print_dmatrix(study, effects=effects, doc=doc)

    del dmatrix_cmd


def print_dmatrix(study, *, effects: bool, doc: dict) -> None:
    """The Table 2-like table, the rule, the non-isolable groups and the agreement with Table 2."""
    from ehafdi.reports.dmatrix import dmatrix_table, effects_table, paper_agreement

    dm = study.dmatrix
    con = stdout_console(width=160)
    con.print(dmatrix_table(dm))
    con.print(f"rule: {dm.rule.describe()}")
    groups = dm.non_isolable
    con.print(
        "non-isolable groups: "
        + ("; ".join(" ≡ ".join(g) for g in groups) if groups else "none (every row differs)")
    )
    agree, total, diff = paper_agreement(dm)
    if total:
        cells = ", ".join(f"{f}/{r} ({o} vs {p})" for f, r, o, p in diff) or "none"
        con.print(
            f"agreement with the paper's Table 2: {agree}/{total} cells; differing (*): {cells}"
        )
    if effects:
        con.print(effects_table(dm))
    t = study.timings
    con.print(
        f"[dim]{dm.n_runs} runs per case; estimators {', '.join(study.estimators)}; "
        f"{int(t['chunks_computed'])} chunks computed; {t['total_s']:.1f} s[/dim]"
    )
    print_written(con, doc, ("csv", "plot"))
