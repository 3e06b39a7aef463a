"""The sequential detectors (issue 13): cusum, ewma, glr, std, once, rise, latch.

Checked against the plain loops of ``tests/naive.py`` (bit for bit, warm-up included), against the
textbook figures of notes/fdi-system-evaluation.md §6 (Page's CUSUM average run lengths, the EWMA of
a constant, glr(x, 1) = x²/2), and the sweep plan's one-pass / direct split.
"""

from __future__ import annotations

import math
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
from ehafdi.hypotheses import ast, compile_hypothesis
from ehafdi.hypotheses.batch import Batch
from ehafdi.hypotheses.compile import Hypothesis
from ehafdi.hypotheses.stream import Stream

# --- numeric values, bit for bit ------------------------------------------------------------


def _bits(v: float) -> int | str:
    """The double's bits; every NaN alike (its sign and payload decide no comparison, and the
    division rules of issue 4 do not fix them)."""
    return "nan" if v != v else int(np.float64(v).view(np.int64))


def _numeric_values(h, node, sig, thresholds):
    """(batch, stream) values of a numeric node of ``h`` on one run: lists with None = undefined."""
    n = len(next(iter(sig.values())))
    windows = h.resolve_windows(None)
    batch = Batch({k: np.asarray(v)[None, :] for k, v in sig.items()}, thresholds, windows, n)
    with np.errstate(all="ignore"):
        data, und = batch.value(node)
    data = np.broadcast_to(data, (1, n))[0]
    und_full = np.zeros(n, dtype=bool)
    if und is not None:
        und_full[: und.shape[-1]] = np.broadcast_to(und, (1, und.shape[-1]))[0]
    got_batch = [None if und_full[k] else float(data[k]) for k in range(n)]
    sub = Hypothesis(h.text, node)  # a stream of the numeric node itself
    s = Stream(sub, thresholds, windows)
    got_stream = [s.value({r: sig[r][k] for r in sub.residuals}) for k in range(n)]
    return got_batch, got_stream


_number = st.one_of(
    hs._level(2, True)[0],
    st.tuples(hs._level(1, True)[0], st.sampled_from(("0", "0.5", "-0.25"))).map(
        lambda t: f"cusum({t[0]}, {t[1]})"
    ),
    st.tuples(hs._level(1, True)[0], st.sampled_from(("1", "0.5", "0.25"))).map(
        lambda t: f"ewma({t[0]}, {t[1]})"
    ),
    st.tuples(st.sampled_from(("glr", "std")), hs._level(1, True)[0], st.integers(1, 5)).map(
        lambda t: f"{t[0]}({t[1]}, {t[2]})"
    ),
)


@settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    text=_number,
    sig=hs.signals(runs=1, max_samples=24),
    ta=st.sampled_from(hs.TIE_VALUES),
    tb=st.sampled_from(hs.TIE_VALUES),
)
def test_statistics_equal_naive_bit_for_bit(text, sig, ta, tb):
    # the statistic itself (not only decisions on it): batch, stream and the naive loops give
    # the same doubles at every defined sample, and the same undefined samples (the warm-up)
    try:
        h = compile_hypothesis(f"{text} > 0", hs.RESIDUALS)
    except HypothesisError as err:
        assume("involves no residual" not in err.message)
        raise
    node = h.tree.left
    thresholds = {t: {"Ta": ta, "Tb": tb}[t] for t in h.thresholds}
    run = {k: v[0] for k, v in sig.items()}
    ref = naive.hyp_naive_values(node, run, thresholds)
    got_batch, got_stream = _numeric_values(h, node, run, thresholds)
    for k, (r, b, s) in enumerate(zip(ref, got_batch, got_stream, strict=True)):
        if r is None:
            assert b is None and s is None, (text, k)
        else:
            assert _bits(b) == _bits(r) == _bits(s), (text, k, r, b, s)


