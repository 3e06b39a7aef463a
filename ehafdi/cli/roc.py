"""``ehafdi roc``: joint ROC of a hypothesis over its threshold grid, or a single-residual ROC."""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any

import typer

from ehafdi.cli._common import (
    MAX_MEMORY_HELP,
    PLOT_SUFFIXES,
    _short,
    check_choice,
    check_level,
    check_output,
    echo_json,
    make_session,
    stdout_console,
)
from ehafdi.cli._progress import ProgressBar

__all__ = ["parse_duration", "parse_fault_list", "parse_sweep", "parse_window", "register"]

_DUR = re.compile(r"^\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*(ms|s)?\s*$")


def parse_duration(text: str, option: str) -> float:
    """``"2s"``, ``"2"`` (seconds) or ``"500ms"`` → seconds."""
    from ehafdi.errors import ConfigError

    m = _DUR.match(text)
    if m is None:
        raise ConfigError(
            f"{option} {_short(text, 40)!r}: expected a duration such as 2s, 2 or 500ms"
        )
    value = float(m.group(1))
    if not math.isfinite(value):
        raise ConfigError(f"{option} {_short(text, 40)!r}: expected a finite duration")
    return value / 1000.0 if m.group(2) == "ms" else value


def parse_window(text: str) -> tuple[float, float]:
    """``"8s:12s"`` → ``(8.0, 12.0)``."""
    from ehafdi.errors import ConfigError

    parts = text.split(":")
    if len(parts) != 2:
        raise ConfigError(f"--window {_short(text, 40)!r}: expected START:END such as 8s:12s")
    t0, t1 = (parse_duration(p, "--window") for p in parts)
    return t0, t1


def parse_fault_list(text: str, option: str) -> list:
    """``"F1=0.07,0.09"`` → two :class:`FaultCase`; ``"NF"`` → ``[NF]``."""
    from ehafdi.errors import ConfigError

    if "=" not in text:
        return [_parse_one(text, option)]
    code, mags = text.split("=", 1)
    items = [m.strip() for m in mags.split(",")]
    if not all(items):
        raise ConfigError(
            f"{option} {_short(text, 40)!r}: expected CODE=m1,m2,... such as F1=0.07,0.09"
        )
    cases = [_parse_one(f"{code}={m}", option) for m in items]
    seen = set()
    for c in cases:
        if c in seen:
            raise ConfigError(f"{option} {_short(text, 40)}: {c.label} is given twice")
        seen.add(c)
    return cases


def _parse_one(text: str, option: str):
    """One fault case, the error naming ``option``."""
    from ehafdi.errors import ConfigError
    from ehafdi.scenario import parse_fault

    try:
        return parse_fault(text)
    except ConfigError as exc:
        msg = str(exc)
        raise ConfigError(
            msg.replace("fault", option, 1) if msg.startswith("fault") else f"{option}: {msg}"
        ) from None


def parse_sweep(text: str) -> tuple[str, tuple[float, ...]]:
    """``"Tx3=0.1,0.15"`` or ``"Tx3=0:0.25:0.005"`` (start:stop:step, stop included)."""
    import numpy as np

    from ehafdi.errors import ConfigError

    if "=" not in text:
        raise ConfigError(
            f"--sweep {_short(text, 40)!r}: expected NAME=v1,v2,... or NAME=start:stop:step"
        )
    from ehafdi.study.roc import MAX_SWEEP_VALUES

    name, spec = (s.strip() for s in text.split("=", 1))
    try:
        if ":" in spec:
            a, b, step = (float(x) for x in spec.split(":"))
            if not all(map(math.isfinite, (a, b, step))) or step <= 0 or b < a:
                raise ValueError
            n = int(np.floor((b - a) / step + 1e-9)) + 1
            if n > MAX_SWEEP_VALUES:  # counted before a value is made
                raise OverflowError(n)
            # values from integer multiples of the step (no accumulated rounding)
            vals = tuple(round(a + i * step, 12) for i in range(n))
        else:
            items = [x for x in spec.split(",") if x.strip()]
            if len(items) > MAX_SWEEP_VALUES:
                raise OverflowError(len(items))
            vals = tuple(float(x) for x in items)
            if not all(map(math.isfinite, vals)):
                raise ValueError
    except OverflowError as exc:
        raise ConfigError(
            f"--sweep {_short(text, 40)}: {exc.args[0]} values; expected at most "
            f"{MAX_SWEEP_VALUES} (the limit of a .hyp sweep line)"
        ) from None
    except ValueError:
        raise ConfigError(
            f"--sweep {_short(text, 40)!r}: expected NAME=v1,v2,... or NAME=start:stop:step "
            f"with finite values and step > 0"
        ) from None
    if not vals:
        raise ConfigError(
            f"--sweep {_short(text, 40)!r}: the sweep has no values; expected at least one"
        )
    return name, vals


