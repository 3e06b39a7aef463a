"""The dual EKF, written once: tangent-linear RK4, van Loan, Joseph updates, the batched filter loop.

Every function here is written with the accessors of :mod:`._simd` and compiles for both array
kinds (see there): ``kind`` — an empty ``(0,)`` array for one run at a time, ``(0, L)`` for
groups of ``L`` runs in SIMD lanes — selects at compile time which one :func:`dekf` is, so the
scalar kernel and the lane kernel are the same source. Where the two kinds want different
loops for the same numbers, a small primitive is overloaded per kind (:func:`dk_stage`,
:func:`mm_rows`; the one-run kind keeps the row-vector forms that make it fast), each giving
the bits of the plain element loop. The model is the ``model`` argument: a
:class:`~ehafdi.estimators.dekf.model.DekfModel` handle whose numba type names the model, so
``model.fj`` and ``model.aux`` are inlined and each model gets its own cached compilation
(:mod:`.model` explains why this and not function arguments).

No ``fastmath``: every number here feeds a threshold decision. Call through
:func:`ehafdi.estimators.dekf.engine.run_filter`, which validates shapes and dtypes.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
from numba import njit, types
from numba.core.errors import NumbaIRAssumptionWarning
from numba.extending import overload

from ehafdi.errors import ConfigError
from ehafdi.estimators.dekf._handle import call_aux, call_fj, handle, model_n_aux
from ehafdi.estimators.dekf._simd import (
    F8,
    L,
    _bc8,
    _ld8,
    _st8,
    bcm,
    bcv,
    borrow,
    ld,
    ldm,
    lv,
    sel,
    st,
    stm,
    sv,
    vabs,
    vany,
    vext,
    vins,
    vmap,
    vmax,
    vset,
    vsqrt,
)
from ehafdi.estimators.dekf.model import DekfModel

# numba's IR inliner, inlining call_fj/call_aux into the filter, trips a pedantic scope check
# ("variable '_ov_sel…' is not in scope") that it asks users to report; the compiled code is
# unaffected (tests/estimators/test_dekf_reference.py: E1-E3 bit for bit), and a first compile
# would otherwise print pages of it. Only that message is silenced.
warnings.filterwarnings(
    "ignore", message=r"variable '.*' is not in scope", category=NumbaIRAssumptionWarning
)

MODE_DUAL, MODE_DUAL_STATIC, MODE_JOINT = 0, 1, 2


def _one(k) -> bool:  # the one-run kind (kind is a (0,) array), at compile time
    return isinstance(k, types.Array) and k.ndim == 1


# --- kind-dependent allocation and run access -----------------------------------------------------


def zv(kind, n):
    """Zero vector of ``n`` elements in ``kind``: ``(n,)`` or ``(n, L)``."""


def zm(kind, n, m):
    """Zero matrix in ``kind``: ``(n, m)`` or ``(n, m, L)``."""


def width(kind):
    """Runs per call of the filter body: 1 or ``L``."""


def from_runs(kind, a, ridx, k, j):
    """``a[ridx[ln], k(, j)]`` of an (runs, N) or (runs, N, ·) array, for the lanes of ``kind``."""


def to_runs(v, a, r0, n_real, k, j):
    """``a[r0 + ln, k(, j)] = v[ln]`` for the ``n_real`` real lanes."""


@overload(zv, inline="always")
def _ov_zv(kind, n):
    if _one(kind):
        return lambda kind, n: np.zeros(n)
    return lambda kind, n: np.zeros((n, L))


@overload(zm, inline="always")
def _ov_zm(kind, n, m):
    if _one(kind):
        return lambda kind, n, m: np.zeros((n, m))
    return lambda kind, n, m: np.zeros((n, m, L))


@overload(width, inline="always")
def _ov_width(kind):
    w = 1 if _one(kind) else L
    return lambda kind: w


@overload(from_runs, inline="always")
def _ov_from_runs(kind, a, ridx, k, j):
    if _one(kind):
        return lambda kind, a, ridx, k, j: at(a, ridx[0], k, j)

    def impl(kind, a, ridx, k, j):
        v = _bc8(0.0)
        for ln in range(L):
            v = vins(v, ln, at(a, ridx[ln], k, j))
        return v

    return impl


@overload(to_runs, inline="always")
def _ov_to_runs(v, a, r0, n_real, k, j):
    if a.ndim == 2:

        def impl2(v, a, r0, n_real, k, j):
            for ln in range(n_real):
                a[r0 + ln, k] = vext(v, ln)

        return impl2

    def impl(v, a, r0, n_real, k, j):
        for ln in range(n_real):
            a[r0 + ln, k, j] = vext(v, ln)

    return impl


def at(a, r, k, j):
    """``a[r, k]`` of a 2-D array, ``a[r, k, j]`` of a 3-D one."""


@overload(at, inline="always")
def _ov_at(a, r, k, j):
    if a.ndim == 2:
        return lambda a, r, k, j: a[r, k]
    return lambda a, r, k, j: a[r, k, j]


# --- small products (the sum runs in ascending q from 0.0: the plain triple loop's bits) ----------


@njit(cache=True)
def _mm(A, B, out):
    """out = A @ B; the sum runs over A's columns."""
    n, k = A.shape[0], A.shape[1]
    m = B.shape[1]
    for i in range(n):
        for j in range(m):
            acc = bcm(A, 0.0)
            for q in range(k):
                acc = acc + ld(A, i, q) * ld(B, q, j)
            st(out, i, j, acc)


@njit(cache=True)
def _abt(A, B, out):
    """out = A @ Bᵀ over out's shape (the sum runs over A's columns)."""
    k = A.shape[1]
    for i in range(out.shape[0]):
        for j in range(out.shape[1]):
            acc = bcm(A, 0.0)
            for q in range(k):
                acc = acc + ld(A, i, q) * ld(B, j, q)
            st(out, i, j, acc)