def test_long_noise_stream_equals_batch_bit_for_bit():
    rng = np.random.default_rng(17)
    n = 4000
    sig = {"Rx1": rng.normal(0.0, 0.05, n), "Rx3": rng.normal(0.01, 0.05, n)}
    text = (
        "latch(cusum(Rx1 / 0.05, 0.25) > Tc) | (ewma(Rx3, 0.05) > Te & glr(Rx3 / 0.05, 40) > Tg)"
        " | once(rise(std(Rx1, 50) > Ts), 20)"
    )
    h = compile_hypothesis(text)
    th = {"Tc": 12.0, "Te": 0.02, "Tg": 6.0, "Ts": 0.062}
    holds, defined = h.evaluate3(sig, th)
    s = h.stream(th)
    stream = [s.value({k: v[i] for k, v in sig.items()}) for i in range(n)]
    assert [v is True for v in stream] == holds.tolist()
    assert [v is not None for v in stream] == defined.tolist()
    assert 0 < holds.sum() < n  # the data exercise both outcomes


# --- closed forms (notes/fdi-system-evaluation.md §6) ------------------------------------------


def _run_lengths(h, runs: int, n: int, mean: float, seed: int, block: int = 1000):
    """Samples up to and including the first alarm of ``h`` on iid N(mean, 1) data in ``Ra``
    (censored at n: such runs count n, and their number is returned too)."""
    rng = np.random.default_rng(seed)
    out, censored = [], 0
    for r0 in range(0, runs, block):
        x = rng.standard_normal((min(block, runs - r0), n)) + mean
        holds = h.evaluate({"Ra": x}, {}, threads=1)
        any_ = holds.any(axis=1)
        censored += int((~any_).sum())
        out.append(np.where(any_, holds.argmax(axis=1) + 1, n))
    return np.concatenate(out), censored


def _within(rl: np.ndarray, target: float, z: float) -> tuple[bool, str]:
    m, se = rl.mean(), rl.std(ddof=1) / math.sqrt(rl.size)
    return abs(m - target) <= z * se, f"ARL {m:.1f} ± {se:.1f} (target {target})"


# z = 4: a 4-standard-error Monte Carlo interval (two-sided p ≈ 6e-5), fixed before measuring;
# the mean's standard error is the run lengths' sample SD over sqrt(runs)
Z = 4.0
ONE_SIDED = "cusum(Ra, 0.5) > 5"
TWO_SIDED = "cusum(Ra, 0.5) > 5 | cusum(-Ra, 0.5) > 5"


def test_cusum_arl1_on_a_one_sigma_shift():
    # Montgomery's tabular CUSUM, k = 0.5, h = 5: ARL1 = 10.4 for a 1σ shift (10⁴ runs)
    rl, censored = _run_lengths(compile_hypothesis(ONE_SIDED), 10_000, 200, 1.0, seed=1)
    ok, msg = _within(rl, 10.4, Z)
    assert censored == 0 and ok, msg


@pytest.mark.parametrize(("text", "target"), [(ONE_SIDED, 930.0), (TWO_SIDED, 465.0)])
def test_cusum_arl0_quick(text, target):
    # 2000 runs (the slow test below has 10⁴): the interval is wider, the test the same
    rl, censored = _run_lengths(compile_hypothesis(text), 2000, 9000, 0.0, seed=2)
    ok, msg = _within(rl, target, Z)
    assert censored <= 3 and ok, msg  # P(RL > 9000) ≈ e^(-9000/930) ≈ 6e-5 per run


@pytest.mark.slow
@pytest.mark.parametrize(("text", "target"), [(ONE_SIDED, 930.0), (TWO_SIDED, 465.0)])
def test_cusum_arl0_ten_thousand_runs(text, target):
    rl, censored = _run_lengths(compile_hypothesis(text), 10_000, 12_000, 0.0, seed=3)
    ok, msg = _within(rl, target, Z)
    assert censored <= 2 and ok, msg  # P(RL > 12000) ≈ 2.5e-6 per run


def test_cusum_arl0_matches_siegmund_ordering():
    # Siegmund's approximation (e^(-2Δb) + 2Δb - 1) / (2Δ²), Δ = -0.5, b = 5 + 1.166, is 938:
    # the tabulated 930 and it agree within 1 %, the tolerance of the approximation
    d, b = -0.5, 5 + 1.166
    siegmund = (math.exp(-2 * d * b) + 2 * d * b - 1) / (2 * d * d)
    assert abs(siegmund - 938) < 1 and abs(siegmund - 930) / 930 < 0.01


