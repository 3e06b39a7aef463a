"""numba kernels of the hypothesis evaluators: arrays and scalars only, no globals, ``cache=True``,
``nogil=True`` (the batch evaluator runs them on blocks of runs from a small thread pool).

No ``fastmath`` anywhere: every value here feeds a threshold decision, and the windowed sum must be
added in the one documented order (oldest sample first) so the batch, streaming and sweep paths and
the naive reference agree to the bit. Shapes are validated by the Python wrappers in
:mod:`ehafdi.hypotheses.compile` and :mod:`ehafdi.hypotheses.sweep`; this module is imported lazily.
"""

from __future__ import annotations

import numba as nb
import numpy as np

_BLOCK = 512  # samples per block: the accumulators of one block stay in L1 while the window slides


@nb.njit(cache=True, nogil=True)
def window_mean(x, n, out):
    """out[r, k] = (x[r, k-n+1] + ... + x[r, k]) / n for k >= n-1, summed oldest first; else 0.

    The loops run window-offset outer, sample inner, so each sample keeps its own accumulator
    (the same additions in the same order as a scalar loop: ((0 + x[k-n+1]) + x[k-n+2]) + ...);
    the accumulators of one block are the output row itself, so they stay in L1. Each pass adds
    four window offsets, left to right, before storing the accumulator back: the same order,
    a quarter of the loads and stores of the accumulator (2.4x faster than one offset a pass).
    """
    rows, m = x.shape
    for r in range(rows):
        xr = x[r]
        orow = out[r]
        for k in range(min(n - 1, m)):
            orow[k] = 0.0
        for b in range(n - 1, m, _BLOCK):
            e = min(b + _BLOCK, m)
            w = e - b
            acc = orow[b:e]
            o = b - n + 1  # oldest sample of the window of sample b
            for j in range(w):
                acc[j] = 0.0
            i = 0
            while i + 4 <= n:
                s0 = xr[o + i : o + i + w]
                s1 = xr[o + i + 1 : o + i + 1 + w]
                s2 = xr[o + i + 2 : o + i + 2 + w]
                s3 = xr[o + i + 3 : o + i + 3 + w]
                for j in range(w):  # left-associative: (((acc + s0) + s1) + s2) + s3
                    acc[j] = acc[j] + s0[j] + s1[j] + s2[j] + s3[j]
                i += 4
            while i < n:
                s0 = xr[o + i : o + i + w]
                for j in range(w):
                    acc[j] += s0[j]
                i += 1
            for j in range(w):
                acc[j] = acc[j] / n


@nb.njit(cache=True, nogil=True)
def window_extreme(x, n, largest, out):
    """Windowed min (``largest=False``) or max over x[r, k-n+1..k] for k >= n-1; else 0.

    The accumulator starts at the oldest sample and a newer sample replaces it only when strictly
    smaller (larger), the same rule as the streaming evaluator, so NaNs behave identically.
    """
    rows, m = x.shape
    for r in range(rows):
        xr = x[r]
        orow = out[r]
        for k in range(min(n - 1, m)):
            orow[k] = 0
        for b in range(n - 1, m, _BLOCK):
            e = min(b + _BLOCK, m)
            w = e - b
            acc = orow[b:e]
            first = xr[b - n + 1 : b - n + 1 + w]
            for j in range(w):
                acc[j] = first[j]
            for i in range(1, n):
                src = xr[b - n + 1 + i : b - n + 1 + i + w]
                if largest:
                    for j in range(w):
                        if src[j] > acc[j]:
                            acc[j] = src[j]
                else:
                    for j in range(w):
                        if src[j] < acc[j]:
                            acc[j] = src[j]


@nb.njit(cache=True, nogil=True)
def window_count(b, n, out):
    """out[r, k] = number of true b[r, k-n+1..k] for k >= n-1 (an exact integer count); else 0."""
    rows, m = b.shape
    for r in range(rows):
        c = 0
        for k in range(m):
            if b[r, k]:
                c += 1
            if k >= n:
                if b[r, k - n]:
                    c -= 1
            out[r, k] = c if k >= n - 1 else 0


