"""Plain progress lines when stderr is not a terminal: stage, done/total, rate, ETA, every 5 s."""

from __future__ import annotations

import io

from ehafdi.cli._progress import ProgressBar


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def _bar(every: float = 5.0) -> tuple[ProgressBar, io.StringIO, Clock]:
    out, clock = io.StringIO(), Clock()
    bar = ProgressBar(False, every=every, stream=out)
    bar._plain = True  # as when stderr is a pipe or a file (pytest's capture is neither a tty)
    bar._clock = clock
    return bar, out, clock


def test_lines_every_few_seconds_with_rate_and_eta():
    bar, out, clock = _bar()
    with bar:
        bar("residuals", 0, 48)
        for done in range(1, 49):
            clock.t += 0.5  # 2 runs per second
            bar("residuals", done, 48)
        bar("done", 1, 1)
    lines = out.getvalue().splitlines()
    # 24 s in all: a line at 5, 10, 15, 20 s and the closing one
    assert len(lines) == 5, lines
    assert lines[0] == "simulating: 10/48 runs (21 %), 2.00 runs/s, ETA 19 s"
    assert lines[-1] == "simulating: 48/48 runs (100 %), 2.00 runs/s, done in 24 s"


def test_a_quick_stage_prints_nothing_and_a_stage_cut_short_is_closed():
    bar, out, clock = _bar()
    with bar:
        bar("residuals", 0, 4)
        clock.t += 1.0
        bar("residuals", 4, 4)  # 1 s: no line
        for i in range(3):  # the sweep counts cases started; it never reports 3/3
            bar("sweep", i, 3)
            clock.t += 4.0
        bar("done", 1, 1)
    lines = out.getvalue().splitlines()
    assert lines == ["sweep: 2/3 cases (67 %), 0.25 cases/s, ETA 4 s", "sweep: done in 12 s"]


def test_disabled_prints_nothing():
    out = io.StringIO()
    bar = ProgressBar(True, stream=out)
    with bar:
        bar("residuals", 1, 2)
    assert out.getvalue() == "" and not bar._plain
