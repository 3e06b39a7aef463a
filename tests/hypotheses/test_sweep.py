"""One-pass sweeps: identical to evaluating once per grid point (the naive interpreter and the
batch evaluator), one-pass where the expression is monotone, direct (and said so) elsewhere."""

from __future__ import annotations

import itertools
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests/ for naive.py
import hyp_strategies as hs
import naive

from ehafdi.errors import HypothesisError
from ehafdi.hypotheses import compile_hypothesis
from ehafdi.hypotheses import sweep as sweep_mod

DH1 = "consec(Rx3 > Tx3, 2) & abs(mean(Rp1, 30)) < Tp1 & abs(B1) < 200"


def _compile_or_skip(text: str):
    try:
        return compile_hypothesis(text, hs.RESIDUALS)
    except HypothesisError as err:
        assume("involves no residual" not in err.message)
        raise


def _check_against_naive(h, sig, grid, fixed, win):
    sw = h.sweep(sig, grid, fixed=fixed, window=win)
    n = next(iter(sig.values())).shape[-1]
    k0, k1, _ = win.indices(n)
    k1 = max(k0, k1)
    assert sw.window == (k0, k1)
    for r in range(sw.alarms.shape[0]):
        ref = naive.hyp_naive_sweep(h.tree, {k: v[r] for k, v in sig.items()}, grid, fixed, k0, k1)
        for idx, (alarms, defined, first) in ref.items():
            got = (sw.alarms[(r, *idx)], sw.defined[(r, *idx)], sw.first[(r, *idx)])
            assert got == (alarms, defined, first), (h.expression, r, idx, sw.direct)
    return sw


_grid_values = st.lists(st.sampled_from(hs.TIE_VALUES), min_size=1, max_size=4)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    text=hs.expressions(),
    sig=hs.signals(),
    ga=_grid_values,
    gb=_grid_values,
    start=st.integers(0, 20),
    stop=st.one_of(st.none(), st.integers(0, 20)),
)
def test_sweep_equals_naive_one_pass_family(text, sig, ga, gb, start, stop):
    h = _compile_or_skip(text)
    assume(h.thresholds)
    grid = {t: hs.grid_values({"Ta": ga, "Tb": gb}[t]) for t in h.thresholds}
    _check_against_naive(h, sig, grid, {}, slice(start, stop))


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    text=hs.expressions_anywhere(),
    sig=hs.signals(),
    ga=_grid_values,
    tb=st.sampled_from(hs.TIE_VALUES),
    start=st.integers(0, 20),
)
def test_sweep_equals_naive_with_fallback_and_fixed(text, sig, ga, tb, start):
    h = _compile_or_skip(text)
    assume(h.thresholds)
    swept, *rest = h.thresholds
    grid = {swept: hs.grid_values(ga)}
    fixed = {t: tb for t in rest}
    _check_against_naive(h, sig, grid, fixed, slice(start, None))


def test_sweep_equals_evaluate_per_grid_point_on_noise():
    rng = np.random.default_rng(3)
    sig = {
        "Rx3": rng.normal(0.02, 0.05, (5, 400)),
        "Rp1": rng.normal(0.0, 2.0, (5, 400)),
        "B1": rng.normal(0.0, 150.0, (5, 400)),
    }
    h = compile_hypothesis(DH1)
    grid = {"Tx3": np.arange(0.0, 0.16, 0.01), "Tp1": np.arange(0.2, 2.0, 0.2)}
    # a window inside DH1's 30-sample warm-up, and one past it (the sweep then reads only the
    # samples from the window's start minus the warm-up on); one thread and several
    for k0, threads in ((10, 1), (100, 1), (100, 3)):
        sw = h.sweep(sig, grid, window=slice(k0, 380), threads=threads)
        assert sw.direct == () and sw.alarms.shape == (5, 16, 9) and sw.window == (k0, 380)
        for i, j in itertools.product(range(16), range(9)):
            holds, defined = h.evaluate3(sig, {"Tx3": grid["Tx3"][i], "Tp1": grid["Tp1"][j]})
            assert np.array_equal(sw.alarms[:, i, j], holds[:, k0:380].sum(1))
            assert np.array_equal(sw.defined[:, i, j], defined[:, k0:380].sum(1))
            first = np.where(holds[:, k0:380].any(1), holds[:, k0:380].argmax(1) + k0, -1)
            assert np.array_equal(sw.first[:, i, j], first)
        assert sw.alarms.max() > 0 and (sw.first == -1).any()


@pytest.mark.parametrize(
    ("text", "grid", "direct", "reason"),
    [
        (DH1, ("Tx3", "Tp1"), (), None),
        ("consec(abs(Rx3) > Tx3, 2) & consec(Rp1 > Tp1, 2)", ("Tx3", "Tp1"), (), None),
        ("count(Rx3 > T, 10) >= 3 & ~(Rp1 > Tp1)", ("Tx3", "Tp1"), (), None),
        ("Rx3 > Tx3 & Rp1 < Tx3", ("Tx3",), ("Tx3",), "both polarities"),
        ("Rx3 > Tx3 & ~(Rx3 > Tx3 + 1)", ("Tx3",), ("Tx3",), "inside arithmetic"),
        ("Rx3 > Tx3 | Rp1 > Tp1", ("Tx3", "Tp1"), ("Tp1",), "shares one conjunct with Tx3"),
        ("consec(Rx3 > Tx3 & Rp1 > Tp1, 2)", ("Tp1", "Tx3"), ("Tx3",), "shares one conjunct"),
        ("mean(Rx3 - Tx3, 3) > 0", ("Tx3",), ("Tx3",), "inside arithmetic"),
        ("count(Rx3 > Tx3, 3) >= Rp1", ("Tx3",), ("Tx3",), "compared with a signal"),
    ],
)
def test_plan(text, grid, direct, reason):
    h = compile_hypothesis(text)
    rng = np.random.default_rng(0)
    sig = {r: rng.normal(size=(2, 30)) for r in h.residuals}
    fixed = {t: 0.1 for t in h.thresholds if t not in grid}
    sw = h.sweep(sig, {t: [-0.5, 0.0, 0.5] for t in grid}, fixed=fixed)
    assert sw.direct == direct
    if reason:
        assert reason in sw.reasons[direct[0]]
    assert h.sweep_plan(grid) == {t: sw.reasons.get(t) for t in grid}


