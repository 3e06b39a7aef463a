"""The compiled (batch) evaluator against the naive loop interpreter, and its semantics."""

from __future__ import annotations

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
from ehafdi.signals import SignalSet

RES = ("Rx1", "Rp1", "K1", "B1", "Rx2", "Rp2", "K2", "B2", "Rx3", "K3")
DH1 = "consec(Rx3 > Tx3, 2) & abs(mean(Rp1, 30)) < Tp1 & abs(B1) < 200"


def _compile_or_skip(text: str):
    try:
        return compile_hypothesis(text, hs.RESIDUALS)
    except HypothesisError as err:  # generated texts may lack a residual: not this test's subject
        assume("involves no residual" not in err.message)
        raise


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    text=hs.expressions(),
    sig=hs.signals(),
    ta=st.sampled_from(hs.TIE_VALUES),
    tb=st.sampled_from(hs.TIE_VALUES),
)
def test_batch_equals_naive(text, sig, ta, tb):
    h = _compile_or_skip(text)
    thresholds = {t: {"Ta": ta, "Tb": tb}[t] for t in h.thresholds}
    holds, defined = h.evaluate3(sig, thresholds)
    assert np.array_equal(h.evaluate(sig, thresholds), holds)
    for r in range(holds.shape[0]):
        ref = naive.hyp_naive_values(h.tree, {k: v[r] for k, v in sig.items()}, thresholds)
        assert holds[r].tolist() == [v is True for v in ref], (text, r)
        assert defined[r].tolist() == [v is not None for v in ref], (text, r)


def test_kleene_examples():
    # mean(Rx1, 3) is undefined at samples 0 and 1
    sig = {"Rx1": np.array([5.0, 5.0, 5.0, 5.0]), "Rx2": np.array([-1.0, 1.0, -1.0, 1.0])}
    u = "mean(Rx1, 3) > 0"
    cases = {
        f"{u} & Rx2 > 0": [False, None, False, True],  # false & u is false
        f"{u} | Rx2 > 0": [None, True, True, True],  # true | u is true
        f"~({u})": [None, None, False, False],  # ~u is u
        f"consec({u} | Rx2 > 0, 2)": [None, None, True, True],
        f"consec(Rx2 > 0 & {u}, 2)": [None, False, False, False],
    }
    for text, want in cases.items():
        h = compile_hypothesis(text, RES)
        holds, defined = h.evaluate3(sig, {})
        got = [bool(x) if d else None for x, d in zip(holds, defined, strict=True)]
        assert got == want, text
        assert h.evaluate(sig, {}).tolist() == [w is True for w in want]  # undefined → no alarm


def test_dh1_by_hand():
    n = 40
    rx3 = np.zeros(n)
    rx3[[31, 32, 35]] = 1.0  # a two-sample crossing at 31-32, a single one at 35
    rp1 = np.zeros(n)
    rp1[33] = 60.0  # mean over 30 samples is 2.0 at samples 33..62
    b1 = np.zeros(n)
    b1[32] = 500.0  # the B1 gate vetoes sample 32
    h = compile_hypothesis(DH1, RES)
    d = h.evaluate({"Rx3": rx3, "Rp1": rp1, "B1": b1}, {"Tx3": 0.5, "Tp1": 1.0})
    assert np.flatnonzero(d).tolist() == []  # 32 vetoed by B1; 33 is not a pair
    b1[32] = 0.0
    d = h.evaluate({"Rx3": rx3, "Rp1": rp1, "B1": b1}, {"Tx3": 0.5, "Tp1": 1.0})
    assert np.flatnonzero(d).tolist() == [32]  # trailing: the pair 31, 32 decides at 32
    d = h.evaluate({"Rx3": rx3, "Rp1": rp1, "B1": b1}, {"Tx3": 0.5, "Tp1": 3.0})
    assert np.flatnonzero(d).tolist() == [32]


def test_mean_is_summed_oldest_first():
    # 1e16 + 1 - 1e16 in order loses the 1; a cumulative-sum difference would differ here
    x = np.array([1e16, 1.0, -1e16, 0.0])
    h = compile_hypothesis("mean(Rx1, 3) > T", RES)
    s = ((0.0 + 1e16) + 1.0) + -1e16
    assert h.evaluate({"Rx1": x}, {"Tx1": s / 3 - 1e-300}).tolist() == [False, False, True, False]
    assert h.evaluate({"Rx1": x}, {"Tx1": s / 3}).tolist() == [False, False, False, False]


