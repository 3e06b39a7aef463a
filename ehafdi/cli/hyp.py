"""``ehafdi hyp check FILE...`` / ``ehafdi hyp explain FILE``: the hypothesis language's commands."""

from __future__ import annotations

from pathlib import Path

import typer

from ehafdi.cli._common import echo_json, split_names, stderr_console

__all__ = ["register"]


def _residual_names(residuals: str | None, plugin_dirs: list[Path]) -> tuple[str, ...]:
    """``--residuals`` if given, else every residual a registered estimator produces."""
    if residuals is not None:
        return tuple(split_names(residuals, "--residuals", "Rx1,Rp1"))
    from ehafdi.estimators.registry import load_registry
    from ehafdi.hypotheses import PAPER_RESIDUALS

    names = tuple(load_registry(plugin_dirs).residual_names())
    return names or PAPER_RESIDUALS


def _summary(f, h) -> dict:
    return {
        "name": f.name,
        "targets": list(f.targets),
        "expression": f.expression,
        "note": f.note,
        "residuals": list(h.residuals),
        "thresholds": list(h.thresholds),
        "sweeps": {t: list(v) for t, v in f.sweeps.items()},
        "magnitudes": {k: list(v) for k, v in f.magnitudes.items()},
        "fas": None if f.fas is None else [c.label for c in f.fas],
    }


def _error_dict(err) -> dict:
    out = {"message": err.message}
    if err.span is not None:
        out.update(line=err.span.line, column=err.span.column)
    out["text"] = err.render()
    return out


def register(app: typer.Typer) -> None:
    """Add the ``hyp`` command group to ``app``."""
    group = typer.Typer(
        help="Check detection-hypothesis (.hyp) files, or explain how one is compiled.",
        no_args_is_help=True,
    )
    residuals_opt = typer.Option(
        None,
        "--residuals",
        help="Comma-separated known residual names (default: those of the registered estimators).",
    )
    plugins_opt = typer.Option([], "--plugin-dir", help="Also load estimator plugins from DIR.")

    @group.command("check")
    def check(
        files: list[Path] = typer.Argument(..., help=".hyp files to check."),
        residuals: str | None = residuals_opt,
        plugin_dir: list[Path] = plugins_opt,
        as_json: bool = typer.Option(False, "--json", help="Print JSON."),
    ) -> None:
        """Parse and check each file: exit 0 when all are valid, else one error per bad file, exit 2."""
        from rich.markup import escape

        from ehafdi.errors import HypothesisError
        from ehafdi.hypotheses import load_hyp

        known = _residual_names(residuals, plugin_dir)
        results = []
        for path in files:
            try:
                f = load_hyp(path)
                h = f.compile(known)
            except HypothesisError as err:  # collected: one error per file, then exit 2
                results.append({"file": str(path), "valid": False, "error": _error_dict(err)})
            else:
                results.append({"file": str(path), "valid": True, **_summary(f, h)})
        bad = [r for r in results if not r["valid"]]
        if as_json:
            echo_json(results, indent=2)
        else:
            err_console = stderr_console()
            for r in results:
                if r["valid"]:
                    sweeps = ", ".join(f"{t} ({len(v)} values)" for t, v in r["sweeps"].items())
                    typer.echo(
                        f"{r['file']}: ok: {r['name']} targets {', '.join(r['targets'])}; "
                        f"residuals {', '.join(r['residuals'])}; sweeps {sweeps or 'none'}"
                    )
                else:
                    err_console.print(f"[red]error:[/red] {escape(r['error']['text'])}")
        if bad:
            # SystemExit, not typer.Exit: app.main() runs click with standalone_mode=False, which
            # turns typer.Exit into a return value that main() drops
            raise SystemExit(2)

    @group.command("explain")
    def explain(
        file: Path = typer.Argument(..., help="A .hyp file."),
        residuals: str | None = residuals_opt,
        plugin_dir: list[Path] = plugins_opt,
        rate: float | None = typer.Option(
            None, "--rate", help="Residual sample rate in Hz, to convert duration windows."
        ),
        as_json: bool = typer.Option(False, "--json", help="Print JSON."),
    ) -> None:
        """Show the AST, the residuals and thresholds needed, and which thresholds sweep in one pass."""
        from ehafdi.hypotheses import ast, load_hyp

        f = load_hyp(file)
        h = f.compile(_residual_names(residuals, plugin_dir))
        plan = h.sweep_plan(tuple(f.sweeps))
        windows = [
            {
                "text": w.text,
                "samples": w.samples,
                "seconds": w.seconds,
                "line": w.span.line,
                "column": w.span.column,
            }
            for w in h.windows
        ]
        needs_rate = any(w.samples is None for w in h.windows) and rate is None
        warmup = None if needs_rate else h.warmup(rate)
        info = {
            "file": str(file),
            **_summary(f, h),
            "ast": ast.dump(h.tree),
            "windows": windows,
            "warmup_samples": warmup,
            "one_pass": [t for t, why in plan.items() if why is None],
            "direct": {t: why for t, why in plan.items() if why is not None},
        }
        if as_json:
            echo_json(info, indent=2)
            return
        lines = [
            f"{info['name']} targets {', '.join(info['targets'])}  ({file})",
            f"  expression  {info['expression']}",
        ]
        if info["note"]:
            lines.append(f"  note        {info['note']}")
        lines += [
            f"  residuals   {', '.join(info['residuals'])}",
            f"  thresholds  {', '.join(info['thresholds']) or 'none'}",
        ]
        for t, values in f.sweeps.items():
            how = "one pass" if plan.get(t) is None else f"direct: {plan[t]}"
            lines.append(
                f"  sweep {t}: {len(values)} values {values[0]:g} .. {values[-1]:g} ({how})"
            )
        for w in windows:
            n = f"{w['samples']} samples" if w["samples"] is not None else f"{w['seconds']:g} s"
            lines.append(f"  window {w['text']} at {w['line']}:{w['column']}: {n}")
        lines.append(
            "  warm-up     "
            + ("needs --rate (duration windows)" if warmup is None else f"{warmup} samples")
        )
        if f.magnitudes:
            mags = "; ".join(
                f"{k} = {', '.join(f'{m:g}' for m in v)}" for k, v in f.magnitudes.items()
            )
            lines.append(f"  magnitudes  {mags}")
        if f.fas is not None:
            lines.append(f"  fas         {', '.join(c.label for c in f.fas)}")
        lines.append("  ast:")
        lines += ["    " + line for line in info["ast"].splitlines()]
        typer.echo("\n".join(lines))

    app.add_typer(group, name="hyp")