def register(app: typer.Typer) -> None:
    """Add the ``roc`` command to ``app``."""

    @app.command("roc")
    def roc_cmd(
        hyp: Path | None = typer.Option(None, "--hyp", help="A .hyp file (joint ROC)."),
        residual: str | None = typer.Option(
            None, "--residual", help="Single-residual ROC of RESIDUAL > T (e.g. Rx3)."
        ),
        fault: list[str] | None = typer.Option(
            None, "--fault", help="Target magnitudes, e.g. F1=0.07,0.09 (repeatable)."
        ),
        fas: list[str] | None = typer.Option(
            None, "--fas", help="False-alarm set: NF, F2=5 (repeatable) or all (default: NF)."
        ),
        runs: int | None = typer.Option(None, "--runs", help="Runs per case (default 400)."),
        rate: str = typer.Option(
            "sample", "--rate", help="Rate of the tables and plot: sample or run."
        ),
        window: str | None = typer.Option(
            None, "--window", help="Per-sample window START:END (default 8s:12s)."
        ),
        deadline: str | None = typer.Option(
            None,
            "--deadline",
            help="Per-run detection window from the onset (default: to the end).",
        ),
        sweep: list[str] | None = typer.Option(
            None, "--sweep", help="Override a sweep: Tx3=0.1,0.15 or Tx3=0:0.25:0.005."
        ),
        pd_min: float = typer.Option(0.9, "--pd-min", help="Acceptance: P_D > this."),
        pfa_max: float = typer.Option(0.1, "--pfa-max", help="Acceptance: P_FA < this."),
        on_bounds: bool = typer.Option(
            False, "--on-bounds", help="Apply the acceptance rule to the confidence bounds."
        ),
        level: float = typer.Option(0.95, "--level", help="Confidence level of the intervals."),
        run_interval: str = typer.Option(
            "wilson", "--run-interval", help="Per-run interval: wilson or exact."
        ),
        sample_interval: str = typer.Option(
            "t", "--sample-interval", help="Per-sample interval over runs: t or bootstrap."
        ),
        as_json: bool = typer.Option(False, "--json", help="Print the results as JSON."),
        csv_path: Path | None = typer.Option(None, "--csv", help="Write every grid point to FILE."),
        plot: Path | None = typer.Option(None, "--plot", help="Plot the ROC to FILE.png."),
        scenario: Path | None = typer.Option(None, "--scenario", help="Scenario TOML."),
        jobs: int | None = typer.Option(None, "--jobs", help="Local worker processes."),
        scheduler: str | None = typer.Option(None, "--scheduler", help="Dask scheduler address."),
        cache_dir: Path | None = typer.Option(None, "--cache-dir", help="Residual bank directory."),
        plugins: list[Path] | None = typer.Option(
            None, "--plugins", metavar="DIR", help="Also load estimator plugins from DIR."
        ),
        tables: bool = typer.Option(
            False, "--tables", help="Also print the full threshold grids (P_D, P_FA per cell)."
        ),
        max_memory: str | None = typer.Option(None, "--max-memory", help=MAX_MEMORY_HELP),
    ) -> None:
        """P_D and P_FA per sample and per run over a hypothesis's threshold grid (or one residual)."""
        from ehafdi.errors import ConfigError
        from ehafdi.study.roc import RATES, Acceptance, RocOptions

        if (hyp is None) == (residual is None):
            raise ConfigError("give exactly one of --hyp FILE or --residual NAME")
        check_choice(rate, RATES, "--rate")
        check_level(level, "--level")
        from ehafdi.study.roc import BINOMIAL_METHODS, RUN_MEAN_METHODS

        check_choice(run_interval, BINOMIAL_METHODS, "--run-interval")
        check_choice(sample_interval, RUN_MEAN_METHODS, "--sample-interval")
        for value, option in ((pd_min, "--pd-min"), (pfa_max, "--pfa-max")):
            if not 0.0 <= value <= 1.0:
                raise ConfigError(f"{option} {value!r}: expected a probability in [0, 1]")
        if runs is not None and runs < 2:
            raise ConfigError(f"--runs {runs}: expected at least 2 runs (intervals need two)")
        check_output(csv_path, "--csv", (".csv",))
        check_output(plot, "--plot", PLOT_SUFFIXES)
        if hyp is not None and not hyp.is_file():
            raise ConfigError(f"--hyp {_short(str(hyp))}: no such file")
        faults = [c for f in fault or () for c in parse_fault_list(f, "--fault")] or None
        if faults and len(set(faults)) < len(faults):
            dup = next(c for c in faults if faults.count(c) > 1)
            raise ConfigError(f"--fault {dup.label}: given twice; expected each case once")
        win = parse_window(window) if window is not None else None
        dl = parse_duration(deadline, "--deadline") if deadline is not None else None
        if residual is not None:
            if fas and [f.strip().upper() for f in fas] != ["NF"]:
                raise ConfigError("--residual compares against NF only; drop --fas")
            if sweep:
                raise ConfigError("--residual chooses its own threshold grid; drop --sweep")
            if tables:
                raise ConfigError("--tables is for --hyp (the threshold grids); drop it")
        else:
            fas_cases = None
            if fas:
                fas_cases = tuple(
                    item
                    for f in fas
                    for item in (
                        ["all"] if f.strip().lower() == "all" else parse_fault_list(f, "--fas")
                    )
                )
            parsed = [parse_sweep(s) for s in sweep or ()]
            names = [n for n, _ in parsed]
            if len(set(names)) < len(names):
                dup = next(n for n in names if names.count(n) > 1)
                raise ConfigError(f"--sweep {dup}: given twice; expected each threshold once")
            options = RocOptions(
                faults=tuple(faults) if faults else None,
                fas=fas_cases,
                runs=runs,
                window=win,
                deadline=dl,
                sweeps=dict(parsed),
                level=level,
                acceptance=Acceptance(pd_min, pfa_max, "bounds" if on_bounds else "estimate"),
                sample_method=sample_interval,
                run_method=run_interval,
            )
        # the bank counts runs, the sweep stage counts fault cases
        with ProgressBar(disable=as_json) as bar:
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
                if hyp is not None:
                    study = session.roc(hyp, options)
                else:
                    roc = session.residual_roc(
                        residual, faults or [], runs=runs, window=win, deadline=dl, level=level
                    )
        if hyp is not None:
            _outputs(study, rate, as_json, csv_path, plot, tables)
        else:
            _residual_outputs(roc, rate, as_json, csv_path, plot)

    del roc_cmd