def test_durations_use_the_rate():
    h = compile_hypothesis("consec(Rx3 > 0, 3ms)", RES)
    x = np.ones(6)
    assert h.evaluate({"Rx3": x}, {}, rate=1000.0).tolist() == [False] * 2 + [True] * 4
    assert h.evaluate({"Rx3": x}, {}, rate=2000.0).tolist() == [False] * 5 + [True]
    with pytest.raises(HypothesisError, match=r"window 3ms is 1.5 samples at 500 Hz") as info:
        h.evaluate({"Rx3": x}, {}, rate=500.0)
    assert info.value.render().splitlines()[2] == "    " + " " * 16 + "^^^"
    with pytest.raises(HypothesisError, match="needs the residuals' sample rate"):
        h.evaluate({"Rx3": x}, {})
    assert h.warmup(1000.0) == 2


def test_signalset_input_gives_its_rate():
    values = np.zeros((2, 1, 50))
    values[1, 0, 10:] = 1.0
    s = SignalSet(("Rx3",), values, dt=1e-3)
    h = compile_hypothesis("mean(Rx3, 10ms) > 0.5", RES)
    d = h.evaluate(s, {})
    assert d.shape == (2, 50) and not d[0].any()
    assert np.flatnonzero(d[1])[0] == 15  # 6 of the last 10 samples are 1


def test_leading_axes_broadcast():
    rng = np.random.default_rng(7)
    h = compile_hypothesis(DH1, RES)
    sig = {k: rng.normal(size=(2, 3, 60)) for k in ("Rx3", "Rp1")}
    sig["B1"] = rng.normal(size=(60,)) * 100  # shared by every run
    d = h.evaluate(sig, {"Tx3": 0.1, "Tp1": 0.5})
    assert d.shape == (2, 3, 60)
    one = h.evaluate(
        {"Rx3": sig["Rx3"][1, 2], "Rp1": sig["Rp1"][1, 2], "B1": sig["B1"]},
        {"Tx3": 0.1, "Tp1": 0.5},
    )
    assert np.array_equal(d[1, 2], one)


@pytest.mark.parametrize(
    ("signals", "thresholds", "message"),
    [
        (
            {"Rx3": np.zeros(5), "Rp1": np.zeros(5)},
            {"Tx3": 0, "Tp1": 1},
            "missing residual signal 'B1'",
        ),
        (
            {"Rx3": np.zeros(5), "Rp1": np.zeros(5), "B1": np.zeros(4)},
            {"Tx3": 0, "Tp1": 1},
            "has 4 samples",
        ),
        (
            {"Rx3": np.zeros(5), "Rp1": np.zeros(5), "B1": np.zeros(5)},
            {"Tx3": 0},
            "missing threshold value(s) Tp1",
        ),
        (
            {"Rx3": np.zeros(5), "Rp1": np.zeros(5), "B1": np.zeros(5)},
            {"Tx3": 0, "Tp1": 1, "Tq": 2},
            "unknown threshold(s) Tq",
        ),
        (
            {"Rx3": np.zeros(5), "Rp1": np.zeros(5), "B1": np.zeros(5)},
            {"Tx3": "a", "Tp1": 1},
            "must be a number",
        ),
        (
            {"Rx3": np.zeros((2, 5)), "Rp1": np.zeros((3, 5)), "B1": np.zeros(5)},
            {"Tx3": 0, "Tp1": 1},
            "does not broadcast",
        ),
    ],
)
def test_bad_inputs_are_hypothesis_errors(signals, thresholds, message):
    h = compile_hypothesis(DH1, RES)
    with pytest.raises(HypothesisError) as info:
        h.evaluate(signals, thresholds)
    assert message in str(info.value)


def test_non_finite_values_follow_ieee():
    # nan compares false, so ~(x > 0) holds at a nan; inf is an ordinary (huge) value
    h = compile_hypothesis("~(Rx1 > 0) & mean(Rx2, 2) > -1", RES)
    sig = {
        "Rx1": np.array([np.nan, 1.0, np.nan, -1.0]),
        "Rx2": np.array([0.0, np.inf, -np.inf, 0.0]),
    }
    ref = naive.hyp_naive_values(h.tree, sig, {})
    assert ref == [None, False, False, False]  # inf + -inf is nan: not > -1, but defined
    assert h.evaluate(sig, {}).tolist() == [v is True for v in ref]
    s = h.stream({})
    assert [s.value({k: v[i] for k, v in sig.items()}) for i in range(4)] == ref


def test_ieee_division_matches_naive():
    h = compile_hypothesis("Rx1 / Rx2 > 1 | Rx1 / Rx2 < -1 | Rx1 / Rx2 >= 0", RES)
    sig = {"Rx1": np.array([1.0, -1.0, 0.0, 2.0]), "Rx2": np.array([0.0, 0.0, 0.0, -0.0])}
    ref = naive.hyp_naive_values(h.tree, sig, {})
    assert h.evaluate(sig, {}).tolist() == [v is True for v in ref] == [True, True, False, True]


