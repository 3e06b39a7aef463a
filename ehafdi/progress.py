"""The one progress protocol: ``progress(stage, done, total)``.

Every long piece of work in ehafdi (the residual bank building chunks, a study's stages) reports
through a callable of this shape; the CLI's progress bar is one, a notebook may pass a ``print``
wrapper, and :data:`silent` is the default that does nothing.

``stage`` names what is counted (``"residuals"``: case-runs the bank computes; ``"sweep"``:
fault cases swept; ``"done"``: the study has finished), ``done`` of ``total`` units are finished.
A stage is announced once with ``done = 0`` before its work starts; ``done`` never goes back
within one stage.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

__all__ = ["STAGE_UNITS", "Progress", "silent"]


@runtime_checkable
class Progress(Protocol):
    """``progress(stage, done, total)``: ``done`` of ``total`` units of ``stage`` are finished."""

    def __call__(self, stage: str, done: int, total: int, /) -> None: ...


STAGE_UNITS: dict[str, str] = {"residuals": "runs", "sweep": "cases", "done": "steps"}
"""What one unit of each stage the studies report is (for a progress bar's rate column)."""


def silent(stage: str, done: int, total: int, /) -> None:
    """The progress callback that reports nothing (the default)."""
