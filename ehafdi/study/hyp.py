"""``ehafdi hyp check`` / ``ehafdi hyp explain``: check .hyp files, explain how one is compiled.

Both work on the residual names the session's registry produces (or names given), not on data.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ehafdi.errors import HypothesisError
from ehafdi.paper import RESIDUALS

if TYPE_CHECKING:
    from ehafdi.session import Session

__all__ = ["check_files", "explain_file", "known_residuals"]


def known_residuals(session: Session, residuals: Sequence[str] | None = None) -> tuple[str, ...]:
    """``residuals`` if given, else every residual a registered estimator produces (else the
    paper's ten, when nothing is registered)."""
    if residuals is not None:
        return tuple(residuals)
    names = tuple(session.registry.residual_names())
    return names or RESIDUALS


def _summary(f: Any, h: Any) -> dict[str, Any]:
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


def _error_dict(err: HypothesisError) -> dict[str, Any]:
    out: dict[str, Any] = {"message": err.message}
    if err.span is not None:
        out.update(line=err.span.line, column=err.span.column)
    out["text"] = err.render()
    return out


def check_files(files: Sequence[str | Path], known: Sequence[str]) -> list[dict[str, Any]]:
    """Parse and check each file against the residual names ``known``.

    Returns one dict per file: ``{"file", "valid": True, name, targets, ...}`` or
    ``{"file", "valid": False, "error": {"message", "line", "column", "text"}}`` (errors are
    collected, one per bad file).
    """
    from ehafdi.hypotheses import load_hyp

    results = []
    for path in files:
        try:
            f = load_hyp(path)
            h = f.compile(known)
        except HypothesisError as err:
            results.append({"file": str(path), "valid": False, "error": _error_dict(err)})
        else:
            results.append({"file": str(path), "valid": True, **_summary(f, h)})
    return results


def explain_file(file: str | Path, known: Sequence[str], rate: float | None) -> dict[str, Any]:
    """How a .hyp file compiles: its summary, AST, windows, warm-up and sweep plan.

    ``rate`` [Hz] converts duration windows to samples (``warmup_samples`` is ``None`` without
    it when a window is a duration). ``sweep_how`` maps each swept threshold to ``None`` (one
    pass) or why it is evaluated directly.
    """
    from ehafdi.hypotheses import ast, load_hyp

    f = load_hyp(file)
    h = f.compile(known)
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
    return {
        "file": str(file),
        **_summary(f, h),
        "ast": ast.dump(h.tree),
        "windows": windows,
        "warmup_samples": warmup,
        "one_pass": [t for t, why in plan.items() if why is None],
        "direct": {t: why for t, why in plan.items() if why is not None},
    }
