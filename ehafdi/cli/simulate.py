"""``ehafdi simulate``: Monte Carlo runs of the EHA plant, summary, npz, plot."""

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
)

__all__ = ["register"]


def register(app: typer.Typer) -> None:
    """Add the ``simulate`` command to ``app``."""

    @app.command("simulate")
    def simulate_cmd(
        scenario: Path | None = typer.Option(
            None, "--scenario", help="Scenario TOML (default: the paper's scenario)."
        ),
        fault: list[str] | None = typer.Option(
            None, "--fault", help="Fault case, e.g. F1=0.09 or NF (default NF)."
        ),
        seed: int | None = typer.Option(None, "--seed", help="Override monte_carlo.seed."),
        runs: int = typer.Option(1, "--runs", help="Number of runs (indices 0..N-1)."),
        out: Path | None = typer.Option(None, "--out", help="Write the signals to FILE.npz."),
        plot: Path | None = typer.Option(
            None, "--plot", help="Plot x_c/x_m, P_mm, i_cm of run 0 to FILE.png."
        ),
        as_json: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
        max_memory: str | None = typer.Option(None, "--max-memory", help=MAX_MEMORY_HELP),
    ) -> None:
        """Simulate the EHA; print ranges and time in saturation / dead zone."""
        from ehafdi.reports.simulate import plot_simulation, save_npz, summarize

        case = one_fault(fault, "NF")
        check_seed_and_runs(seed, runs)
        check_output(out, "--out", (".npz",))
        check_output(plot, "--plot", PLOT_SUFFIXES)
        session = make_session(scenario=scenario, max_memory=max_memory)
        session.fault(case)  # a bad --fault fails before any run
        sim = session.simulate(case, runs, seed=seed)
        summary = summarize(sim)
        if out is not None:
            summary["npz"] = str(save_npz(sim, out))
        if plot is not None:
            summary["plot"] = str(plot_simulation(sim, plot))
        if as_json:
            echo_json(summary, indent=2)
            return
        _print_summary(summary)

    del simulate_cmd


def _print_summary(summary: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    con = Console()
    n = len(summary["runs"])
    title = (
        f"{summary['fault']}: {n} run{'s' if n != 1 else ''}, seed {summary['seed']}, "
        f"{summary['t_end_s']:g} s, {summary['integrator']} at {summary['plant_step_s'] * 1e6:g} µs"
    )
    table = Table(title=title)
    for col in ("signal", "unit", "min", "max", "mean"):
        table.add_column(col, justify="left" if col in ("signal", "unit") else "right")
    for name, r in summary["ranges"].items():
        table.add_row(name, r["unit"], f"{r['min']:.4g}", f"{r['max']:.4g}", f"{r['mean']:.4g}")
    con.print(table)
    times = Table(title="time per run")
    for col in ("condition", "mean (s)", "max (s)", "mean (% of run)"):
        times.add_column(col, justify="left" if col == "condition" else "right")
    for name, r in summary["time"].items():
        times.add_row(name, f"{r['mean_s']:.4g}", f"{r['max_s']:.4g}", f"{r['mean_percent']:.3g}")
    con.print(times)
    print_written(con, summary, ("npz", "plot"))
