"""EarlyFigures: figures drawn by a forked process while the study goes on."""

from __future__ import annotations

import multiprocessing

import pytest

from ehafdi.reports.paper_report import EarlyFigures

pytestmark = pytest.mark.skipif(
    "fork" not in multiprocessing.get_all_start_methods(), reason="EarlyFigures forks"
)


def _line():
    from matplotlib.figure import Figure

    fig = Figure(figsize=(2, 1.5), dpi=50)
    ax = fig.subplots()
    ax.plot([0, 1], [0, 1], label="y = x [-]")
    ax.legend()
    return fig


def _broken():
    raise RuntimeError("no figure")


def test_early_figures_are_moved_into_figures_and_the_private_folder_goes(tmp_path):
    early = EarlyFigures(tmp_path, workers=2)
    early.start([("a", _line, "A"), ("b", _line, "B")])
    assert early.proc is not None
    assert early.take() == {"a", "b"}
    names = sorted(p.name for p in (tmp_path / "figures").iterdir())
    assert names == ["a.png", "a.svg", "b.png", "b.svg"]
    assert all((tmp_path / "figures" / n).stat().st_size > 0 for n in names)
    assert [p.name for p in tmp_path.iterdir()] == ["figures"]


def test_a_failed_early_process_gives_nothing_and_leaves_nothing(tmp_path):
    early = EarlyFigures(tmp_path, workers=2)
    early.start([("a", _line, "A"), ("c", _broken, "C")])
    assert early.take() == set()  # the sink then draws both itself
    assert list(tmp_path.iterdir()) == []


def test_one_worker_draws_nothing_early(tmp_path):
    early = EarlyFigures(tmp_path, workers=1)
    early.start([("a", _line, "A")])
    assert early.proc is None and early.take() == set()
    early.discard()
    assert list(tmp_path.iterdir()) == []