def test_layering_and_lazy_imports():
    # hypotheses/ works on any mapping name → array: it never imports the estimators or the bank,
    # and importing it pulls in neither numba nor lark (so `ehafdi --help` stays fast)
    import subprocess

    # (the top-level ``ehafdi/__init__.py`` re-exports the bank and the estimators, so importing
    # any ehafdi module loads them: the layering is checked on the sources below instead)
    code = (
        "import sys, ehafdi.hypotheses, ehafdi.cli.hyp\n"
        "assert 'numba' not in sys.modules and 'lark' not in sys.modules\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
    pkg = Path(__file__).resolve().parents[2] / "ehafdi" / "hypotheses"
    for path in pkg.glob("*.py"):
        src = path.read_text()
        assert "ehafdi.estimators" not in src and "ehafdi.bank" not in src, path


@pytest.mark.parametrize("n", [1, 2, 5, 16, 17, 40])
def test_consec_and_count_both_kernel_paths(n):
    # short windows (n <= 16) and long ones take different kernel paths; both equal the naive loop
    rng = np.random.default_rng(n)
    x = (rng.random((3, 120)) < 0.93).astype(float)
    h = compile_hypothesis(f"consec(Rx1 > 0.5, {n}) | count(Rx2 > 0.5, {n}) >= {n // 2 + 1}", RES)
    sig = {"Rx1": x, "Rx2": x[::-1].copy()}
    holds, defined = h.evaluate3(sig, {})
    for r in range(3):
        ref = naive.hyp_naive_values(h.tree, {k: v[r] for k, v in sig.items()}, {})
        assert holds[r].tolist() == [v is True for v in ref]
        assert defined[r].tolist() == [v is not None for v in ref]
    assert holds.any()


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 7, 8, 9, 30, 33, 600])
def test_window_mean_kernel_sums_oldest_first_for_every_unroll_remainder(n):
    # the kernel adds four window offsets per pass plus a remainder: each output must equal the
    # plain loop ((0 + x[k-n+1]) + ...) / n bit for bit; values spanning 1e16 make order visible
    from ehafdi.hypotheses import _kernels

    rng = np.random.default_rng(n)
    x = rng.normal(0.0, 1.0, (2, 1300)) * np.where(rng.random((2, 1300)) < 0.1, 1e16, 1.0)
    x[0, 10:20] = -0.0
    out = np.empty_like(x)
    _kernels.window_mean(x, n, out)
    for r in range(2):
        ref = [0.0] * min(n - 1, x.shape[1])
        for k in range(n - 1, x.shape[1]):
            s = 0.0
            for v in x[r, k - n + 1 : k + 1]:
                s += float(v)
            ref.append(s / n)
        assert out[r].view(np.int64).tolist() == np.array(ref).view(np.int64).tolist()


def test_thread_count_does_not_change_a_bit(monkeypatch):
    # blocks of runs go to threads; each block writes only its rows, so every count gives the same
    import ehafdi.hypotheses.compile as compile_mod

    monkeypatch.setattr(compile_mod, "_EVAL_CHUNK", 4 * 5000)  # 4 runs a block: 10 blocks
    rng = np.random.default_rng(7)
    sig = {
        "Rx3": rng.normal(0.05, 0.05, (37, 5000)),
        "Rp1": rng.normal(0.0, 2.0, (37, 5000)),
        "B1": rng.normal(0.0, 150.0, (37, 5000)),
    }
    h = compile_hypothesis(DH1, RES)
    th = {"Tx3": 0.06, "Tp1": 1.8}
    h1, d1 = h.evaluate3(sig, th, threads=1)
    assert h1.any() and not h1.all()
    for t in (2, 3, 64, None):
        ht, dt = h.evaluate3(sig, th, threads=t)
        assert np.array_equal(ht, h1) and np.array_equal(dt, d1)
        assert np.array_equal(h.evaluate(sig, th, threads=t), h1)
    ref = naive.hyp_naive_values(h.tree, {k: v[36] for k, v in sig.items()}, th)
    assert h1[36].tolist() == [v is True for v in ref]


@pytest.mark.parametrize("threads", [0, -1, 1.5, True, "2"])
def test_bad_thread_counts_are_hypothesis_errors(threads):
    h = compile_hypothesis("Rx1 > 0", RES)
    with pytest.raises(HypothesisError, match="threads must be a whole number >= 1"):
        h.evaluate({"Rx1": np.zeros(3)}, {}, threads=threads)


