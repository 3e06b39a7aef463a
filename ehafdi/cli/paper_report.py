"""``ehafdi paper``: the whole paper recomputed into one report folder.

The command checks every input first (the scenario and the fault cases the report needs, the run
counts, the ``.hyp`` and system files, the size against ``--max-memory``, then the output
folder), before the bank is touched; then it runs
:func:`ehafdi.study.paper_report.paper_study` on one session, writes the report with
:func:`ehafdi.reports.paper_report.write_paper_report` (figures drawn in ``--jobs`` processes)
and prints the claims table and where the report is.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import typer

from ehafdi.cli._common import MAX_MEMORY_HELP, echo_json, make_session, stdout_console

__all__ = ["StageProgress", "register"]


def _eta(seconds: float) -> str:
    seconds = max(0, round(seconds))
    m, s = divmod(seconds, 60)
    return f"{m}m{s:02d}s" if m else f"{s}s"


class StageProgress:
    """``progress(stage, runs_done, runs_total)`` on stderr: a rich bar on a terminal, else plain
    lines (one per stage, and at most one every ``every`` seconds within a stage).

    The runs are the case-runs the bank computes; the rate and the time left are over the
    whole report (a warm bank computes none, and the line says so).
    """

    def __init__(self, disable: bool = False, *, every: float = 10.0, stream: Any = None):
        self.stream = stream if stream is not None else sys.stderr
        self.disable = disable
        self.every = every
        self.t0 = time.perf_counter()
        self.stage = None
        self.last_line = 0.0
        self.last_done = -1
        self.bar = None
        self.task = None
        if not disable and getattr(self.stream, "isatty", lambda: False)():
            from rich.console import Console
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self.bar = Progress(
                TextColumn("{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("runs"),
                TextColumn("{task.fields[rate]}"),
                TimeElapsedColumn(),
                TimeRemainingColumn(),
                console=Console(file=self.stream),
                transient=True,
            )

    def __enter__(self) -> StageProgress:
        if self.bar is not None:
            self.bar.__enter__()
        return self

    def __exit__(self, *exc: Any) -> None:
        if self.bar is not None:
            self.bar.__exit__(*exc)

    def line(self, stage: str, done: int, total: int) -> str:
        """The plain progress line."""
        el = time.perf_counter() - self.t0
        rate = done / el if el > 0 and done else 0.0
        if total == 0:
            return f"paper: [{stage}] all runs read from the bank, {_eta(el)} elapsed"
        eta = _eta((total - done) / rate) if rate > 0 else "–"
        return (
            f"paper: [{stage}] {done}/{total} runs, {rate:.1f} runs/s, ETA {eta}, "
            f"{_eta(el)} elapsed"
        )

    def __call__(self, stage: str, done: int, total: int) -> None:
        if self.disable:
            return
        if self.bar is not None:
            el = time.perf_counter() - self.t0
            rate = f"{done / el:.1f} runs/s" if el > 0 and done else "– runs/s"
            if self.task is None:
                self.task = self.bar.add_task(stage, total=max(total, 1), rate=rate)
            self.bar.update(
                self.task, completed=done, total=max(total, 1), description=stage, rate=rate
            )
            return
        now = time.perf_counter()
        new_stage = stage != self.stage
        if new_stage or (now - self.last_line >= self.every and done != self.last_done):
            self.stage, self.last_line, self.last_done = stage, now, done
            print(self.line(stage, done, total), file=self.stream, flush=True)


def register(app: typer.Typer) -> None:
    """Add the ``paper`` command to ``app``."""

    @app.command("paper")
    def paper_cmd(
        out: Path = typer.Option(
            Path("paper-report"), "--out", help="Report folder (created; default paper-report/)."
        ),
        runs: int | None = typer.Option(
            None, "--runs", help="Runs per ROC case (default: the scenario's, 400)."
        ),
        jobs: int | None = typer.Option(
            None, "--jobs", help="Local worker processes (the bank's runs, the figures)."
        ),
        scheduler: str | None = typer.Option(None, "--scheduler", help="Dask scheduler address."),
        scenario: Path | None = typer.Option(None, "--scenario", help="Scenario TOML."),
        as_json: bool = typer.Option(False, "--json", help="Print report.json on stdout."),
        force: bool = typer.Option(
            False,
            "--force",
            help="Write into a folder holding other files (they are kept, never deleted).",
        ),
        cache_dir: Path | None = typer.Option(None, "--cache-dir", help="Residual bank directory."),
        max_memory: str | None = typer.Option(None, "--max-memory", help=MAX_MEMORY_HELP),
    ) -> None:
        """Recompute the paper's tables, figures and claims into one report (HTML, MD, CSV, JSON)."""
        from ehafdi.errors import ConfigError
        from ehafdi.reports.paper_report import (
            EarlyFigures,
            check_out_dir,
            residual_figure_jobs,
            write_paper_report,
        )
        from ehafdi.study.paper_report import PaperOptions, paper_cases, paper_study

        if runs is not None and runs < 2:
            raise ConfigError(f"--runs {runs}: expected an integer >= 2 (intervals need two runs)")
        session = make_session(
            scenario=scenario,
            cache_dir=cache_dir,
            jobs=jobs,
            scheduler=scheduler,
            max_memory=max_memory,
        )
        paper_cases(session.scenario)  # every fault case the report needs, before any work
        t0 = time.perf_counter()
        workers = _workers(jobs)
        # Figures 3, 4, 10, 11 are drawn in a forked process while the study goes on
        early = EarlyFigures(out, workers)
        try:
            with session, StageProgress(disable=as_json) as progress:
                # the sizes and every input are checked first, then the output folder, then
                # the bank is touched
                study = paper_study(
                    session,
                    PaperOptions(runs=runs),
                    progress=progress,
                    ready=lambda: check_out_dir(out, force=force),
                    on_figures=lambda figs: early.start(residual_figure_jobs(figs)),
                )
            report, files = write_paper_report(
                study, out, force=force, workers=workers, early=early
            )
        finally:
            early.discard()
        if as_json:
            echo_json(json.loads((out / "report.json").read_text()))
            return
        _summary(report, out, files, time.perf_counter() - t0)

    del paper_cmd


def _workers(jobs: int | None) -> int:
    """Processes that draw the figures: ``--jobs``, else every core this process may use."""
    if jobs is not None:
        return jobs
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def _summary(report: Any, out: Path, files: list[str], seconds: float) -> None:
    from rich.markup import escape
    from rich.table import Table

    con = stdout_console(width=100)
    counts: dict[str, int] = {}
    tab = Table(title=None, show_lines=False, expand=False, pad_edge=False)
    tab.add_column("#", no_wrap=True)
    tab.add_column("verdict", no_wrap=True)
    tab.add_column("claim", overflow="fold")
    style = {
        "reproduced": "green",
        "reproduced in a variant": "yellow",
        "not reproduced": "red",
        "not evaluated": "dim",
    }
    for c in report.claims:
        a = c.assess()
        v = a.verdict.value
        counts[v] = counts.get(v, 0) + 1
        tab.add_row(c.id, f"[{style[v]}]{v}[/]", escape(c.text))
    head = ", ".join(f"{n} {v}" for v, n in counts.items())
    con.print(f"{len(report.claims)} claims of the paper: {head}")
    con.print(tab)
    con.print(f"report: {out / 'index.html'} ({len(files)} files, {seconds:.1f} s)")