@nb.njit(cache=True, nogil=True)
def window_all(b, n, out):
    """out[r, k] = b held at every sample k-n+1..k (false for k < n-1)."""
    rows, m = b.shape
    for r in range(rows):
        br = b[r]
        orow = out[r]
        if n <= 16:  # short windows: an and of n shifted rows, which vectorises
            for k in range(min(n - 1, m)):
                orow[k] = False
            w = m - (n - 1)
            if w <= 0:
                continue
            dst = orow[n - 1 :]
            first = br[:w]
            for j in range(w):
                dst[j] = first[j]
            for i in range(1, n):
                src = br[i : i + w]
                for j in range(w):
                    dst[j] = dst[j] and src[j]
        else:  # long windows: a run-length count
            run = 0
            for k in range(m):
                run = run + 1 if br[k] else 0
                orow[k] = run >= n


@nb.njit(cache=True, nogil=True)
def window_kth_largest(c, n, kth, out):
    """out[r, k] = the kth largest (1-based) of the integers c[r, k-n+1..k], for k >= n-1; else 0.

    Used by sweeps for count(b, n) >= K over a threshold cut (a window of at most n values).
    """
    rows, m = c.shape
    buf = np.empty(n, dtype=c.dtype)
    for r in range(rows):
        for k in range(m):
            if k < n - 1:
                out[r, k] = 0
                continue
            for i in range(n):
                buf[i] = c[r, k - n + 1 + i]
            buf.sort()
            out[r, k] = buf[n - kth]


@nb.njit(cache=True, nogil=True)
def joint_histogram(cuts, dims, k0, k1, hist, first):
    """Joint counting of one-pass thresholds over samples k0..k1-1 of every run.

    cuts: int32 (d, rows, m), cut of threshold a at (r, k): the decision holds for canonical grid
    index j_a < cuts[a, r, k]. dims: int64 (d,), grid sizes. hist: int64 (rows, prod(dims + 1))
    incremented at the flat cut index; first: int64 (rows, prod(dims + 1)), the earliest sample
    with that flat index (untouched entries must hold a value >= m).
    """
    d = cuts.shape[0]
    rows = cuts.shape[1]
    for r in range(rows):
        for k in range(k0, k1):
            flat = 0
            for a in range(d):
                flat = flat * (dims[a] + 1) + cuts[a, r, k]
            hist[r, flat] += 1
            if first[r, flat] > k:
                first[r, flat] = k


@nb.njit(cache=True, nogil=True)
def compare_scalar(x, c, op, absolute, out):
    """out[r, k] = (abs(x[r, k]) if absolute else x[r, k]) OP c, OP = > >= < <= for op = 0..3.

    One pass for the common ``abs(signal) < T`` (no abs temporary); the same IEEE comparisons
    as numpy's (NaN compares false, abs(-0.0) = 0.0), so the bits equal np.abs then np.less.
    """
    rows, m = x.shape
    for r in range(rows):
        xr = x[r]
        orow = out[r]
        if absolute:
            if op == 0:
                for k in range(m):
                    orow[k] = abs(xr[k]) > c
            elif op == 1:
                for k in range(m):
                    orow[k] = abs(xr[k]) >= c
            elif op == 2:
                for k in range(m):
                    orow[k] = abs(xr[k]) < c
            else:
                for k in range(m):
                    orow[k] = abs(xr[k]) <= c
        else:
            if op == 0:
                for k in range(m):
                    orow[k] = xr[k] > c
            elif op == 1:
                for k in range(m):
                    orow[k] = xr[k] >= c
            elif op == 2:
                for k in range(m):
                    orow[k] = xr[k] < c
            else:
                for k in range(m):
                    orow[k] = xr[k] <= c


@nb.njit(cache=True, nogil=True)
def window_mean_where(x, n, need, out):
    """:func:`window_mean` at the samples where ``need`` holds (0 elsewhere), for sparse needs.

    Each needed sample is summed by a scalar loop, oldest first from 0.0, which is the same
    sequence of additions as :func:`window_mean`, so the values agree bit for bit.
    """
    rows, m = x.shape
    for r in range(rows):
        xr = x[r]
        nr = need[r]
        orow = out[r]
        for k in range(m):
            if k < n - 1 or not nr[k]:
                orow[k] = 0.0
                continue
            s = 0.0
            for i in range(k - n + 1, k + 1):
                s += xr[i]
            orow[k] = s / n


@nb.njit(cache=True, nogil=True)
def grid_cuts(grid, s, right, nan_cut, out):
    """out[i] = #{j: grid[j] < s[i]} (``right``: <=), NaN → nan_cut; grid ascending (1-D).

    For an ascending grid this is ``numpy.searchsorted(grid, s, side)`` (its float ``<`` is IEEE
    ``<`` for non-NaN values), counted linearly: vectorised over a sweep's few dozen grid values
    and no branch per sample, instead of a binary search per sample.
    """
    g = grid.size
    for i in range(s.size):
        v = s[i]
        if v != v:
            out[i] = nan_cut
            continue
        c = 0
        if right:
            for j in range(g):
                c += grid[j] <= v
        else:
            for j in range(g):
                c += grid[j] < v
        out[i] = c