@pytest.mark.parametrize("op", [">", ">=", "<", "<="])
@pytest.mark.parametrize(
    "form", ["abs(Rx1) {op} T", "T {op} abs(Rx1)", "Rx1 {op} 0.5", "0.5 {op} Rx1"]
)
def test_fused_scalar_comparison_equals_naive(op, form):
    # [abs](signal) OP scalar runs in one kernel pass; ties, -0.0, nan and inf must compare as IEEE
    x = np.array([0.5, -0.5, 0.0, -0.0, np.nan, np.inf, -np.inf, 0.4999999999999999, -0.6, 1.0])
    h = compile_hypothesis(form.format(op=op), RES)
    th = {t: 0.5 for t in h.thresholds}
    ref = naive.hyp_naive_values(h.tree, {"Rx1": x}, th)
    assert h.evaluate({"Rx1": np.stack([x, x[::-1]])}, th)[0].tolist() == [v is True for v in ref]
    ref_rev = naive.hyp_naive_values(h.tree, {"Rx1": x[::-1].copy()}, th)
    assert h.evaluate({"Rx1": np.stack([x, x[::-1]])}, th)[1].tolist() == [
        v is True for v in ref_rev
    ]


@pytest.mark.parametrize(
    ("text", "sparse"),
    [
        ("consec(Rx1 > 1.5, 2) & abs(mean(Rp1, 30)) < 1.8 & abs(B1) < 1", True),
        ("Rx1 < 1.5 | mean(Rp1, 7) > 0.3", True),
        ("(Rx1 > 1.8 | Rx2 > 2.0) & mean(Rp1 - Rx1, 5) > 0", True),
        ("(Rx1 > 1.2 | Rx2 > 1.6) & mean(Rp1 - Rx1, 5) > 0", False),  # 16 %: the full kernel
        ("~(Rx1 > -1.5) | (mean(Rp1, 4) > 0 & mean(Rp1, 30) < 0.5)", False),
        ("Rx1 > -1.5 | (mean(Rp1, 4) > 0 & mean(Rp1, 30) < 0.5)", True),
        ("mean(Rx1, 3) > 1.5 & mean(Rp1, 30) > 0", True),
        ("Rx1 > 1.5 & mean(Rp1, 30) > 0 | Rx2 > 1.5 & mean(Rp1, 30) < 0", True),
        ("Rx1 > -9 & mean(Rp1, 30) > 0", False),
        ("Rx1 > 1.5 & (mean(Rp1, 30) > 0 & mean(Rx2, 3) < 0.5)", True),  # nested, warm-ups
        ("mean(Rx1, 40) > 0.3 | (mean(Rp1, 5) > 0 & consec(Rx2 > 0, 3))", False),
        ("~(Rx2 > 1.5 & mean(Rp1, 45) > 0) & mean(Rx1, 2) < 9", True),
    ],
)
def test_lazy_and_or_equal_naive(text, sparse, monkeypatch):
    # the batch evaluator computes a mean right of &/| only where the left operand leaves the
    # result open (sparse: a per-sample sum in the same order); decisions and definedness must
    # equal the naive interpreter's, including at NaNs and in the warm-up
    from ehafdi.hypotheses import _kernels

    calls = []
    kernel = _kernels.window_mean_where
    monkeypatch.setattr(_kernels, "window_mean_where", lambda *a: calls.append(1) or kernel(*a))
    rng = np.random.default_rng(len(text))
    sig = {k: rng.normal(0.0, 1.0, (3, 400)) for k in ("Rx1", "Rx2", "Rp1", "B1")}
    sig["Rp1"][1, 50:53] = np.nan
    sig["Rp1"][2, 100] = -0.0
    h = compile_hypothesis(text, RES)
    holds, defined = h.evaluate3(sig, {})
    assert np.array_equal(h.evaluate(sig, {}), holds)
    for r in range(3):
        ref = naive.hyp_naive_values(h.tree, {k: v[r] for k, v in sig.items()}, {})
        assert holds[r].tolist() == [v is True for v in ref], r
        assert defined[r].tolist() == [v is not None for v in ref], r
    assert bool(calls) == sparse  # which kernel ran (under 1/8 of the samples needed: sparse)


def test_sparse_mean_kernel_equals_the_full_one():
    from ehafdi.hypotheses import _kernels

    rng = np.random.default_rng(3)
    x = rng.normal(0.0, 1.0, (2, 900)) * np.where(rng.random((2, 900)) < 0.1, 1e16, 1.0)
    need = rng.random((2, 900)) < 0.3
    for n in (1, 2, 5, 30):
        full, part = np.empty_like(x), np.empty_like(x)
        _kernels.window_mean(x, n, full)
        _kernels.window_mean_where(x, n, need, part)
        assert np.array_equal(full[need].view(np.int64), part[need].view(np.int64))
