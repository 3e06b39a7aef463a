"""hypothesis-library strategies: random valid expressions (as text) and tie-prone data."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

RESIDUALS = ("Ra", "Rb", "Rc")
THRESHOLDS = ("Ta", "Tb")
# few distinct values, so ties between signals, thresholds and window statistics are common
TIE_VALUES = (-1.0, -0.5, 0.0, 0.25, 0.5, 1.0, 2.0)
NON_FINITE = (float("nan"), float("inf"), float("-inf"))

_window = st.integers(1, 4).map(str)
_leaf_num = st.one_of(
    st.sampled_from(RESIDUALS),
    st.sampled_from(("0", "0.5", "1", "2", "1e-1")),
)


_CMP = st.sampled_from((">", ">=", "<", "<="))
_NU = st.sampled_from(("0", "0.5", "-0.25", "1"))  # cusum's nu: any real
_LAM = st.sampled_from(("1", "0.5", "0.25"))  # ewma's lam: 0 < lam <= 1


def _level(depth: int, thresholds: bool):
    """(number, decision) strategies of nesting depth <= ``depth`` (a finite strategy graph)."""
    num_leaf = st.one_of(_leaf_num, st.sampled_from(THRESHOLDS)) if thresholds else _leaf_num
    rhs_leaf = st.one_of(st.sampled_from(THRESHOLDS), _leaf_num) if thresholds else _leaf_num
    plain_leaf = _leaf_num
    if depth == 0:
        dec = st.tuples(plain_leaf, _CMP, rhs_leaf).map(lambda t: f"{t[0]} {t[1]} {t[2]}")
        return num_leaf, dec
    num_in, dec_in = _level(depth - 1, thresholds)
    plain_in, _ = _level(depth - 1, False)
    rhs = st.one_of(st.sampled_from(THRESHOLDS), plain_in) if thresholds else plain_in
    num = st.one_of(
        num_leaf,
        num_in.map(lambda x: f"abs({x})"),
        st.tuples(st.sampled_from(("mean", "min", "max")), num_in, _window).map(
            lambda t: f"{t[0]}({t[1]}, {t[2]})"
        ),
        st.tuples(num_in, st.sampled_from("+-*/"), num_in).map(lambda t: f"({t[0]} {t[1]} {t[2]})"),
        num_in.map(lambda x: f"-{x}"),
        st.tuples(dec_in, _window).map(lambda t: f"count({t[0]}, {t[1]})"),
        # the sequential detectors (issue 13): recursions over every earlier sample, and windows
        st.tuples(num_in, st.one_of(_NU, st.sampled_from(THRESHOLDS)) if thresholds else _NU).map(
            lambda t: f"cusum({t[0]}, {t[1]})"
        ),
        st.tuples(num_in, _LAM).map(lambda t: f"ewma({t[0]}, {t[1]})"),
        st.tuples(st.sampled_from(("glr", "std")), num_in, _window).map(
            lambda t: f"{t[0]}({t[1]}, {t[2]})"
        ),
    )
    dec = st.one_of(
        st.tuples(plain_in, _CMP, rhs).map(lambda t: f"{t[0]} {t[1]} {t[2]}"),
        st.tuples(
            st.tuples(dec_in, _window).map(lambda t: f"count({t[0]}, {t[1]})"),
            _CMP,
            st.sampled_from(("0", "1", "2", "2.5")),
        ).map(lambda t: f"{t[0]} {t[1]} {t[2]}"),
        dec_in.map(lambda b: f"~({b})"),
        st.tuples(dec_in, st.sampled_from("&|"), dec_in).map(lambda t: f"({t[0]} {t[1]} {t[2]})"),
        st.tuples(dec_in, _window).map(lambda t: f"consec({t[0]}, {t[1]})"),
        st.tuples(dec_in, _window).map(lambda t: f"once({t[0]}, {t[1]})"),
        dec_in.map(lambda b: f"rise({b})"),
        dec_in.map(lambda b: f"latch({b})"),
    )
    return num, dec


_DEPTH = 3


def expressions(thresholds: bool = True):
    """Valid decision expressions over RESIDUALS; thresholds only as whole comparison operands."""
    return _level(_DEPTH, thresholds)[1]


def expressions_anywhere():
    """Decision expressions where thresholds may also sit inside arithmetic and functions."""
    num, dec = _level(_DEPTH, True)
    return st.one_of(st.tuples(num, _CMP, num).map(lambda t: f"{t[0]} {t[1]} {t[2]}"), dec)


@st.composite
def signals(draw, runs: int = 2, max_samples: int = 18, non_finite: bool = True):
    """name → (runs, n) float arrays of tie-prone values (sometimes arbitrary floats, nan, ±inf)."""
    n = draw(st.integers(1, max_samples))
    values = st.one_of(
        st.sampled_from(TIE_VALUES),
        st.floats(-3, 3, allow_nan=False, allow_infinity=False, width=64),
        st.sampled_from(NON_FINITE) if non_finite else st.nothing(),
    )
    out = {}
    for name in RESIDUALS:
        flat = draw(st.lists(values, min_size=runs * n, max_size=runs * n))
        out[name] = np.array(flat, dtype=np.float64).reshape(runs, n)
    return out


def grid_values(draw_values):
    """A strictly ascending grid from a list of tie-prone values."""
    return np.array(sorted(set(draw_values)), dtype=np.float64)