@nb.njit(cache=True, nogil=True)
def cusum(d, und, w, out):
    """Page's one-sided CUSUM over rows of d = x - nu: g = max(0, g + d[k]), g = 0 at the start.

    ``und`` (rows, w) marks undefined samples of the first ``w``: they are skipped (out is 0
    there, g carries over). ``0.0 if v < 0.0 else v`` is the max: a NaN propagates (and then
    compares false in every threshold test), the same rule in the stream and the naive loop.
    """
    rows, m = d.shape
    for r in range(rows):
        g = 0.0
        dr = d[r]
        orow = out[r]
        for k in range(m):
            if k < w and und[r, k]:
                orow[k] = 0.0
                continue
            v = g + dr[k]
            g = 0.0 if v < 0.0 else v
            orow[k] = g


@nb.njit(cache=True, nogil=True)
def cusum_scalar(x, nu, und, w, out):
    """:func:`cusum` of d = x - nu for a scalar nu, forming x[k] - nu in the loop (the same IEEE
    subtraction as numpy's, so the same bits, without a temporary array).

    Past the first ``w`` samples, four rows advance together: four independent recursions in
    flight hide the add-and-select latency of one (the same operations per row, so the same bits).
    """
    rows, m = x.shape
    r = 0
    while r < rows:
        if r + 4 <= rows and w <= m:
            g0 = g1 = g2 = g3 = 0.0
            for k in range(w):  # the warm-up prefix, row by row (undefined samples skipped)
                if not und[r, k]:
                    v = g0 + (x[r, k] - nu)
                    g0 = 0.0 if v < 0.0 else v
                out[r, k] = g0 if not und[r, k] else 0.0
                if not und[r + 1, k]:
                    v = g1 + (x[r + 1, k] - nu)
                    g1 = 0.0 if v < 0.0 else v
                out[r + 1, k] = g1 if not und[r + 1, k] else 0.0
                if not und[r + 2, k]:
                    v = g2 + (x[r + 2, k] - nu)
                    g2 = 0.0 if v < 0.0 else v
                out[r + 2, k] = g2 if not und[r + 2, k] else 0.0
                if not und[r + 3, k]:
                    v = g3 + (x[r + 3, k] - nu)
                    g3 = 0.0 if v < 0.0 else v
                out[r + 3, k] = g3 if not und[r + 3, k] else 0.0
            x0, x1, x2, x3 = x[r], x[r + 1], x[r + 2], x[r + 3]
            o0, o1, o2, o3 = out[r], out[r + 1], out[r + 2], out[r + 3]
            for k in range(w, m):
                v0 = g0 + (x0[k] - nu)
                v1 = g1 + (x1[k] - nu)
                v2 = g2 + (x2[k] - nu)
                v3 = g3 + (x3[k] - nu)
                g0 = 0.0 if v0 < 0.0 else v0
                g1 = 0.0 if v1 < 0.0 else v1
                g2 = 0.0 if v2 < 0.0 else v2
                g3 = 0.0 if v3 < 0.0 else v3
                o0[k] = g0
                o1[k] = g1
                o2[k] = g2
                o3[k] = g3
            r += 4
            continue
        g = 0.0
        xr = x[r]
        orow = out[r]
        for k in range(m):
            if k < w and und[r, k]:
                orow[k] = 0.0
                continue
            v = g + (xr[k] - nu)
            g = 0.0 if v < 0.0 else v
            orow[k] = g
        r += 1


@nb.njit(cache=True, nogil=True)
def ewma(x, lam, und, w, out):
    """z = lam * x[k] + (1 - lam) * z over rows, z = 0 at the start; lam has x's shape.

    Undefined samples (``und`` over the first ``w``) are skipped like :func:`cusum`'s. No fma
    (numba does not contract without fastmath), so the stream's Python floats give the same bits.
    """
    rows, m = x.shape
    for r in range(rows):
        z = 0.0
        xr = x[r]
        lr = lam[r]
        orow = out[r]
        for k in range(m):
            if k < w and und[r, k]:
                orow[k] = 0.0
                continue
            a = lr[k]
            z = a * xr[k] + (1.0 - a) * z
            orow[k] = z


