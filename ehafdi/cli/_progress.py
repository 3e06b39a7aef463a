"""The one progress bar of the CLI: a transient rich bar on stderr, driven by a study's callback.

rich is imported when a bar is made, not when this module is, so ``ehafdi --help`` stays fast.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

__all__ = ["ProgressBar"]


class ProgressBar:
    """Steps done of total, percentage, steps per second and time left, on stderr.

    Use it as a context manager and pass it as the Session's ``progress`` callback (the one
    protocol, :class:`ehafdi.progress.Progress`: ``progress(stage, done, total)``). When the
    count goes back (a new stage starts from 0), the bar restarts so rate and time left are the
    stage's. The ``"done"`` stage (a study has finished) draws nothing.

    Parameters
    ----------
    disable
        No bar at all (e.g. for ``--json``); there is none either when stderr is not a terminal,
        not even the blank line rich leaves behind.
    labels
        Text in front of the bar per stage (default: the stage's name; ``"residuals"`` reads
        ``simulating``).
    units
        What a step of each stage is, shown as ``<rate> <unit>/s`` (default ``runs`` for
        ``residuals``, ``cases`` for ``sweep``).
    """

    def __init__(
        self,
        disable: bool,
        *,
        labels: Mapping[str, str] | None = None,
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
        self.labels = {"residuals": "simulating", **dict(labels or {})}
        self.units = {"residuals": "runs", "sweep": "cases", **dict(units or {})}
        self.task: Any = None
        self._done = 0
        self._what = ""

    def __enter__(self) -> ProgressBar:
        self.bar.__enter__()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.bar.__exit__(*exc)

    def __call__(self, stage: str, done: int, total: int) -> None:
        """``progress(stage, done, total)``."""
        if stage == "done":
            return
        what = self.labels.get(stage, stage)
        unit = self.units.get(stage, "steps")
        if self.task is None:
            self.task = self.bar.add_task(what, total=total, completed=done, unit=unit)
        elif done < self._done or what != self._what:  # a new stage: its own rate and time left
            self.bar.reset(self.task, total=total, completed=done, description=what, unit=unit)
        else:
            self.bar.update(self.task, completed=done, total=total, description=what, unit=unit)
        self._done, self._what = done, what
