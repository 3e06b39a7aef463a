"""``ehafdi evaluate SYSTEM``: an FDI system measured on runs its design never saw."""

from __future__ import annotations

from pathlib import Path

import typer

from ehafdi.cli._common import echo_json, make_session, stdout_console
from ehafdi.cli._progress import ProgressBar

__all__ = ["FLAGS", "register"]

FLAGS = {
    "faults": "--faults",
    "runs": "--runs",
    "runs_from": "--runs-from",
    "persistence": "--persist",
    "also_in_sample": "--also-in-sample",
    "level": "--level",
}
"""Library parameter → the flag of this command that sets it (for error messages)."""


def parse_faults(items: list[str] | None) -> tuple | None:
    """``--faults table1`` (the default) or ``--faults F1=0.03,0.07`` (repeatable)."""
    from ehafdi.cli.roc import parse_fault_list
    from ehafdi.errors import ConfigError

    if not items:
        return None
    if [i.strip().lower() for i in items] == ["table1"]:
        return None
    out = []
    for item in items:
        if item.strip().lower() == "table1":
            raise ConfigError("--faults table1 stands alone (it is every Table 1 magnitude)")
        for c in parse_fault_list(item, "--faults"):
            if c.fault is None:
                raise ConfigError("--faults NF: NF is always evaluated; name faults F1..F5")
            out.append(c)
    return tuple(out)


def register(app: typer.Typer) -> None:
    """Add the ``evaluate`` command to ``app``."""

    @app.command("evaluate")
    def evaluate_cmd(
        system: Path = typer.Argument(..., help="System TOML file (see `ehafdi system check`)."),
        faults: list[str] | None = typer.Option(
            None,
            "--faults",
            help="table1 (default: every Table 1 magnitude) or F1=0.03,0.07 (repeatable).",
        ),
        runs: int | None = typer.Option(None, "--runs", help="Runs per mode (default 400)."),
        runs_from: int | None = typer.Option(
            None, "--runs-from", help="First run index (default 10000, disjoint from design)."
        ),
        persist: int | None = typer.Option(
            None, "--persist", help="Persistence p in samples (default: the system's)."
        ),
        allow_overlap: bool = typer.Option(
            False, "--allow-overlap", help="Accept runs overlapping the design runs (in-sample)."
        ),
        also_in_sample: bool = typer.Option(
            False, "--also-in-sample", help="Also print the figures on the design runs."
        ),
        level: float = typer.Option(0.95, "--level", help="Confidence level of the intervals."),
        as_json: bool = typer.Option(False, "--json", help="Print every figure as JSON."),
        csv_path: Path | None = typer.Option(None, "--csv", help="Write every figure to FILE."),
        plot: Path | None = typer.Option(None, "--plot", help="Plot to FILE.png."),
        scenario: Path | None = typer.Option(None, "--scenario", help="Scenario TOML."),
        jobs: int | None = typer.Option(None, "--jobs", help="Local worker processes."),
        scheduler: str | None = typer.Option(None, "--scheduler", help="Dask scheduler address."),
        cache_dir: Path | None = typer.Option(None, "--cache-dir", help="Residual bank directory."),
        plugins: list[Path] | None = typer.Option(
            None, "--plugins", metavar="DIR", help="Also load estimator plugins from DIR."
        ),
    ) -> None:
        """Measure a system on held-out runs: confusion matrices, P_D, isolation, delays.

        Also the DAMADICS-style indices and the minimum detectable and isolable magnitudes, on
        evaluation runs disjoint from the system's design runs (from run 10000 by default).
        """
        from ehafdi.errors import ConfigError
        from ehafdi.study.evaluate import EvaluateOptions, evaluate_study

        for path, flag in ((csv_path, "--csv"), (plot, "--plot")):
            if path is not None and not path.parent.is_dir():
                raise ConfigError(f"{flag} {path}: the folder {path.parent} does not exist")
        options = EvaluateOptions(
            faults=parse_faults(faults),
            runs=runs,
            runs_from=runs_from,
            persistence=persist,
            allow_overlap=allow_overlap,
            also_in_sample=also_in_sample,
            level=level,
        )
        try:
            with ProgressBar(disable=as_json, units={"evaluate": "cases"}) as bar:
                session = make_session(
                    scenario=scenario,
                    plugins=plugins,
                    cache_dir=cache_dir,
                    jobs=jobs,
                    scheduler=scheduler,
                    progress=bar,
                )
                with session:
                    study = evaluate_study(session, system, options)
        except ConfigError as exc:
            flag = FLAGS.get(exc.param or "")
            raise (exc.for_option(flag) if flag else exc) from None
        if csv_path is not None:
            from ehafdi.reports.system import write_evaluation_csv

            write_evaluation_csv(study, csv_path)
        if plot is not None:
            from ehafdi.reports.system import plot_evaluation

            plot_evaluation(study, plot)
        if as_json:
            echo_json(study.as_dict())
            return
        from rich.markup import escape

        from ehafdi.reports.system import WIDTH, evaluate_lines, evaluate_tables

        con = stdout_console(width=WIDTH)
        for line in evaluate_lines(study):
            con.print(escape(line))
        for head, t in evaluate_tables(study):
            con.print(escape(head))
            con.print(t)
        for path, what in ((csv_path, "csv"), (plot, "plot")):
            if path is not None:
                con.print(f"wrote {what} {path}")

    del evaluate_cmd