@njit(cache=True)
def _atb(A, B, out):
    """out = Aᵀ @ B over out's shape (the sum runs over A's rows)."""
    k = A.shape[0]
    for i in range(out.shape[0]):
        for j in range(out.shape[1]):
            acc = bcm(A, 0.0)
            for q in range(k):
                acc = acc + ld(A, q, i) * ld(B, q, j)
            st(out, i, j, acc)


@njit(cache=True)
def _matmul_rows(A, B, out):
    """:func:`_mm` of plain matrices row by row on lane vectors: ``out[i, :] = Σ_q A[i, q]·B[q, :]``.

    Each element is summed from 0.0 in ascending ``q``: the bits of :func:`_mm`, without its
    chain of dependent adds (4× faster on 6 × 6). A masked load does not take its data from a
    store still in flight, so this pays where ``B`` was not written just before (van Loan's blocks,
    each made by the product before; ``Φ P⁻`` with P from the previous step's update).
    """
    n, k = A.shape
    m = B.shape[1]
    for j0 in range(0, m, L):
        cnt = min(L, m - j0)
        for i in range(n):
            acc = _bc8(0.0)
            for q in range(k):
                acc = acc + A[i, q] * ldm(B, q, j0, cnt)
            stm(out, i, j0, cnt, acc)


def mm_rows(A, B, out):
    """out = A @ B where B was not written just before: rows (one run) or :func:`_mm` (lanes)."""


@overload(mm_rows)
def _ov_mm_rows(A, B, out):
    # the products' own bodies as the implementations: a wrapper calling them would add a call
    # level (3 arrays passed on) to each of van Loan's ≥ 32 products per step
    if A.ndim == 2:
        return _matmul_rows.py_func
    return _mm.py_func


# --- one filter period of RK4 and its tangent-linear map ------------------------------------------
# Z = [Φ | G | Γ₀ | Γ₁] is held as rows of lane vectors, (n, K, L): for one run its c columns
# packed in K = ⌈c/L⌉ vectors (padding zeros, never read), in lanes one column per vector.


def dk_stage(Zin, A, Fth, Fu, du0, du1, wt, n, p, c, dK, dKsum):
    """``dK = A·Zin + [0 | ∂f/∂θ | ∂f/∂u·du0 | ∂f/∂u·du1]``, ``dKsum += wt·dK`` (one RK4 stage)."""


@overload(dk_stage)
def _ov_dk_stage(Zin, A, Fth, Fu, du0, du1, wt, n, p, c, dK, dKsum):
    if A.ndim == 2:
        # one run, row by row on lane vectors of L columns. A's zero entries are skipped, as an
        # element loop would; the extra columns are inserted into one vector and added to the
        # finished sum (+0.0 in the other columns: the sum starts at +0.0 and is never −0.0, so
        # adding +0.0 leaves it as it is). Scalar stores into a row that is then loaded as a
        # vector would wait for the stores to reach the cache: nothing here does that.
        def impl1(Zin, A, Fth, Fu, du0, du1, wt, n, p, c, dK, dKsum):
            nv = dK.shape[1]
            for i in range(n):
                for v in range(nv):
                    acc = _bc8(0.0)
                    for q in range(n):
                        aiq = A[i, q]
                        if aiq != 0.0:
                            acc = acc + aiq * _ld8(Zin, q, v)
                    ex = _bc8(0.0)
                    lo = v * L
                    for j in range(p):
                        if lo <= n + j < lo + L:
                            ex = vins(ex, n + j - lo, Fth[i, j])
                    if c > n + p:
                        if lo <= n + p < lo + L:
                            ex = vins(ex, n + p - lo, Fu[i] * du0)
                        if lo <= n + p + 1 < lo + L:
                            ex = vins(ex, n + p + 1 - lo, Fu[i] * du1)
                    acc = acc + ex
                    _st8(dK, i, v, acc)
                    _st8(dKsum, i, v, _ld8(dKsum, i, v) + wt * acc)

        return impl1

    # lanes, one column per vector; a lane whose A entry is zero keeps its old value (the skip)
    def impl(Zin, A, Fth, Fu, du0, du1, wt, n, p, c, dK, dKsum):
        for i in range(n):
            for j in range(c):
                _st8(dK, i, j, 0.0)
            for q in range(n):
                aiq = _ld8(A, i, q)
                nz = aiq != 0.0
                if vany(nz):
                    for j in range(c):
                        old = _ld8(dK, i, j)
                        _st8(dK, i, j, sel(nz, old + aiq * _ld8(Zin, q, j), old))
            for j in range(p):
                _st8(dK, i, n + j, _ld8(dK, i, n + j) + ld(Fth, i, j))
            if c > n + p:
                fu = lv(Fu, i)
                _st8(dK, i, n + p, _ld8(dK, i, n + p) + fu * du0)
                _st8(dK, i, n + p + 1, _ld8(dK, i, n + p + 1) + fu * du1)
            for j in range(c):
                _st8(dKsum, i, j, _ld8(dKsum, i, j) + wt * _ld8(dK, i, j))

    return impl


def z_eye(x, Z):
    """Z ← [I | 0] in its layout."""


@overload(z_eye, inline="always")
def _ov_z_eye(x, Z):
    if x.ndim == 1:

        def impl1(x, Z):
            # whole-vector stores: Z's rows are loaded as vectors next, and a vector load waits
            # for scalar stores to its row to reach the cache
            for i in range(Z.shape[0]):
                for v in range(Z.shape[1]):
                    e = _bc8(0.0)
                    if v * L <= i < v * L + L:
                        e = vins(e, i - v * L, 1.0)
                    _st8(Z, i, v, e)

        return impl1

    def impl(x, Z):
        for i in range(Z.shape[0]):
            for j in range(Z.shape[1]):
                _st8(Z, i, j, 1.0 if j == i else 0.0)

    return impl


def z_view(x, Z):
    """Z as :func:`z_get` reads it: the (n, K·L) matrix of its columns (one run), Z (lanes)."""


