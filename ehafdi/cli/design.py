"""``ehafdi design``: D-matrix → isolation logic → hypotheses → ROC → thresholds → a system file."""

from __future__ import annotations

from pathlib import Path

import typer

from ehafdi.cli._common import echo_json, make_session, stdout_console
from ehafdi.cli._progress import ProgressBar

__all__ = ["FLAGS", "parse_magnitudes", "register"]

FLAGS = {
    "budget": "--budget",
    "rate": "--rate",
    "deadline": "--deadline",
    "magnitudes": "--magnitudes",
    "hyps": "--hyp",
    "runs": "--runs",
    "out": "--out",
    "faults": "--magnitudes",
}
"""Library parameter → the flag of this command that sets it (for error messages)."""


def parse_magnitudes(text: str) -> str | dict[str, list[float]]:
    """``table1``, or a TOML file of ``F1 = [0.05, 0.07]`` lines (fault → magnitudes)."""
    import re
    import tomllib

    from ehafdi.errors import ConfigError
    from ehafdi.scenario import FAULTS

    if text.strip().lower() == "table1":
        return "table1"
    p = Path(text)
    if not p.is_file():
        raise ConfigError(f"--magnitudes {text!r}: expected table1 or a TOML file (not found)")
    try:
        src = p.read_text(encoding="utf-8")
        data = tomllib.loads(src)
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"--magnitudes {p}: cannot read ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: invalid TOML: {exc}") from None
    out: dict[str, list[float]] = {}
    lines = src.splitlines()
    for key, value in data.items():
        no = next((i for i, ln in enumerate(lines, 1) if re.match(rf"\s*{key}\s*=", ln)), None)
        where = f"{p}:{no}:1" if no else str(p)
        if key not in FAULTS:
            raise ConfigError(f"{where}: unknown fault {key!r}; expected {', '.join(FAULTS)}")
        if (
            not isinstance(value, list)
            or not value
            or any(isinstance(v, bool) or not isinstance(v, int | float) for v in value)
        ):
            raise ConfigError(f"{where}: {key} = {value!r}: expected a list of magnitudes")
        out[key] = [float(v) for v in value]
    if not out:
        raise ConfigError(f"{p}: no magnitudes; expected lines such as F1 = [0.05, 0.07]")
    return out


def register(app: typer.Typer) -> None:
    """Add the ``design`` command to ``app``."""

    @app.command("design")
    def design_cmd(
        budget: float = typer.Option(
            0.05, "--budget", help="System false-alarm budget (per run, or per sample)."
        ),
        rate: str = typer.Option("run", "--rate", help="run or sample."),
        deadline: str | None = typer.Option(
            None, "--deadline", help="Per-run detection deadline after the onset, e.g. 2s."
        ),
        magnitudes: str = typer.Option(
            "table1", "--magnitudes", help="table1 or a TOML file F1 = [0.05, 0.07] ..."
        ),
        hyp: list[Path] | None = typer.Option(
            None, "--hyp", help="Your own .hyp for the groups it targets (repeatable)."
        ),
        runs: int | None = typer.Option(None, "--runs", help="Design runs (default 400)."),
        name: str = typer.Option("design", "--name", help="The system's name."),
        out: Path | None = typer.Option(None, "--out", help="Write the system file here."),
        as_json: bool = typer.Option(False, "--json", help="Print the account as JSON."),
        plot: Path | None = typer.Option(None, "--plot", help="Plot the ROCs to FILE.png."),
        scenario: Path | None = typer.Option(None, "--scenario", help="Scenario TOML."),
        jobs: int | None = typer.Option(None, "--jobs", help="Local worker processes."),
        scheduler: str | None = typer.Option(None, "--scheduler", help="Dask scheduler address."),
        cache_dir: Path | None = typer.Option(None, "--cache-dir", help="Residual bank directory."),
        plugins: list[Path] | None = typer.Option(
            None, "--plugins", metavar="DIR", help="Also load estimator plugins from DIR."
        ),
    ) -> None:
        """Design an FDI system: a detector per isolable group, thresholds within a FA budget.

        D-matrix, isolation logic, one hypothesis per group (or your --hyp), its ROC on the design
        runs, thresholds at equal shares of the budget on the P_FA upper bound; a system file.
        """
        from ehafdi.cli.roc import parse_duration
        from ehafdi.errors import ConfigError
        from ehafdi.study.design import DesignOptions, design_study, write_system

        for h in hyp or ():
            if not h.is_file():
                raise ConfigError(f"--hyp {str(h)!r}: no such file")
        for path, flag in ((out, "--out"), (plot, "--plot")):
            if path is not None and not path.parent.is_dir():
                raise ConfigError(
                    f"{flag} {str(path)!r}: the folder {str(path.parent)!r} does not exist"
                )
        options = DesignOptions(
            budget=budget,
            rate=rate,
            deadline=parse_duration(deadline, "--deadline") if deadline is not None else None,
            magnitudes=parse_magnitudes(magnitudes),
            hyps=tuple(hyp or ()),
            runs=runs,
            name=name,
        )
        try:
            with ProgressBar(disable=as_json) as bar:
                session = make_session(
                    scenario=scenario,
                    plugins=plugins,
                    cache_dir=cache_dir,
                    jobs=jobs,
                    scheduler=scheduler,
                    progress=bar,
                )
                with session:
                    study = design_study(session, options)
            if out is not None:
                write_system(study, out)
        except ConfigError as exc:
            flag = FLAGS.get(exc.param or "")
            raise (exc.for_option(flag) if flag else exc) from None
        if plot is not None:
            from ehafdi.reports.system import plot_design

            plot_design(study, plot)
        if as_json:
            doc = study.as_dict()
            if out is not None:
                doc["out"] = str(out)
            echo_json(doc)
            return
        from rich.markup import escape

        from ehafdi.reports.system import WIDTH, design_lines, design_tables

        con = stdout_console(width=WIDTH)
        for line in design_lines(study):
            con.print(escape(line))
        for head, t in design_tables(study):
            con.print(escape(head))
            con.print(t)
        if out is not None:
            con.print(f"wrote system {out} (check it with `ehafdi system check {out}`)")
        else:
            con.print("the system file (write it with --out FILE.toml):")
            typer.echo(study.toml(Path.cwd()), nl=False)
        if plot is not None:
            con.print(f"wrote plot {plot}")

    del design_cmd