def _print_wrote(con: Any, csv_path: Path | None, plot: Path | None) -> None:
    for path, what in ((csv_path, "csv"), (plot, "plot")):
        if path is not None:
            con.print(f"wrote {what} {path}")


def _outputs(
    study, rate: str, as_json: bool, csv_path: Path | None, plot: Path | None, tables: bool
) -> None:
    from ehafdi.reports.roc import (
        SUMMARY_WIDTH,
        build_tables,
        plot_roc,
        rich_tables,
        study_json,
        summary_lines,
        summary_renderables,
    )

    if csv_path is not None:
        from ehafdi.reports.roc import write_csv

        write_csv(study, csv_path, "--csv")
    if plot is not None:
        plot_roc(study, plot, rate, "--plot")
    if as_json:
        echo_json(study_json(study))
        return
    from rich.markup import escape

    con = stdout_console(width=SUMMARY_WIDTH)
    width = min(con.width, 200)
    for r in summary_renderables(study, width):  # the answer first
        con.print(r)
    if tables:  # the full grids, split into column blocks that fit the console
        grids = build_tables(study, rate)
        if len(study.fas) > 1:  # each FAS case side by side with the maximum (Table 6)
            for case in study.fas:
                grids += build_tables(study, rate, case.label)
        for t in rich_tables(grids, width):
            con.print(t)
        for line in summary_lines(study):
            con.print(escape(line), overflow="fold")
    _print_wrote(con, csv_path, plot)


def _residual_outputs(
    roc, rate: str, as_json: bool, csv_path: Path | None, plot: Path | None
) -> None:
    from ehafdi.reports.roc import plot_residual_roc, residual_roc_json, write_residual_csv

    if csv_path is not None:
        write_residual_csv(roc, csv_path, "--csv")
    if plot is not None:
        plot_residual_roc(roc, plot, rate, "--plot")
    if as_json:
        echo_json(residual_roc_json(roc))
        return
    from rich.table import Table

    con = stdout_console(width=200)  # piped: wide enough for a 13-column table
    w = roc.windows
    tab = Table(
        title=(
            f"ROC of {roc.residual} > {roc.threshold} vs NF: {roc.runs} runs per case; per-sample "
            f"window [{w['sample'][0]:g} s, {w['sample'][1]:g} s), per-run window "
            f"[{w['run'][0]:g} s, {w['run'][1]:g} s)"
        ),
        title_justify="left",
    )
    for h in (
        "target",
        "AUC (per sample)",
        "P_D at P_FA < 0.1 (per sample)",
        "P_D at P_FA < 0.1 (per run)",
    ):
        tab.add_column(h, justify="right")
    import numpy as np

    for lab, c in roc.curves.items():
        row = [lab, f"{roc.auc[lab]:.3f}"]
        for r in ("sample", "run"):
            fa = roc.pfa[r].estimate
            ok = np.flatnonzero(fa < 0.1)
            if ok.size:
                i = ok[np.argmax(fa[ok])]  # the largest P_FA below 0.1 (lowest threshold)
                row.append(
                    f"{c[r].estimate[i]:.3f} (P_FA {fa[i]:.3f}, {roc.threshold} = {roc.thresholds[i]:.4g})"
                )
            else:
                row.append("—")
        tab.add_row(*row)
    con.print(tab)
    cfg = roc.estimator.get("config", {})
    con.print(f"tunings (estimator defaults): {roc.estimator.get('estimator')} {cfg}")
    _print_wrote(con, csv_path, plot)