@overload(z_view, inline="always")
def _ov_z_view(x, Z):
    if x.ndim == 1:
        return lambda x, Z: Z.reshape((Z.shape[0], Z.shape[1] * L))
    return lambda x, Z: Z


def z_get(x, Zv, i, j):
    """Column ``j`` of row ``i`` of Z (a float, or a lane vector); ``Zv``: :func:`z_view`."""


@overload(z_get, inline="always")
def _ov_z_get(x, Zv, i, j):
    if x.ndim == 1:
        return lambda x, Zv, i, j: Zv[i, j]
    return lambda x, Zv, i, j: _ld8(Zv, i, j)


@njit(cache=True)
def rk4_work(x, n, p, c):
    """Scratch for :func:`rk4_tl` in the kind of ``x``, with ``c`` columns of Z."""
    K = (c + L - 1) // L if x.ndim == 1 else c
    return (
        zv(x, n), zv(x, n), zv(x, n), zv(x, n), zv(x, n), zm(x, n, n), zm(x, n, p),
        np.zeros((n, K, L)), np.zeros((n, K, L)), np.zeros((n, K, L)),
    )  # fmt: skip


@njit(cache=True)
def rk4_tl(model, x, u0, u1, linear_input, th, aux, prm, T, nsub, c, xo, Z, w):
    """One filter period of classical RK4 with ``nsub`` substeps, and its exact tangent-linear map.

    ``xo`` receives the mean at the end of the period and ``Z`` (see above) in its first ``c``
    columns ``[Φ | G | Γ₀ | Γ₁] = ∂xo/∂[x, θ, u0, u1]`` (with ``c = n + p`` only ``[Φ | G]``):
    the derivative of this discrete map itself, so the covariance transition is consistent with
    the mean (estimation-and-semantics.md §A.7 rule 1). The input is held at ``u0`` (zero-order
    hold) or, with ``linear_input``, interpolated from ``u0`` to ``u1``. ``aux``: the model's
    θ-only terms (fixed over the period). ``w``: a :func:`rk4_work` tuple.
    """
    # borrowed views (_simd.borrow): the model's calls, 4 a step, pay no atomic refcounts
    x, th, aux, prm, xo, Z = borrow(x), borrow(th), borrow(aux), borrow(prm), borrow(xo), borrow(Z)
    xs, kacc, ksum, f, Fu, A, Fth, Zs, dK, dKsum = borrow(w)
    n = x.shape[0]
    p = th.shape[0]
    K = Z.shape[1]
    h = T / nsub
    # the model writes only its structural Jacobian entries, the same on every call: zero once
    for i in range(n):
        sv(Fu, i, 0.0)
        for j in range(n):
            st(A, i, j, 0.0)
        for j in range(p):
            st(Fth, i, j, 0.0)
    for i in range(n):
        sv(xo, i, lv(x, i))
    z_eye(x, Z)
    for sub in range(nsub):
        for i in range(n):
            sv(ksum, i, 0.0)
            for v in range(K):
                _st8(dKsum, i, v, 0.0)
        for stage in range(4):
            # classical RK4: nodes 0, h/2, h/2, h; weights 1, 2, 2, 1 (/6)
            if stage == 0:
                a = 0.0
                wt = 1.0
            elif stage == 3:
                a = h
                wt = 1.0
            else:
                a = 0.5 * h
                wt = 2.0
            tau = sub * h + a  # time of this stage inside the period
            if linear_input:
                lam = tau / T
                u = u0 + lam * (u1 - u0)
                du0 = 1.0 - lam
                du1 = lam
            else:
                u = u0
                du0 = 1.0
                du1 = 0.0
            # stage point: x + a·k_prev, Z + a·dK_prev. At the first stage (a = 0) Z itself:
            # Z + 0·dK = Z exactly, as Z never holds −0.0 (it starts at I and only ever has
            # sums added; a zero sum of nonzero terms is +0.0) and dK is finite wherever Z is
            for i in range(n):
                sv(xs, i, lv(xo, i) + a * lv(kacc, i))
            if stage > 0:
                for i in range(n):
                    for v in range(K):
                        _st8(Zs, i, v, _ld8(Z, i, v) + a * _ld8(dK, i, v))
            call_fj(model, xs, u, th, aux, prm, f, A, Fth, Fu)
            for i in range(n):
                fi = lv(f, i)
                sv(kacc, i, fi)
                sv(ksum, i, lv(ksum, i) + wt * fi)
            if stage == 0:
                dk_stage(Z, A, Fth, Fu, du0, du1, wt, n, p, c, dK, dKsum)
            else:
                dk_stage(Zs, A, Fth, Fu, du0, du1, wt, n, p, c, dK, dKsum)
        for i in range(n):
            sv(xo, i, lv(xo, i) + h / 6.0 * lv(ksum, i))
            for v in range(K):
                _st8(Z, i, v, _ld8(Z, i, v) + h / 6.0 * _ld8(dKsum, i, v))


# --- van Loan -------------------------------------------------------------------------------------


@njit(cache=True)
def _squarings(nrm):
    # scale T by 2^-s until the block norm is ≤ 1/2
    s = 0
    if nrm > 0.5:
        s = int(math.ceil(math.log2(nrm / 0.5)))  # noqa: RUF046 (numba typing)
    return float(s)


@njit(cache=True)
def _half_pow(s):
    return 0.5 ** int(s)


