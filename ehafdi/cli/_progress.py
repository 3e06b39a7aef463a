"""The one progress bar of the CLI: a transient rich bar on stderr, driven by a study's callback.

rich is imported when a bar is made, not when this module is, so ``ehafdi --help`` stays fast.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

__all__ = ["ProgressBar"]


class ProgressBar:
    """Steps done of total, percentage, steps per second and time left, on stderr.

    Use it as a context manager and pass it as the study's ``progress`` callback; it accepts both
    callback shapes the studies use: ``progress(done, total)`` (the bank: runs) and
    ``progress(what, done, total)`` (a staged study: ``what`` names the stage). When the count
    goes back (a new stage starts from 0), the bar restarts so rate and time left are the stage's.

    Parameters
    ----------
    disable
        No bar at all (e.g. for ``--json``); there is none either when stderr is not a terminal,
        not even the blank line rich leaves behind.
    label
        Text in front of the bar for ``progress(done, total)`` calls.
    unit
        What a step is, shown as ``<rate> <unit>/s``.
    units
        Per-stage units for ``progress(what, done, total)`` calls, overriding ``unit``.
    """

    def __init__(
        self,
        disable: bool,
        *,
        label: str = "simulating",
        unit: str = "runs",
        units: Mapping[str, str] | None = None,
    ) -> None:
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            ProgressColumn,
            TaskProgressColumn,
            TextColumn,
            TimeRemainingColumn,
        )

        class _Rate(ProgressColumn):
            def render(self, task: Any) -> str:  # steps per second so far in this stage
                speed = task.finished_speed or task.speed
                unit = task.fields.get("unit", "runs")
                return f"{speed:.2f} {unit}/s" if speed else f"– {unit}/s"

        console = Console(stderr=True)
        self.bar = Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TaskProgressColumn(),
            _Rate(),
            TimeRemainingColumn(),
            console=console,
            transient=True,
            disable=disable or not console.is_terminal,
        )
        self.label, self.unit, self.units = label, unit, dict(units or {})
        self.task: Any = None
        self._done = 0

    def __enter__(self) -> ProgressBar:
        self.bar.__enter__()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.bar.__exit__(*exc)

    def __call__(self, *args: Any) -> None:
        """``progress(done, total)`` or ``progress(what, done, total)``."""
        if len(args) == 2:
            (done, total), what = args, self.label
        elif len(args) == 3:
            what, done, total = args
        else:
            raise TypeError(f"progress takes (done, total) or (what, done, total), got {args!r}")
        unit = self.units.get(what, self.unit)
        if self.task is None:
            self.task = self.bar.add_task(what, total=total, completed=done, unit=unit)
        elif done < self._done:  # a new stage: its own rate and time left
            self.bar.reset(self.task, total=total, completed=done, description=what, unit=unit)
        else:
            self.bar.update(self.task, completed=done, total=total, description=what, unit=unit)
        self._done = done
