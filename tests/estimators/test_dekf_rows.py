"""The scalar kernel's row-vector helpers: masked row access and the row-wise matrix product.

``_filter._matmul_rows`` must give the bytes of the plain triple loop ``_filter._mm`` (each
element summed from 0.0 in ascending ``q``) for any shape, including rows longer than one lane
vector and rows that end inside one; and numpy's product to rounding. ``ldm`` / ``stm`` must read
and write exactly ``cnt`` elements of a row: the elements after them (the next row, or memory past
the array) are neither read into the vector nor overwritten.
"""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit

from ehafdi.estimators.dekf import _filter
from ehafdi.estimators.dekf._simd import L, ldm, stm

SHAPES = [(1, 1, 1), (2, 2, 2), (6, 6, 6), (2, 6, 6), (6, 6, 2), (5, 5, 5), (7, 3, 8), (3, 9, 9),
          (11, 9, 13), (12, 12, 12), (4, 16, 17)]  # fmt: skip


@pytest.mark.parametrize(("n", "k", "m"), SHAPES)
def test_matmul_rows_is_the_triple_loop(n, k, m):
    rng = np.random.default_rng(n * 10_000 + k * 100 + m)
    A = rng.standard_normal((n, k)) * 10.0 ** rng.integers(-6, 7, (n, k))
    B = rng.standard_normal((k, m)) * 10.0 ** rng.integers(-6, 7, (k, m))
    ref = np.full((n, m), np.nan)
    out = np.full((n, m), np.nan)
    _filter._mm(A, B, ref)
    _filter._matmul_rows(A, B, out)
    assert out.tobytes() == ref.tobytes()
    # and numpy's product, to rounding: |error| ≤ k·eps·Σ|a||b| per element
    bound = k * np.finfo(float).eps * (np.abs(A) @ np.abs(B))
    assert np.all(np.abs(out - A @ B) <= bound)


def test_matmul_rows_into_a_wider_output_leaves_its_other_columns():
    # the kernel writes H·P (m, n) into the first n columns of an (m, n + p) array
    rng = np.random.default_rng(1)
    H, P = rng.standard_normal((2, 6)), rng.standard_normal((6, 6))
    out = np.full((2, 8), 7.0)
    _filter._matmul_rows(H, P, out)
    ref = np.zeros((2, 6))
    _filter._mm(H, P, ref)
    assert out[:, :6].tobytes() == ref.tobytes()
    assert np.all(out[:, 6:] == 7.0)


@njit(cache=True)
def _copy_row(src, i, j, cnt, dst, di, dj):
    stm(dst, di, dj, cnt, ldm(src, i, j, cnt))


@njit(cache=True)
def _load_row(src, i, j, cnt, out):
    v = ldm(src, i, j, cnt)
    tmp = np.zeros((1, L))
    stm(tmp, 0, 0, L, v)
    for q in range(L):
        out[q] = tmp[0, q]


@pytest.mark.parametrize("cnt", [1, 3, 6, 8])
def test_masked_row_access_touches_cnt_elements(cnt):
    src = np.arange(1.0, 1.0 + 4 * 9).reshape(4, 9)
    lanes = np.full(L, np.nan)
    _load_row(src, 2, 1, cnt, lanes)
    assert np.array_equal(lanes[:cnt], src[2, 1 : 1 + cnt])
    assert np.all(lanes[cnt:] == 0.0)  # lanes past cnt are zero, not the next elements
    dst = np.full((3, 9), -1.0)
    _copy_row(src, 2, 1, cnt, dst, 1, 0)
    assert np.array_equal(dst[1, :cnt], src[2, 1 : 1 + cnt])
    assert np.all(dst[1, cnt:] == -1.0) and np.all(dst[[0, 2]] == -1.0)


def test_masked_row_access_at_the_end_of_an_array():
    # the last row of a (6, 6) array: a full 8-lane access would run 16 bytes past its end
    src = np.arange(36.0).reshape(6, 6)
    dst = np.full((6, 6), -1.0)
    _copy_row(src, 5, 0, 6, dst, 5, 0)
    assert np.array_equal(dst[5], src[5]) and np.all(dst[:5] == -1.0)
