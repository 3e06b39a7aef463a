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
        No bar at all (e.g. for ``--json``). When stderr is not a terminal (a log, a pipe) there
        is no bar but plain lines instead, one every ``every`` seconds and one when a stage
        ends: ``simulating: 16/48 runs (33 %), 1.20 runs/s, ETA 27 s``.
    every
        Seconds between plain lines (default 5).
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
        every: float = 5.0,
        stream: Any = None,
    ) -> None:
        import sys
        import time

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
        self._stream = stream if stream is not None else sys.stderr
        self._plain = not disable and not console.is_terminal
        self._every = every
        self._clock = time.monotonic
        self._stage_start = 0.0
        self._stage_done0 = 0
        self._last_line = 0.0
        self._closed = True
        self._printed = False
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
            if self._plain:
                self._finish()
            return
        what = self.labels.get(stage, stage)
        unit = self.units.get(stage, "steps")
        if self._plain:
            self._line(what, unit, done, total)
            self._done, self._what = done, what
            return
        if self.task is None:
            self.task = self.bar.add_task(what, total=total, completed=done, unit=unit)
        elif done < self._done or what != self._what:  # a new stage: its own rate and time left
            self.bar.reset(self.task, total=total, completed=done, description=what, unit=unit)
        else:
            self.bar.update(self.task, completed=done, total=total, description=what, unit=unit)
        self._done, self._what = done, what

    def _line(self, what: str, unit: str, done: int, total: int) -> None:
        """A plain progress line every ``every`` seconds of a stage, and its closing line; a
        stage shorter than ``every`` prints nothing (a quick command stays quiet)."""
        now = self._clock()
        if self._what != what or done < self._done or self._stage_start == 0.0:  # a new stage
            self._finish()
            self._stage_start, self._stage_done0, self._last_line = now, done, now
            self._closed = False
            self._printed = False
        finished = total > 0 and done >= total
        if finished:
            if self._printed and not self._closed:
                self._write(what, unit, done, total, now, finished=True)
            self._closed = True
            return
        if now - self._last_line >= self._every:
            self._write(what, unit, done, total, now, finished=False)

    def _write(
        self, what: str, unit: str, done: int, total: int, now: float, *, finished: bool
    ) -> None:
        self._last_line, self._printed = now, True
        elapsed = now - self._stage_start
        rate = (done - self._stage_done0) / elapsed if elapsed > 0 else 0.0
        pct = f" ({100.0 * done / total:.0f} %)" if total > 0 else ""
        parts = [f"{what}: {done}/{total} {unit}{pct}"]
        if rate > 0:
            parts.append(f"{rate:.2f} {unit}/s")
            if not finished:
                parts.append(f"ETA {_duration((total - done) / rate)}")
        elif not finished:
            parts.append(f"{_duration(elapsed)} so far")
        if finished:
            parts.append(f"done in {_duration(elapsed)}")
        self._stream.write(", ".join(parts) + "\n")
        self._stream.flush()

    def _finish(self) -> None:
        """The closing line of a stage that printed lines but stopped short of its total (a
        stage counting the items it starts, like the sweep)."""
        if self._printed and not self._closed:
            elapsed = self._clock() - self._stage_start
            self._stream.write(f"{self._what}: done in {_duration(elapsed)}\n")
            self._stream.flush()
        self._closed = True


def _duration(seconds: float) -> str:
    """``75`` → ``"1 min 15 s"``; ``4.2`` → ``"4 s"``."""
    s = round(seconds)
    if s < 60:
        return f"{s} s"
    m, s = divmod(s, 60)
    if m < 60:
        return f"{m} min {s:02d} s"
    h, m = divmod(m, 60)
    return f"{h} h {m:02d} min"