@pytest.mark.parametrize("lam", [1.0, 0.5, 0.1, 0.02])
def test_ewma_of_a_constant_converges_as_closed_form(lam):
    # z after k samples of the constant 1 is 1 - (1 - lam)^k; through the public API: with the
    # threshold halfway between the closed form at k and k + 1, the first alarm is sample k
    # (0-based, i.e. the (k+1)-th sample), for every k whose gap exceeds rounding (1e-12)
    f = [1.0 - (1.0 - lam) ** k for k in range(0, 201)]
    ks = [k for k in range(0, 150) if f[k + 1] - f[k] > 1e-12]
    assert ks
    h = compile_hypothesis(f"ewma(Ra, {lam!r}) > Tz")
    grid = np.array([(f[k] + f[k + 1]) / 2 for k in ks])
    sw = h.sweep({"Ra": np.ones((1, 200))}, {"Tz": grid})
    assert sw.direct == ()
    assert sw.first[0].tolist() == ks
    # the values themselves, to 1e-13 relative (rounding of k products and sums)
    batch = Batch({"Ra": np.ones((1, 200))}, {}, {}, 200)
    data, und = batch.value(h.tree.left)
    assert und is None
    np.testing.assert_allclose(data[0], f[1:201], rtol=1e-13, atol=0)


def test_glr_with_window_one_is_half_the_square():
    rng = np.random.default_rng(4)
    x = rng.normal(0.0, 2.0, (3, 500))
    h = compile_hypothesis("glr(Ra, 1) > Tg")
    data, und = Batch({"Ra": x}, {"Tg": 0.0}, h.resolve_windows(None), 500).value(h.tree.left)
    assert und is None and np.array_equal(data, x * x / 2.0)
    sq = compile_hypothesis("Ra * Ra / 2 > Tg")
    for t in (0.1, 1.0, 3.0):
        assert np.array_equal(h.evaluate({"Ra": x}, {"Tg": t}), sq.evaluate({"Ra": x}, {"Tg": t}))


def test_glr_detects_a_shift_about_when_the_note_says():
    # delay ≈ h / (δ²/2) for threshold h: δ = 1, h = 8 → about 16 samples after the onset
    rng = np.random.default_rng(6)
    x = rng.standard_normal((400, 600))
    x[:, 300:] += 1.0
    sw = compile_hypothesis("glr(Ra, 100) > Tg").sweep(
        {"Ra": x}, {"Tg": [8.0]}, window=slice(300, None)
    )
    delays = sw.first[:, 0] - 300
    assert (delays >= 0).all() and 8 < np.median(delays) < 32


# --- the sweep plan -----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "swept", "direct", "reason"),
    [
        ("cusum(Ra / 0.05, 0.25) > Th", ("Th",), (), None),
        ("cusum(Ra, 0.5) > Th | cusum(-Ra, 0.5) > Th", ("Th",), (), None),
        ("ewma(Ra, 0.2) > Te & std(Rb, 5) < Ts", ("Te", "Ts"), (), None),
        ("once(glr(Ra, 4) > Tg, 5)", ("Tg",), (), None),
        ("latch(cusum(Ra, 0.5) > Th)", ("Th",), (), None),
        ("cusum(Ra, Tn) > 5", ("Tn",), ("Tn",), "inside arithmetic or a numeric function"),
        ("ewma(Ra, Tl) > 0.5", ("Tl",), ("Tl",), "inside arithmetic or a numeric function"),
        ("rise(Ra > Ta)", ("Ta",), ("Ta",), "not monotone"),
        ("latch(mean(Ra, 3) > Ta)", ("Ta",), ("Ta",), "warm-up"),
    ],
)
def test_plan_of_the_new_functions(text, swept, direct, reason):
    h = compile_hypothesis(text)
    rng = np.random.default_rng(8)
    sig = {r: rng.normal(size=(3, 60)) for r in h.residuals}
    grid = {t: {"Tl": [0.1, 0.5, 1.0]}.get(t, [-0.5, 0.0, 0.5, 2.0]) for t in swept}
    sw = h.sweep(sig, grid, window=slice(7, None))
    assert sw.direct == direct
    if reason:
        assert reason in sw.reasons[direct[0]]
    for idx in np.ndindex(*(len(v) for v in grid.values())):
        point = {t: grid[t][i] for t, i in zip(swept, idx, strict=True)}
        holds, defined = h.evaluate3(sig, point)
        assert np.array_equal(sw.alarms[(slice(None), *idx)], holds[:, 7:].sum(1))
        assert np.array_equal(sw.defined[(slice(None), *idx)], defined[:, 7:].sum(1))


