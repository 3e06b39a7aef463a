"""Text of ``ehafdi hyp check`` / ``ehafdi hyp explain`` from the dicts :mod:`ehafdi.study.hyp`
returns."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

__all__ = ["check_line", "explain_lines"]


def check_line(result: Mapping[str, Any]) -> str:
    """One line for a valid file: name, targets, residuals and sweeps."""
    sweeps = ", ".join(f"{t} ({len(v)} values)" for t, v in result["sweeps"].items())
    return (
        f"{result['file']}: ok: {result['name']} targets {', '.join(result['targets'])}; "
        f"residuals {', '.join(result['residuals'])}; sweeps {sweeps or 'none'}"
    )


def explain_lines(info: Mapping[str, Any]) -> list[str]:
    """The ``hyp explain`` text: expression, residuals, thresholds, sweeps, windows, AST."""
    lines = [
        f"{info['name']} targets {', '.join(info['targets'])}  ({info['file']})",
        f"  expression  {info['expression']}",
    ]
    if info["note"]:
        lines.append(f"  note        {info['note']}")
    lines += [
        f"  residuals   {', '.join(info['residuals'])}",
        f"  thresholds  {', '.join(info['thresholds']) or 'none'}",
    ]
    direct = info["direct"]
    for t, values in info["sweeps"].items():
        how = f"direct: {direct[t]}" if t in direct else "one pass"
        lines.append(f"  sweep {t}: {len(values)} values {values[0]:g} .. {values[-1]:g} ({how})")
    for w in info["windows"]:
        n = f"{w['samples']} samples" if w["samples"] is not None else f"{w['seconds']:g} s"
        lines.append(f"  window {w['text']} at {w['line']}:{w['column']}: {n}")
    warmup = info["warmup_samples"]
    lines.append(
        "  warm-up     "
        + ("needs --rate (duration windows)" if warmup is None else f"{warmup} samples")
    )
    if info["magnitudes"]:
        mags = "; ".join(
            f"{k} = {', '.join(f'{m:g}' for m in v)}" for k, v in info["magnitudes"].items()
        )
        lines.append(f"  magnitudes  {mags}")
    if info["fas"] is not None:
        lines.append(f"  fas         {', '.join(info['fas'])}")
    lines.append("  ast:")
    lines += ["    " + line for line in info["ast"].splitlines()]
    return lines