@njit(cache=True)
def vanloan(A, Qc, T, scale, Qd, w):
    """Discrete process noise ``Qd = ∫₀ᵀ e^{As} Qc e^{Aᵀs} ds`` by van Loan's block exponential.

    ``expm([[A, Qc], [0, −Aᵀ]]·T) = [[Φ, E₁₂], [0, ·]]`` and ``Qd = E₁₂ Φᵀ`` (van Loan 1978). The
    exponential is evaluated on the diagonally scaled system ``S⁻¹AS`` (``scale`` = diag S, a
    balancing of the model's Jacobian) by a degree-8 Taylor polynomial after scaling ``T`` by
    ``2^-s`` until the block norm is ≤ 1/2 (truncation ≤ 0.5⁹/9! ≈ 5e-9 relative), then ``s``
    squarings, all in n×n blocks of the upper block-triangular matrix. ``w``: scratch (≥ 9n, n).
    In lanes ``s`` is each lane's own: the squarings run to the largest and a lane keeps its
    blocks once it has done its ``s`` (so its operations are the one-run kernel's).
    """
    A, Qc, scale, Qd, w = borrow((A, Qc, scale, Qd, w))
    n = A.shape[0]
    X = w[0:n]
    Y = w[n : 2 * n]
    Zb = w[2 * n : 3 * n]
    e1 = w[3 * n : 4 * n]
    e2 = w[4 * n : 5 * n]
    e3 = w[5 * n : 6 * n]
    t1 = w[6 * n : 7 * n]
    t2 = w[7 * n : 8 * n]
    t3 = w[8 * n : 9 * n]
    # scaled blocks and the infinity norm of the block matrix
    nrm = bcm(A, 0.0)
    for i in range(n):
        r1 = bcm(A, 0.0)
        r2 = bcm(A, 0.0)
        for j in range(n):
            xij = ld(A, i, j) * scale[j] / scale[i] * T
            yij = bcm(A, Qc[i, j] / (scale[i] * scale[j]) * T)
            zij = -ld(A, j, i) * scale[i] / scale[j] * T
            st(X, i, j, xij)
            st(Y, i, j, yij)
            st(Zb, i, j, zij)
            r1 = r1 + (vabs(xij) + vabs(yij))
            r2 = r2 + vabs(zij)
        nrm = vmax(vmax(nrm, r1), r2)  # max(nrm, r1, r2), numba's left-to-right reduction
    sq = vmap(_squarings, nrm)
    fv = vmap(_half_pow, sq)
    smax = 0
    for ln in range(width_of(nrm)):
        smax = max(smax, int(vext(sq, ln)))
    for i in range(n):
        for j in range(n):
            st(X, i, j, ld(X, i, j) * fv)
            st(Y, i, j, ld(Y, i, j) * fv)
            st(Zb, i, j, ld(Zb, i, j) * fv)
    # Horner: E ← I + M E / k, k = 8 … 1, with M E = [[X e1, X e2 + Y e3], [0, Zb e3]]
    for i in range(n):
        for j in range(n):
            d = 1.0 if i == j else 0.0
            st(e1, i, j, d)
            st(e2, i, j, 0.0)
            st(e3, i, j, d)
    for k in range(8, 0, -1):
        mm_rows(X, e1, t1)
        mm_rows(X, e2, t2)
        mm_rows(Y, e3, t3)
        for i in range(n):
            for j in range(n):
                st(t2, i, j, ld(t2, i, j) + ld(t3, i, j))
        mm_rows(Zb, e3, t3)
        inv = 1.0 / k
        for i in range(n):
            for j in range(n):
                d = 1.0 if i == j else 0.0
                st(e1, i, j, d + ld(t1, i, j) * inv)
                st(e2, i, j, ld(t2, i, j) * inv)
                st(e3, i, j, d + ld(t3, i, j) * inv)
    # squarings: [[e1, e2], [0, e3]]² = [[e1², e1 e2 + e2 e3], [0, e3²]]
    for it in range(smax):
        on = sq > it  # lanes still squaring
        mm_rows(e1, e2, t1)
        mm_rows(e2, e3, t2)
        for i in range(n):
            for j in range(n):
                st(t1, i, j, ld(t1, i, j) + ld(t2, i, j))
        mm_rows(e1, e1, t2)
        mm_rows(e3, e3, t3)
        for i in range(n):
            for j in range(n):
                st(e2, i, j, sel(on, ld(t1, i, j), ld(e2, i, j)))
                st(e1, i, j, sel(on, ld(t2, i, j), ld(e1, i, j)))
                st(e3, i, j, sel(on, ld(t3, i, j), ld(e3, i, j)))
    # Qd' = e2 e1ᵀ (scaled), then Qd = S Qd' S, symmetrised
    _abt(e2, e1, t1)
    for i in range(n):
        for j in range(n):
            st(Qd, i, j, 0.5 * (ld(t1, i, j) + ld(t1, j, i)) * scale[i] * scale[j])


def width_of(v):
    """1 for a float, L for a lane vector."""


@overload(width_of, inline="always")
def _ov_width_of(v):
    w = L if v is F8 else 1
    return lambda v: w


# --- Cholesky, inverse, Joseph, state packing -----------------------------------------------------


@njit(cache=True)
def _inv_spd(A, out, Lc):
    """out = A⁻¹ for a small SPD matrix via Cholesky; NaN where A is not positive definite."""
    A, out, Lc = borrow((A, out, Lc))
    n = A.shape[0]
    bad = bcm(A, 0.0)
    for i in range(n):
        for j in range(i + 1):
            acc = ld(A, i, j)
            for q in range(j):
                acc = acc - ld(Lc, i, q) * ld(Lc, j, q)
            if i == j:
                ok = acc > 0.0
                bad = sel(ok, bad, 1.0)
                st(Lc, i, i, vsqrt(sel(ok, acc, 1.0)))  # a failed lane's value is discarded
            else:
                st(Lc, i, j, acc / ld(Lc, j, j))
        for j in range(i + 1, n):
            st(Lc, i, j, 0.0)
    for col in range(n):
        # solve L y = e_col, then Lᵀ z = y
        for i in range(n):
            acc = bcm(A, 1.0 if i == col else 0.0)
            for q in range(i):
                acc = acc - ld(Lc, i, q) * ld(out, q, col)
            st(out, i, col, acc / ld(Lc, i, i))
        for i in range(n - 1, -1, -1):
            acc = ld(out, i, col)
            for q in range(i + 1, n):
                acc = acc - ld(Lc, q, i) * ld(out, q, col)
            st(out, i, col, acc / ld(Lc, i, i))
    failed = bad != 0.0
    if vany(failed):
        for i in range(n):
            for j in range(n):
                st(out, i, j, sel(failed, np.nan, ld(out, i, j)))