def test_chunk_boundaries_do_not_change_results(monkeypatch):
    rng = np.random.default_rng(5)
    sig = {k: rng.normal(size=(7, 90)) for k in ("Rx3", "Rp1", "B1")}
    h = compile_hypothesis("consec(Rx3 > Tx3, 2) & abs(mean(Rp1, 5)) < Tp1 & abs(B1) < 2")
    grid = {"Tx3": np.linspace(-1, 1, 9), "Tp1": np.linspace(0, 1, 5)}
    whole = h.sweep(sig, grid)
    monkeypatch.setattr(sweep_mod, "_CHUNK_SAMPLES", 200)  # 2 runs per chunk
    monkeypatch.setattr(sweep_mod, "_PREFIX_CELLS", 100)
    chunked = h.sweep(sig, grid, threads=1)
    threaded = h.sweep(sig, grid, threads=3)  # 4 blocks of runs on 3 threads
    for name in ("alarms", "defined", "first"):
        assert np.array_equal(getattr(whole, name), getattr(chunked, name))
        assert np.array_equal(getattr(whole, name), getattr(threaded, name))


def test_shapes_single_run_and_leading_axes():
    rng = np.random.default_rng(9)
    h = compile_hypothesis("Rx3 > T & Rp1 < Tp1")
    one = h.sweep(
        {"Rx3": rng.normal(size=50), "Rp1": rng.normal(size=50)}, {"Tx3": [0, 1], "Tp1": [0, 1, 2]}
    )
    assert one.alarms.shape == (2, 3) and one.axes == ("Tx3", "Tp1")
    many = h.sweep(
        {"Rx3": rng.normal(size=(2, 4, 50)), "Rp1": rng.normal(size=(2, 4, 50))},
        {"Tp1": [0, 1, 2], "Tx3": [0, 1]},
    )
    assert many.alarms.shape == (2, 4, 3, 2) and many.axes == ("Tp1", "Tx3")


@pytest.mark.parametrize(
    ("grid", "fixed", "message"),
    [
        ({"Tx3": [0.2, 0.1]}, {"Tp1": 1}, "strictly ascending"),
        ({"Tx3": [0.1, np.nan]}, {"Tp1": 1}, "strictly ascending"),
        ({"Tx3": []}, {"Tp1": 1}, "non-empty"),
        ({"Tq": [0.1]}, {"Tp1": 1}, "cannot sweep Tq"),
        ({"Tx3": [0.1]}, {}, "neither swept nor fixed"),
        ({"Tx3": [0.1]}, {"Tp1": 1, "Tx3": 2}, "both swept and fixed"),
        ({}, {}, "at least one"),
    ],
)
def test_bad_grids(grid, fixed, message):
    h = compile_hypothesis(DH1)
    sig = {k: np.zeros((2, 40)) for k in ("Rx3", "Rp1", "B1")}
    with pytest.raises(HypothesisError, match=message):
        h.sweep(sig, grid, fixed=fixed)


def test_grid_cuts_kernel_equals_searchsorted():
    # the linear-count cut kernel must equal numpy.searchsorted on an ascending grid, ties on both
    # sides, -0.0 against 0.0, ±inf; NaN takes the caller's cut
    from ehafdi.hypotheses import _kernels

    grid = np.array([-1.0, -0.0, 0.0, 0.0, 0.25, 0.5, 0.5, 1.0])
    rng = np.random.default_rng(5)
    s = np.concatenate([grid, [0.0, -0.0, np.inf, -np.inf, np.nan, 2.0], rng.normal(0.0, 0.7, 300)])
    for right in (False, True):
        out = np.empty(s.size, dtype=np.int32)
        _kernels.grid_cuts(grid, s, right, 99, out)
        ref = np.searchsorted(grid, s, side="right" if right else "left")
        ref[np.isnan(s)] = 99
        assert out.tolist() == ref.tolist()
        # the 2-D walking kernel (strictly ascending grids, as sweeps have) from column 3 on
        strict = np.unique(grid)
        rows = np.concatenate([s, np.cumsum(rng.normal(0.0, 0.1, 314))]).reshape(2, -1)[:, ::1]
        out2 = np.full(rows.shape, -7, dtype=np.int32)
        _kernels.grid_cuts_rows(strict, rows[:, :], 3, right, 99, out2)
        ref2 = np.searchsorted(strict, rows, side="right" if right else "left")
        ref2[np.isnan(rows)] = 99
        assert (out2[:, :3] == -7).all() and out2[:, 3:].tolist() == ref2[:, 3:].tolist()