def test_a_recursion_is_swept_from_the_first_sample():
    # a window that starts late must not restart the cusum there (it depends on every sample)
    x = np.zeros((1, 100))
    x[0, :10] = 3.0  # g = 25 after sample 9, then decays by 0.5 a sample
    h = compile_hypothesis("cusum(Ra, 0.5) > Th")
    sw = h.sweep({"Ra": x}, {"Th": [5.0]}, window=slice(40, None))
    # g > 5 up to sample 48 (25 - 0.5 * 39 = 5.5), so samples 40..48 alarm
    assert h.lookback() is None and sw.alarms[0, 0] == 9 and sw.first[0, 0] == 40


def test_parameter_thresholds_are_range_checked():
    h = compile_hypothesis("ewma(Ra, Tl) > 0.5")
    sig = {"Ra": np.ones((1, 10))}
    for bad in (0.0, 1.5, -1.0):
        with pytest.raises(HypothesisError, match="0 < lam <= 1"):
            h.evaluate(sig, {"Tl": bad})
    with pytest.raises(HypothesisError, match="0 < lam <= 1"):
        h.sweep(sig, {"Tl": [0.5, 1.5]})
    with pytest.raises(HypothesisError, match="0 < lam <= 1"):
        h.stream({"Tl": 0.0})
    assert h.evaluate(sig, {"Tl": 1.0}).all()


# --- let ---------------------------------------------------------------------------------


def test_let_inline_and_shared_body():
    h = compile_hypothesis(
        "cusum(z, 0.25) > Th | cusum(-z, 0.25) > Th", ["Rx3"], lets={"z": "Rx3 / 0.05"}
    )
    lets = [n for n in ast.walk(h.tree) if isinstance(n, ast.Let)]
    assert len(lets) == 2 and lets[0].body is lets[1].body  # one body, evaluated once
    assert h.residuals == ("Rx3",) and [x.name for x in h.lets] == ["z"]
    plain = compile_hypothesis("cusum(Rx3 / 0.05, 0.25) > Th | cusum(-(Rx3 / 0.05), 0.25) > Th")
    rng = np.random.default_rng(2)
    sig = {"Rx3": rng.normal(0.0, 0.05, (4, 800))}
    assert np.array_equal(h.evaluate(sig, {"Th": 4.0}), plain.evaluate(sig, {"Th": 4.0}))
    s = h.stream({"Th": 4.0})
    assert [s.push({"Rx3": v}) for v in sig["Rx3"][1]] == h.evaluate(sig, {"Th": 4.0})[1].tolist()


def test_let_bare_t_sees_through_the_let():
    h = compile_hypothesis("cusum(z, 0.25) > T", ["Rx1"], lets={"z": "Rx1 / 0.05"})
    assert h.thresholds == ("Tx1",)


@pytest.mark.parametrize(
    ("text", "lets", "message"),
    [
        ("cusum(z, 0.5) > 1", {"z": "z + Rx3"}, "let z refers to itself (z -> z"),
        ("a > 1", {"a": "b + 1", "b": "a * Rx3"}, "refers to itself (a -> b -> a"),
        ("Rx3 > 1", {"Rx3": "Rx1 * 2"}, "shadows the residual Rx3"),
        ("z > 1", {"Tz": "Rx1"}, "a threshold"),
        ("z > 1", {"mean": "Rx1"}, "shadows the function mean"),
        ("cusum(b, 0.5) > 1", {"b": "Rx3 > 0"}, "must be a number, got b (a decision"),
    ],
)
def test_let_errors(text, lets, message):
    with pytest.raises(HypothesisError, match=message.replace("(", r"\(")):
        compile_hypothesis(text, ["Rx1", "Rx3"], lets=lets)