@njit(cache=True)
def _quad_inv(A, e, Ai, Lc):
    """eᵀ A⁻¹ e for SPD A (one run; :func:`_inv_spd`); NaN if A is not positive definite."""
    _inv_spd(A, Ai, Lc)
    acc = 0.0
    for i in range(A.shape[0]):
        for j in range(A.shape[0]):
            acc += e[i] * Ai[i, j] * e[j]
    return acc


@njit(cache=True)
def _joseph(P, K, H, R, tmpA, tmpB, W, HP):
    """P ← (I − K H) P (I − K H)ᵀ + K R Kᵀ (Joseph form: stays symmetric positive definite).

    The product is formed with H's low rank: T = P − K(HP), then T − (THᵀ)Kᵀ (m ≤ n).
    ``tmpA`` (n, n), ``tmpB``, ``W`` (n, m), ``HP`` (≥ m, n): scratch.
    """
    P, K, H, R, tmpA, tmpB, W, HP = borrow((P, K, H, R, tmpA, tmpB, W, HP))
    n = P.shape[0]
    m = H.shape[0]
    for a in range(m):
        for j in range(n):
            acc = bcm(P, 0.0)
            for q in range(n):
                acc = acc + ld(H, a, q) * ld(P, q, j)
            st(HP, a, j, acc)
    for i in range(n):
        for j in range(n):
            acc = ld(P, i, j)
            for a in range(m):
                acc = acc - ld(K, i, a) * ld(HP, a, j)
            st(tmpA, i, j, acc)  # (I − KH) P
    for i in range(n):
        for a in range(m):
            acc = bcm(P, 0.0)
            for q in range(n):
                acc = acc + ld(tmpA, i, q) * ld(H, a, q)
            st(tmpB, i, a, acc)  # (I − KH) P Hᵀ
            acc = bcm(P, 0.0)
            for b in range(m):
                acc = acc + ld(K, i, b) * ld(R, b, a)
            st(W, i, a, acc)  # K R
    for i in range(n):
        for j in range(n):
            acc = ld(tmpA, i, j)
            for a in range(m):
                acc = acc + (ld(W, i, a) - ld(tmpB, i, a)) * ld(K, j, a)
            st(P, i, j, acc)
    for i in range(n):
        for j in range(i + 1, n):
            v = 0.5 * (ld(P, i, j) + ld(P, j, i))
            st(P, i, j, v)
            st(P, j, i, v)


@njit(cache=True)
def _pack(v, store, ln, x, th, P, Pw, Psi, Pz, Qd):
    """Copy lane ``ln`` of the filter state into ``v`` (``store``) or out of it: x, θ, P, P^w,
    Ψ, P_z, Q_d (everything the next step reads, so a resumed run gives the uninterrupted bits)."""
    o = 0
    for arr in (x, th):
        for i in range(arr.shape[0]):
            if store:
                v[o] = vext(lv(arr, i), ln)
            else:
                sv(arr, i, vset(lv(arr, i), ln, v[o]))
            o += 1
    for arr in (P, Pw, Psi, Pz, Qd):
        for i in range(arr.shape[0]):
            for j in range(arr.shape[1]):
                if store:
                    v[o] = vext(ld(arr, i, j), ln)
                else:
                    st(arr, i, j, vset(ld(arr, i, j), ln, v[o]))
                o += 1


@njit(cache=True)
def _bcast(src, dst):
    """dst ← src (a shared matrix in the kind of dst)."""
    for i in range(src.shape[0]):
        for j in range(src.shape[1]):
            st(dst, i, j, src[i, j])


def truth_outputs(x, th, r, k, mode, store_x, use_truth, P, Pw, Psi, Pz, truth_x, truth_th,
                  xpost, xsd, nees, nees_par, wt):  # fmt: skip
    """Posterior states, their σ and NEES (one run only; the engine never asks lanes for them)."""


@overload(truth_outputs)
def _ov_truth(x, th, r, k, mode, store_x, use_truth, P, Pw, Psi, Pz, truth_x, truth_th, xpost,
              xsd, nees, nees_par, wt):  # fmt: skip
    if x.ndim == 2:

        def nothing(x, th, r, k, mode, store_x, use_truth, P, Pw, Psi, Pz, truth_x, truth_th,
                    xpost, xsd, nees, nees_par, wt):  # fmt: skip
            return None

        return nothing

    def impl(x, th, r, k, mode, store_x, use_truth, P, Pw, Psi, Pz, truth_x, truth_th, xpost,
             xsd, nees, nees_par, wt):  # fmt: skip
        if not (store_x or use_truth):
            return None
        Ptot, Ln, tmpn, e, eth, t_pp, Lp, tmpp = wt
        n = x.shape[0]
        p = th.shape[0]
        if mode == MODE_JOINT:
            for i in range(n):
                for j in range(n):
                    Ptot[i, j] = Pz[i, j]
        else:
            # state covariance with the parameter uncertainty carried in: P + Ψ P^w Ψᵀ
            for i in range(n):
                for j in range(n):
                    acc = P[i, j]
                    if mode == MODE_DUAL:
                        for a in range(p):
                            for b in range(p):
                                acc += Psi[i, a] * Pw[a, b] * Psi[j, b]
                    Ptot[i, j] = acc
        if store_x:
            for i in range(n):
                xpost[r, k, i] = x[i]
                xsd[r, k, i] = math.sqrt(max(Ptot[i, i], 0.0))
        if use_truth:
            for i in range(n):
                e[i] = x[i] - truth_x[r, k, i]
            nees[r, k] = _quad_inv(Ptot, e, tmpn, Ln)
            if p > 0:
                for j in range(p):
                    eth[j] = th[j] - truth_th[r, k, j]
                if mode == MODE_JOINT:
                    for i in range(p):
                        for j in range(p):
                            t_pp[i, j] = Pz[n + i, n + j]
                    nees_par[r, k] = _quad_inv(t_pp, eth, tmpp, Lp)
                else:
                    nees_par[r, k] = _quad_inv(Pw, eth, tmpp, Lp)
        return None

    return impl