@nb.njit(cache=True, nogil=True)
def window_glr(x, n, out):
    """out[r, k] = max over m = 1..n of s_m * s_m / (2 m), s_m = x[k] + ... + x[k-m+1] added
    newest first, for k >= n-1; else 0. A later m replaces the best only when strictly larger."""
    rows, m_ = x.shape
    for r in range(rows):
        xr = x[r]
        orow = out[r]
        for k in range(m_):
            if k < n - 1:
                orow[k] = 0.0
                continue
            s = 0.0
            best = 0.0
            for m in range(1, n + 1):
                s += xr[k - m + 1]
                v = s * s / (2.0 * m)
                if m == 1 or v > best:
                    best = v
            orow[k] = best


@nb.njit(cache=True, nogil=True)
def window_std(x, n, out):
    """out[r, k] = the population standard deviation of x[r, k-n+1..k] for k >= n-1; else 0.

    Two passes, both oldest first: the mean (summed from 0.0, divided by n), then the mean
    square deviation; sqrt is IEEE (correctly rounded), like Python's math.sqrt.
    """
    rows, m = x.shape
    for r in range(rows):
        xr = x[r]
        orow = out[r]
        for k in range(m):
            if k < n - 1:
                orow[k] = 0.0
                continue
            s = 0.0
            for i in range(k - n + 1, k + 1):
                s += xr[i]
            mu = s / n
            q = 0.0
            for i in range(k - n + 1, k + 1):
                dd = xr[i] - mu
                q += dd * dd
            orow[k] = np.sqrt(q / n)


@nb.njit(cache=True, nogil=True)
def window_any(b, n, out):
    """out[r, k] = b true at some sample k-n+1..k (false for k < n-1): the last true's age < n."""
    rows, m = b.shape
    for r in range(rows):
        last = -n  # index of the latest true sample; -n: none yet
        for k in range(m):
            if b[r, k]:
                last = k
            out[r, k] = k >= n - 1 and k - last < n


@nb.njit(cache=True, nogil=True)
def running_any(b, out):
    """out[r, k] = b true at some sample 0..k (latch)."""
    rows, m = b.shape
    for r in range(rows):
        on = False
        for k in range(m):
            on = on or b[r, k]
            out[r, k] = on


@nb.njit(cache=True, nogil=True)
def grid_cuts_rows(grid, s, k0, right, nan_cut, out):
    """:func:`grid_cuts` of the columns k0.. of every row of a 2-D ``s`` (any strides) into the
    same columns of ``out``; columns before k0 are left as they are.

    The cut walks from the previous sample's cut (``grid`` strictly ascending): the same count
    of grid values below ``s``, in one or two comparisons per sample for a smooth statistic
    such as a CUSUM, and never more than the grid size.
    """
    g = grid.size
    rows, m = s.shape
    for r in range(rows):
        c = 0
        for k in range(k0, m):
            v = s[r, k]
            if v != v:
                out[r, k] = nan_cut
                continue
            if right:  # c = #{j: grid[j] <= v}
                while c < g and grid[c] <= v:
                    c += 1
                while c > 0 and not (grid[c - 1] <= v):
                    c -= 1
            else:  # c = #{j: grid[j] < v}
                while c < g and grid[c] < v:
                    c += 1
                while c > 0 and not (grid[c - 1] < v):
                    c -= 1
            out[r, k] = c


@nb.njit(cache=True, nogil=True)
def sorted_exceedances(xs, runmax, t, start, alarms, first):
    """For every row r and ascending threshold t[j]: ``alarms[r, j]`` = #{samples > t[j]} from
    the row's sorted samples ``xs[r]``, and ``first[r, j]`` = ``start`` + the first index where
    the running maximum ``runmax[r]`` exceeds t[j] (−1: none), by one merge of each sorted row
    with the thresholds: ``np.searchsorted(·, t, side="right")`` with numpy's order (a NaN sorts
    last, above every number, and a NaN threshold lies above every sample).
    """
    rows, n = xs.shape
    g = t.size
    for r in range(rows):
        i = 0
        k = 0
        for j in range(g):
            tj = t[j]
            if tj != tj:  # every sample lies at or below a NaN threshold
                alarms[r, j] = 0
                first[r, j] = -1
                continue
            while i < n and xs[r, i] <= tj:
                i += 1
            alarms[r, j] = n - i
            while k < n and runmax[r, k] <= tj:
                k += 1
            first[r, j] = start + k if k < n else -1