# --- windows against the run length ---------------------------------------------------------


def test_windows_longer_than_the_run_are_rejected_or_cost_nothing():
    h = compile_hypothesis("glr(Ra, 1000000000) > 1 | mean(Ra, 99999s) > 0")
    with pytest.raises(HypothesisError, match=r"longer than the run \(12000 samples\)"):
        h.check_windows(12_000, rate=1000.0)
    # evaluated anyway, a window past the run is undefined everywhere, with bounded memory
    holds, defined = h.evaluate3({"Ra": np.ones((2, 50))}, {}, rate=1000.0)
    assert not holds.any() and not defined.any()
    small = compile_hypothesis("glr(Ra, 30) > 1")
    assert small.check_windows(12_000)[id(small.windows[0])] == 30


# --- the docs ------------------------------------------------------------------------------

DOC = Path(__file__).resolve().parents[2] / "docs" / "hypotheses.md"


def _fmt(v) -> str:
    if v is None:
        return "u"
    if isinstance(v, bool):
        return "true" if v else "false"
    return f"{v:g}"


def test_docs_worked_examples():
    # every row of the worked-examples table is what the evaluators give (stream, batch, naive)
    text = DOC.read_text(encoding="utf-8")
    block = text.split("<!-- worked-examples -->")[1].split("<!-- /worked-examples -->")[0]
    rows = [r for r in block.strip().splitlines()[2:]]
    assert len(rows) == 9
    x = [1.0, 0.0, 2.0, -1.0, 3.0]
    for row in rows:
        cells = [c.strip() for c in row.strip().strip("|").split("|")]
        expr, want = cells[0].strip("`"), cells[1:]
        h = compile_hypothesis(expr if "(Rx1 >" in expr or "> 0.7" in expr else f"{expr} > 0")
        node = h.tree if h.tree.__class__.__name__ == "Call" else h.tree.left
        ref = naive.hyp_naive_values(node, {"Rx1": x}, {})
        got_batch, got_stream = _numeric_values(h, node, {"Rx1": np.array(x)}, {})
        if isinstance(ref[-1], bool):  # a decision: the batch gives data False where undefined
            got_batch = [None if r is None else b for r, b in zip(ref, got_batch, strict=True)]
            got_batch = [v if v is None else bool(v) for v in got_batch]
        assert [_fmt(v) for v in ref] == want, (expr, ref)
        assert got_stream == ref and [_fmt(v) for v in got_batch] == want, expr


@pytest.mark.parametrize("rows", [1, 4, 7, 9])
def test_cusum_kernel_row_groups_equal_naive(rows):
    # the scalar-nu kernel advances four rows at a time past the warm-up: every row, in a group
    # or in the remainder, with or without an undefined prefix, gives the naive loop's bits
    rng = np.random.default_rng(rows)
    x = rng.normal(0.2, 1.0, (rows, 64))
    x[:, 5] = np.nan  # a NaN propagates through max(0, .) in every implementation
    for text in ("cusum(Ra, 0.25) > 0", "cusum(mean(Ra, 3) - Rb, -0.5) > 0"):
        h = compile_hypothesis(text)
        node = h.tree.left
        sig = {"Ra": x, "Rb": x[::-1].copy()}
        windows = h.resolve_windows(None)
        data, und = Batch(sig, {}, windows, 64).value(node)
        if und is not None:
            und = np.broadcast_to(und, (rows, und.shape[-1]))
        for r in range(rows):
            ref = naive.hyp_naive_values(node, {k: v[r] for k, v in sig.items()}, {})
            for k, v in enumerate(ref):
                if v is None:
                    assert und is not None and und[r, k]
                else:
                    assert _bits(data[r, k]) == _bits(v), (text, r, k)