@njit(cache=True)
def eval_fj(model, x, u, th, prm, aux, f, A, Fth, Fu):
    """The model's θ-only terms, then ``f`` and its Jacobians at one point (zeroed first)."""
    n = x.shape[0]
    for i in range(n):
        sv(Fu, i, 0.0)
        for j in range(n):
            st(A, i, j, 0.0)
        for j in range(th.shape[0]):
            st(Fth, i, j, 0.0)
    call_aux(model, th, prm, aux)
    call_fj(model, x, u, th, aux, prm, f, A, Fth, Fu)


@njit(cache=True)
def neg_expm1_scaled(theta, nom, out):
    """``out = nom·(−expm1(θ))`` element by element, by the C library's ``expm1`` (``theta`` and
    ``out`` of shape (runs, N)).

    The β residual ``B = β_nom − β_nom·e^θ``. numpy's ``expm1`` is dispatched by CPU (SVML's on
    AVX-512) and its last bit then differs between machines; this is the libm the kernels call.
    """
    for r in range(theta.shape[0]):
        for k in range(theta.shape[1]):
            out[r, k] = nom * -math.expm1(theta[r, k])


# --- the filter -----------------------------------------------------------------------------------


@njit(cache=True, nogil=True)
def dekf(
    first, stride, kind, model, prm, H, R, Qc, Ru, x0, P0, th0, Pw0, Qw, y, u, T, nsub,
    linear_input, mode, qd_every, scale, truth_x, truth_th, use_truth, store_x, innov, nis, theta,
    sig_th, xpost, xsd, nees, nees_par, k0, state_in, save_at, state_out,
):  # fmt: skip
    """Run the dual (or joint) EKF over groups ``first, first + stride, …`` of a batch.

    A group is one run (``kind`` of shape ``(0,)``) or ``L`` runs in SIMD lanes (``(0, L)``): group
    ``g`` holds runs ``g·W … g·W + W − 1``, and in a partial last group of lanes the unused lanes
    repeat the group's last run, their outputs discarded. The GIL is released (``nogil``): the
    engine runs one call per thread with ``stride`` = the number of threads; runs are
    independent, so a run's bits depend neither on the split nor on its lane-mates.

    Shapes: ``y`` (runs, N, m) measurements, ``u`` (runs, N) input samples; ``H`` (m, n), ``R``
    (m, m), ``Qc`` (n, n) continuous process noise density, ``Ru`` input-noise variance; ``x0``
    (n,), ``P0`` (n, n), ``th0`` (p,), ``Pw0``/``Qw`` (p, p). Outputs (written): ``innov``
    (runs, N, m) prior innovations, ``nis`` (runs, N), ``theta``/``sig_th`` (runs, N, p)
    posterior parameters and their σ; one run at a time only, ``xpost``/``xsd`` (runs, N or 1, n)
    posterior states and σ and ``nees``/``nees_par`` (runs, N) against ``truth_x`` (runs, N, n)
    and ``truth_th`` (runs, N, p) when ``use_truth``.

    Checkpoints: with ``k0 > 0`` each run starts at sample ``k0`` from ``state_in[r]`` (the
    filter as it was after sample ``k0 − 1``) and the outputs before ``k0`` are left untouched;
    with ``0 ≤ save_at ≤ N`` the filter after sample ``save_at − 1`` is written to
    ``state_out[r]``. Both hold the ``engine.state_size(n, p)`` numbers packed by :func:`_pack`,
    so a resumed run gives the bits of an uninterrupted one.
    """
    # borrowed views of the arrays the loop passes on (the caller holds them: _simd.borrow)
    prm, H, R, Qc, scale, y, u = borrow((prm, H, R, Qc, scale, y, u))
    innov, nis, theta, sig_th = borrow((innov, nis, theta, sig_th))
    n_runs, N, m = y.shape[0], y.shape[1], y.shape[2]
    n = x0.shape[0]
    p = th0.shape[0]
    nz = n + p
    W = width(kind)
    c = n + p + 2 if Ru > 0.0 else n + p  # Γ₀, Γ₁ only for a noisy input
    n_groups = (n_runs + W - 1) // W
    for g in range(first, n_groups, stride):
        r0 = g * W
        n_real = min(W, n_runs - r0)
        ridx = np.empty(W, np.int64)
        for ln in range(W):
            ridx[ln] = r0 + min(ln, n_real - 1)
        x, xp, th = zv(kind, n), zv(kind, n), zv(kind, p)
        aux = zv(kind, max(model_n_aux(model), 1))
        P, Pw, Psi, Pz = zm(kind, n, n), zm(kind, p, p), zm(kind, n, p), zm(kind, nz, nz)
        Hl, Rl, Hz = zm(kind, m, n), zm(kind, m, m), zm(kind, m, nz)
        _bcast(H, Hl)
        _bcast(R, Rl)
        _bcast(P0, P)
        _bcast(Pw0, Pw)
        # element loops, not slice assignments: numba compiles a shape-mismatch error path per
        # array-to-slice copy (~0.7 s each)
        for i in range(n):
            sv(x, i, x0[i])
            for j in range(n):
                st(Pz, i, j, P0[i, j])
        for i in range(p):
            sv(th, i, th0[i])
            for j in range(p):
                st(Pz, n + i, n + j, Pw0[i, j])
        for a in range(m):
            for j in range(n):
                st(Hz, a, j, H[a, j])
        wrk = rk4_work(x, n, p, c)
        Z = np.zeros((n, wrk[7].shape[1], L))  # rk4_tl's layout: rows of lane vectors
        Zv = z_view(x, Z)
        wvl = zm(kind, 9 * n, n)
        A, Qd, Qt, Phi, t_nn, t_nn2 = (zm(kind, n, n), zm(kind, n, n), zm(kind, n, n),
                                       zm(kind, n, n), zm(kind, n, n), zm(kind, n, n))  # fmt: skip
        Fth, G, Gs, t_np = zm(kind, n, p), zm(kind, n, p), zm(kind, n, p), zm(kind, n, p)
        Fu, fq, nu = zv(kind, n), zv(kind, n), zv(kind, m)
        Fz, t_zz, t_zz2, t_zz3 = (zm(kind, nz, nz), zm(kind, nz, nz), zm(kind, nz, nz),
                                  zm(kind, nz, nz))  # fmt: skip
        HPj, HPb, Kz = zm(kind, max(m, p), nz), zm(kind, m, nz), zm(kind, nz, m)
        S, Si, Lm, Sw, Swi = (zm(kind, m, m), zm(kind, m, m), zm(kind, m, m), zm(kind, m, m),
                              zm(kind, m, m))  # fmt: skip
        Kx, jn1, jn2, C, Kw = (zm(kind, n, m), zm(kind, n, m), zm(kind, n, m), zm(kind, m, p),
                               zm(kind, p, m))  # fmt: skip
        jp1, jp2, jp3 = zm(kind, p, p), zm(kind, p, m), zm(kind, p, m)
        wt = (np.zeros((n, n)), np.zeros((n, n)), np.zeros((n, n)), np.zeros(n), np.zeros(p),
              np.zeros((p, p)), np.zeros((p, p)), np.zeros((p, p)))  # fmt: skip
        if k0 > 0:
            for ln in range(W):
                _pack(state_in[ridx[ln]], False, ln, x, th, P, Pw, Psi, Pz, Qd)
        for k in range(k0, N):
            if k == save_at:
                for ln in range(n_real):
                    _pack(state_out[r0 + ln], True, ln, x, th, P, Pw, Psi, Pz, Qd)
            if k > 0:
                # --- time update: mean by RK4 substeps, [Φ | G | Γ] by its tangent-linear map
                u0 = from_runs(kind, u, ridx, k - 1, 0)
                u1 = from_runs(kind, u, ridx, k, 0)
                call_aux(model, th, prm, aux)  # θ is fixed over the period: once per step
                rk4_tl(model, x, u0, u1, linear_input, th, aux, prm, T, nsub, c, xp, Z, wrk)
                for i in range(n):
                    for j in range(n):
                        st(Phi, i, j, z_get(x, Zv, i, j))
                    for j in range(p):
                        st(G, i, j, z_get(x, Zv, i, n + j))
                if (k - 1) % qd_every == 0:
                    # Q_d by van Loan on the Jacobian at the step's start (the posterior); A,
                    # Fth, Fu hold zeros outside the structural entries, which fj rewrites
                    call_fj(model, x, u0, th, aux, prm, fq, A, Fth, Fu)
                    vanloan(A, Qc, T, scale, Qd, wvl)
                # measured-input noise through the discrete map's input derivatives:
                # Q += σ_u² (Γ₀Γ₀ᵀ + Γ₁Γ₁ᵀ) (Γ₁ = 0 for a zero-order hold)
                for i in range(n):
                    for j in range(n):
                        qt = ld(Qd, i, j)
                        if Ru > 0.0:
                            qt = qt + Ru * (
                                z_get(x, Zv, i, n + p) * z_get(x, Zv, j, n + p)
                                + z_get(x, Zv, i, n + p + 1) * z_get(x, Zv, j, n + p + 1)
                            )
                        st(Qt, i, j, qt)
                for i in range(n):
                    sv(x, i, lv(xp, i))
                if mode == MODE_JOINT:
                    # F_z = [[Φ, G], [0, I]], Q_z = blkdiag(Q, Q_w)
                    for i in range(nz):
                        for j in range(nz):
                            st(Fz, i, j, 0.0)
                    for i in range(n):
                        for j in range(n):
                            st(Fz, i, j, ld(Phi, i, j))
                        for j in range(p):
                            st(Fz, i, n + j, ld(G, i, j))
                    for j in range(p):
                        st(Fz, n + j, n + j, 1.0)
                    _mm(Fz, Pz, t_zz)
                    _abt(t_zz, Fz, t_zz2)
                    for i in range(nz):
                        for j in range(nz):
                            if i < n and j < n:
                                q_ij = ld(Qt, i, j)
                            elif i >= n and j >= n:
                                q_ij = bcm(Pz, Qw[i - n, j - n])
                            else:
                                q_ij = bcm(Pz, 0.0)
                            st(Pz, i, j, 0.5 * (ld(t_zz2, i, j) + ld(t_zz2, j, i)) + q_ij)
                else:
                    # parameter time update (random walk), state covariance, sensitivity
                    for i in range(p):
                        for j in range(p):
                            st(Pw, i, j, ld(Pw, i, j) + Qw[i, j])
                    mm_rows(Phi, P, t_nn)
                    _abt(t_nn, Phi, t_nn2)
                    for i in range(n):
                        for j in range(n):
                            st(P, i, j, 0.5 * (ld(t_nn2, i, j) + ld(t_nn2, j, i)) + ld(Qt, i, j))
                    if mode == MODE_DUAL:
                        # recurrent sensitivity Ψ⁻ = G + Φ Ψ (Wan & Nelson's dual EKF)
                        _mm(Phi, Psi, t_np)
                        for i in range(n):
                            for j in range(p):
                                st(Psi, i, j, ld(G, i, j) + ld(t_np, i, j))
                    else:
                        for i in range(n):
                            for j in range(p):
                                st(Gs, i, j, ld(G, i, j))
            # --- innovation (shared by both filters)
            for a in range(m):
                acc = from_runs(kind, y, ridx, k, a)
                for q in range(n):
                    acc = acc - H[a, q] * lv(x, q)
                sv(nu, a, acc)
                to_runs(acc, innov, r0, n_real, k, a)
            # HP = H P⁻ (m × n, or m × (n + p) for the joint filter); S = HP Hᵀ + R, P⁻Hᵀ = (HP)ᵀ
            if mode == MODE_JOINT:
                _mm(Hl, Pz, HPb)  # (m, n + p): the sum runs over H's n columns
            else:
                _mm(Hl, P, HPb)  # HPb[:, :n]
            for a in range(m):
                for b in range(m):
                    acc = bcm(S, R[a, b])
                    for j in range(n):
                        acc = acc + ld(HPb, a, j) * H[b, j]
                    st(S, a, b, acc)
            _inv_spd(S, Si, Lm)
            acc = bcv(x, 0.0)
            for a in range(m):
                for b in range(m):
                    acc = acc + lv(nu, a) * ld(Si, a, b) * lv(nu, b)
            to_runs(acc, nis, r0, n_real, k, 0)
            if mode == MODE_JOINT:
                _atb(HPb, Si, Kz)  # K = P⁻Hᵀ S⁻¹ = (HP)ᵀ S⁻¹
                for i in range(nz):
                    acc = bcv(x, 0.0)
                    for a in range(m):
                        acc = acc + ld(Kz, i, a) * lv(nu, a)
                    if i < n:
                        sv(x, i, lv(x, i) + acc)
                    else:
                        sv(th, i - n, lv(th, i - n) + acc)
                _joseph(Pz, Kz, Hz, Rl, t_zz, t_zz2, t_zz3, HPj)
            else:
                # parameter filter's linearisation C = H Ψ⁻ (recurrent) or H G (static)
                if mode == MODE_DUAL:
                    _mm(Hl, Psi, C)
                else:
                    _mm(Hl, Gs, C)
                # state update, Joseph form
                _atb(HPb, Si, Kx)  # K = P⁻Hᵀ S⁻¹ = (HP)ᵀ S⁻¹
                for i in range(n):
                    acc = bcv(x, 0.0)
                    for a in range(m):
                        acc = acc + ld(Kx, i, a) * lv(nu, a)
                    sv(x, i, lv(x, i) + acc)
                _joseph(P, Kx, Hl, Rl, t_nn, jn1, jn2, HPj)
                if p > 0:
                    # parameter update with R^e = S (prediction-error reading): S^w = C P^w Cᵀ + S
                    for a in range(m):
                        for b in range(m):
                            acc = ld(S, a, b)
                            for i in range(p):
                                for j in range(p):
                                    acc = acc + ld(C, a, i) * ld(Pw, i, j) * ld(C, b, j)
                            st(Sw, a, b, acc)
                    _inv_spd(Sw, Swi, Lm)
                    for i in range(p):
                        for a in range(m):
                            acc = bcv(x, 0.0)
                            for b in range(m):
                                for j in range(p):
                                    acc = acc + ld(Pw, i, j) * ld(C, b, j) * ld(Swi, b, a)
                            st(Kw, i, a, acc)
                    for i in range(p):
                        acc = bcv(x, 0.0)
                        for a in range(m):
                            acc = acc + ld(Kw, i, a) * lv(nu, a)
                        sv(th, i, lv(th, i) + acc)
                    _joseph(Pw, Kw, C, S, jp1, jp2, jp3, HPj)
                    if mode == MODE_DUAL:
                        # Ψ ← (I − K H) Ψ⁻ (the ∂K/∂θ·ν term is dropped, §A.4)
                        for i in range(n):
                            for j in range(p):
                                acc = ld(Psi, i, j)
                                for a in range(m):
                                    for q in range(n):
                                        acc = acc - ld(Kx, i, a) * H[a, q] * ld(Psi, q, j)
                                st(t_np, i, j, acc)
                        for i in range(n):
                            for j in range(p):
                                st(Psi, i, j, ld(t_np, i, j))
            # --- outputs of the real lanes
            for j in range(p):
                to_runs(lv(th, j), theta, r0, n_real, k, j)
                v = ld(Pz, n + j, n + j) if mode == MODE_JOINT else ld(Pw, j, j)
                to_runs(vsqrt(vmax(v, 0.0)), sig_th, r0, n_real, k, j)
            if store_x or use_truth:  # (a call with 18 array arguments costs: only if asked)
                truth_outputs(x, th, r0, k, mode, store_x, use_truth, P, Pw, Psi, Pz, truth_x,
                              truth_th, xpost, xsd, nees, nees_par, wt)  # fmt: skip
        if save_at == N:
            for ln in range(n_real):
                _pack(state_out[r0 + ln], True, ln, x, th, P, Pw, Psi, Pz, Qd)


def model_jacobians(
    model: DekfModel, x: np.ndarray, u: float, theta: np.ndarray, prm: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``f``, ``∂f/∂x`` (n, n), ``∂f/∂θ`` (n, p), ``∂f/∂u`` (n,) of ``model`` at one point.

    Parameters
    ----------
    model
        The declaration.
    x, u, theta, prm
        State ``(n,)``, input, normalised parameters ``(p,)`` and the packed ``prm`` vector.
    """
    n, p = model.n_states, model.n_params
    x = np.ascontiguousarray(x, dtype=np.float64)
    theta = np.ascontiguousarray(theta, dtype=np.float64)
    prm = np.ascontiguousarray(prm, dtype=np.float64)
    if x.shape != (n,) or theta.shape != (p,):
        raise ConfigError(
            f"dual-EKF model {model.name}: x must have shape ({n},) and theta ({p},), got "
            f"{x.shape} and {theta.shape}"
        )
    f, A, Fth, Fu = np.zeros(n), np.zeros((n, n)), np.zeros((n, p)), np.zeros(n)
    eval_fj(handle(model), x, float(u), theta, prm, np.zeros(max(model.n_aux, 1)), f, A, Fth, Fu)
    return f, A, Fth, Fu
