"""``ehafdi logic``: isolation logic from the D-matrix (like Table 3) and ``.hyp`` skeletons."""

from __future__ import annotations

from pathlib import Path

import typer

from ehafdi.cli._common import echo_json, make_session, stdout_console
from ehafdi.cli.dmatrix import StudyOptions, run_study

__all__ = ["register"]


def register(app: typer.Typer) -> None:
    """Add the ``logic`` command to ``app``."""

    @app.command("logic")
    def logic_cmd(
        as_json: bool = typer.Option(False, "--json", help="Print the logic as JSON."),
        write_hyp: Path | None = typer.Option(
            None, "--write-hyp", metavar="DIR", help="Write one .hyp skeleton per group to DIR."
        ),
        paper: bool = typer.Option(
            False, "--paper", help="Derive the logic from the paper's Table 2 instead."
        ),
        scenario: Path | None = StudyOptions.scenario,
        runs: int | None = StudyOptions.runs,
        fault: list[str] | None = StudyOptions.fault,
        residuals: str | None = StudyOptions.residuals,
        jobs: int | None = StudyOptions.jobs,
        scheduler: str | None = StudyOptions.scheduler,
        cache_dir: Path | None = StudyOptions.cache_dir,
        plugins: list[Path] | None = StudyOptions.plugins,
        max_memory: str | None = StudyOptions.max_memory,
    ) -> None:
        """Shortest isolating conjunction per fault group, with exonerations (¬), like Table 3."""
        from ehafdi.errors import ConfigError
        from ehafdi.reports.dmatrix import logic_table, write_hyp_skeletons

        if write_hyp is not None and write_hyp.exists() and not write_hyp.is_dir():
            raise ConfigError(f"--write-hyp {write_hyp}: exists and is not a folder")
        if paper:
            if write_hyp is not None:
                raise ConfigError(
                    "--write-hyp needs the simulated D-matrix (thresholds come from the NF "
                    "spread); drop --paper"
                )
            result = make_session().logic(paper=True)
            header = None
        else:
            result = run_study(
                scenario, runs, fault, residuals, jobs, scheduler, cache_dir, plugins, as_json,
                logic=True, max_memory=max_memory,
            )  # fmt: skip
            study = result.dmatrix
            dm = study.dmatrix
            header = (
                f"Skeleton written by `ehafdi logic --write-hyp` from the simulated D-matrix\n"
                f"({dm.n_runs} runs per case, seed {study.scenario.monte_carlo.seed}, steady window "
                f"{dm.window[0]:g}-{dm.window[1]:g} s). Edit the expression and sweeps freely."
            )
        logic = result.logic
        doc = result.to_json()
        if write_hyp is not None:
            from ehafdi.scenario import FAULTS

            paths = write_hyp_skeletons(
                logic,
                study.nf_spread,
                write_hyp,
                fas=[(c.fault, c.magnitude) for c in study.cases],
                magnitudes={f: FAULTS[f].magnitudes for f in FAULTS},
                header=header or "",
                what="--write-hyp",
            )
            doc["hyp_files"] = [str(p) for p in paths]
        if as_json:
            echo_json(doc, indent=1)
            return
        con = stdout_console(width=100)
        con.print(logic_table(logic))
        groups = logic.non_isolable
        if groups:
            con.print(
                "non-isolable (identical rows, one rule per group): "
                + "; ".join(" ≡ ".join(g) for g in groups)
            )
        for p in doc.get("hyp_files", []):
            con.print(f"wrote {p}")

    del logic_cmd
