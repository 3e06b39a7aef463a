"""The §5 threshold choice against a brute-force search of the grid."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from ehafdi.analysis.intervals import binomial_interval
from ehafdi.errors import ConfigError
from ehafdi.system import choose_point, split_budget


def test_split_is_equal():
    assert split_budget(0.05, ["A", "B", "C", "D"]) == {k: 0.0125 for k in "ABCD"}
    with pytest.raises(ConfigError, match="budget"):
        split_budget(1.5, ["A"])


def _brute(pd_counts, fa_counts, n, share):
    pfa = binomial_interval(fa_counts, n)
    pds = [binomial_interval(c, n) for c in pd_counts]
    best, key = None, None
    for idx in itertools.product(*(range(s) for s in fa_counts.shape)):
        if pfa.hi[idx] > share:
            continue
        flat = int(np.ravel_multi_index(idx, fa_counts.shape))
        k = (*(-p.estimate[idx] for p in pds), pfa.estimate[idx], flat)
        if key is None or k < key:
            best, key = idx, k
    return best


@pytest.mark.parametrize("seed", range(6))
def test_choice_equals_brute_force(seed):
    rng = np.random.default_rng(seed)
    n = 60
    shape = (5, 4)
    fa = rng.integers(0, 6, shape)
    # P_D ties at the smallest magnitude are common: draw few distinct values
    pd_small = rng.integers(0, 3, shape)
    pd_big = rng.integers(30, 61, shape)
    values = (np.arange(5.0), np.arange(4.0) / 10)
    pfa = binomial_interval(fa, n)
    pd = {"F1=+0.03": binomial_interval(pd_small, n), "F1=+0.05": binomial_interval(pd_big, n)}
    share = 0.1
    ch = choose_point(("Ta", "Tb"), values, pd, pfa, share)
    expect = _brute([pd_small, pd_big], fa, n, share)
    assert ch.index == expect
    if expect is not None:
        assert ch.thresholds == {"Ta": values[0][expect[0]], "Tb": values[1][expect[1]]}
        assert ch.pfa_hi <= share
        assert ch.admissible == int(np.sum(pfa.hi <= share))


def test_no_admissible_point():
    pfa = binomial_interval(np.full((3,), 30), 60)
    pd = {"F1": binomial_interval(np.full((3,), 60), 60)}
    ch = choose_point(("T",), (np.arange(3.0),), pd, pfa, 0.01)
    assert ch.index is None and "no grid point" in ch.reason()


def test_tie_break_prefers_the_smaller_extra_array():
    n = 50
    fa = np.zeros((4,), int)  # every point admissible, P_FA 0
    pd = {"F1": binomial_interval(np.full((4,), n), n)}  # every point P_D 1
    extra = np.array([0.3, 0.1, 0.2, 0.1])
    ch = choose_point(("T",), (np.arange(4.0),), pd, binomial_interval(fa, n), 0.1, tie=[extra])
    assert ch.index == (1,)  # the smallest extra value, first in grid order among equals
    assert choose_point(("T",), (np.arange(4.0),), pd, binomial_interval(fa, n), 0.1).index == (0,)
