"""numba kernels of the dual EKF engine: tangent-linear RK4, van Loan, the batched filter loop.

Arrays and scalars only (numba's cache cannot hold function arguments); the model is selected by an
integer and evaluated by :mod:`ehafdi.estimators.dekf.models`. Call these through
:mod:`ehafdi.estimators.dekf.engine`, which validates shapes and dtypes. No ``fastmath``: every
number here feeds a threshold decision.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ehafdi.estimators.dekf._lanes import L, bc, ld, ldm, st, stm, vins
from ehafdi.estimators.dekf.models import model_beta, model_fj, model_fjs

MODE_DUAL, MODE_DUAL_STATIC, MODE_JOINT = 0, 1, 2


@njit(cache=True)
def _matmul(A, B, out):
    """out = A @ B for small dense matrices (no BLAS call overhead)."""
    n, k = A.shape
    m = B.shape[1]
    for i in range(n):
        for j in range(m):
            acc = 0.0
            for q in range(k):
                acc += A[i, q] * B[q, j]
            out[i, j] = acc


@njit(cache=True)
def _matmul_rows(A, B, out):
    """:func:`_matmul` row by row on lane vectors: ``out[i, :] = Σ_q A[i, q]·B[q, :]``.

    Each element is summed from 0.0 in ascending ``q``: the bits of :func:`_matmul`, without its
    chain of dependent adds (4× faster on 6 × 6). A masked load does not take its data from a
    store still in flight, so this pays where ``B`` was not written just before (van Loan's blocks,
    each made by the product before; ``Φ P⁻`` with P from the previous step's update).
    """
    n, k = A.shape
    m = B.shape[1]
    for j0 in range(0, m, L):
        cnt = min(L, m - j0)
        for i in range(n):
            acc = bc(0.0)
            for q in range(k):
                acc = acc + A[i, q] * ldm(B, q, j0, cnt)
            stm(out, i, j0, cnt, acc)


# Shared loops as small functions: each call site is one statement for numba to type and lower
# (compile time), with the same summation order as the loop it replaces (same bits).
@njit(cache=True)
def _abt(A, B, out):
    """out = A @ Bᵀ over out's shape (the sum runs over A's columns)."""
    k = A.shape[1]
    for i in range(out.shape[0]):
        for j in range(out.shape[1]):
            acc = 0.0
            for q in range(k):
                acc += A[i, q] * B[j, q]
            out[i, j] = acc


@njit(cache=True)
def _atb(A, B, out):
    """out = Aᵀ @ B over out's shape (the sum runs over A's rows)."""
    k = A.shape[0]
    for i in range(out.shape[0]):
        for j in range(out.shape[1]):
            acc = 0.0
            for q in range(k):
                acc += A[q, i] * B[q, j]
            out[i, j] = acc


@njit(cache=True)
def _dk_rows(Zin, A, Fth, Fu, du0, du1, wt, n, p, c, nv, dK, dKsum):
    """One RK4 stage of :func:`rk4_tl`'s tangent-linear map, row by row on lane vectors.

    ``dK = A·Zin + [0 | ∂f/∂θ | ∂f/∂u·du0 | ∂f/∂u·du1]`` and ``dKsum += wt·dK``, with ``Zin``,
    ``dK``, ``dKsum`` in the (n, nv, L) layout and ``c`` real columns. A's zero entries are
    skipped, as an element loop would; the extra columns are inserted into one vector and added to
    the finished sum (+0.0 in the other columns: the sum starts at +0.0 and is never −0.0, so
    adding +0.0 leaves it as it is). Scalar stores into a row that is then loaded as a vector
    would wait for the stores to reach the cache: nothing here does that.
    """
    for i in range(n):
        for v in range(nv):
            acc = bc(0.0)
            for q in range(n):
                aiq = A[i, q]
                if aiq != 0.0:
                    acc = acc + aiq * ld(Zin, q, v)
            ex = bc(0.0)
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
            st(dK, i, v, acc)
            st(dKsum, i, v, ld(dKsum, i, v) + wt * acc)


@njit(cache=True)
def rk4_tl(model, x, u0, u1, linear_input, th, prm, T, nsub, c, xo, Z, w):
    """One filter period of classical RK4 with ``nsub`` substeps, and its exact tangent-linear map.

    ``xo`` (n,) receives the mean at the end of the period; ``Z`` (n, nv, L), read as the (n, nv·L)
    matrix ``Z.reshape((n, -1))``, receives in its first ``c`` columns ``[Φ | G | Γ₀ | Γ₁] =
    ∂xo/∂[x, θ, u0, u1]`` (with ``c = n + p``, only ``[Φ | G]``), the derivative of this discrete
    map itself (so the covariance transition is consistent with the mean,
    estimation-and-semantics.md §A.7 rule 1). The input is held at ``u0`` (zero-order hold) or, with
    ``linear_input``, interpolated from ``u0`` to ``u1``. ``w`` is a :func:`rk4_work` tuple.

    The rows of ``Z`` and of its stage derivatives are processed as lane vectors of ``L`` columns
    (padding columns hold zeros and are never read): every element gets the operations of an
    element loop, in the same order.
    """
    xs, kacc, ksum, f, Fu, A, Fth, Zs, dK, dKsum, Id = w
    n = x.shape[0]
    p = th.shape[0]
    nv = Z.shape[1]
    h = T / nsub
    beta = model_beta(model, th, prm)  # θ is fixed over the period: one exp, not one per stage
    for i in range(n):  # the model writes only its structural Jacobian entries (model_fjs)
        Fu[i] = 0.0
        for j in range(n):
            A[i, j] = 0.0
        for j in range(p):
            Fth[i, j] = 0.0
    for i in range(n):
        xo[i] = x[i]
        for v in range(nv):
            st(Z, i, v, ld(Id, i, v))
    for sub in range(nsub):
        for i in range(n):
            ksum[i] = 0.0
            for v in range(nv):
                st(dKsum, i, v, 0.0)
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
                xs[i] = xo[i] + a * kacc[i]
            if stage > 0:
                for i in range(n):
                    for v in range(nv):
                        st(Zs, i, v, ld(Z, i, v) + a * ld(dK, i, v))
            model_fjs(model, xs, u, th, beta, prm, f, A, Fth, Fu)
            for i in range(n):
                kacc[i] = f[i]
                ksum[i] += wt * f[i]
            if stage == 0:
                _dk_rows(Z, A, Fth, Fu, du0, du1, wt, n, p, c, nv, dK, dKsum)
            else:
                _dk_rows(Zs, A, Fth, Fu, du0, du1, wt, n, p, c, nv, dK, dKsum)
        for i in range(n):
            xo[i] += h / 6.0 * ksum[i]
            for v in range(nv):
                st(Z, i, v, ld(Z, i, v) + h / 6.0 * ld(dKsum, i, v))


@njit(cache=True)
def rk4_work(n, p, c):
    """Scratch arrays for :func:`rk4_tl` with ``c`` columns of ``Z``."""
    nv = (c + L - 1) // L
    Id = np.zeros((n, nv, L))  # the identity, in Z's layout
    Id2 = Id.reshape((n, nv * L))
    for i in range(n):
        Id2[i, i] = 1.0
    return (
        np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n), np.zeros((n, n)),
        np.zeros((n, p)), np.zeros((n, nv, L)), np.zeros((n, nv, L)), np.zeros((n, nv, L)), Id,
    )  # fmt: skip


@njit(cache=True)
def vanloan(A, Qc, T, scale, Qd, w):
    """Discrete process noise ``Qd = ∫₀ᵀ e^{As} Qc e^{Aᵀs} ds`` by van Loan's block exponential.

    ``expm([[A, Qc], [0, −Aᵀ]]·T) = [[Φ, E₁₂], [0, ·]]`` and ``Qd = E₁₂ Φᵀ`` (van Loan 1978). The
    exponential is evaluated on the diagonally scaled system ``S⁻¹AS`` (``scale`` = diag S, a
    balancing of the model's Jacobian) by a degree-8 Taylor polynomial after scaling ``T`` by
    ``2^-s`` until the block norm is ≤ 1/2 (truncation ≤ 0.5⁹/9! ≈ 5e-9 relative), then ``s`` squarings,
    all in n×n blocks of the upper block-triangular matrix. ``w``: scratch (≥ 9n, n).
    """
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
    nrm = 0.0
    for i in range(n):
        r1 = 0.0
        r2 = 0.0
        for j in range(n):
            X[i, j] = A[i, j] * scale[j] / scale[i] * T
            Y[i, j] = Qc[i, j] / (scale[i] * scale[j]) * T
            Zb[i, j] = -A[j, i] * scale[i] / scale[j] * T
            r1 += abs(X[i, j]) + abs(Y[i, j])
            r2 += abs(Zb[i, j])
        nrm = max(nrm, r1, r2)
    s = 0
    if nrm > 0.5:
        s = int(math.ceil(math.log2(nrm / 0.5)))  # noqa: RUF046 (numba typing)
    f = 0.5**s
    for i in range(n):
        for j in range(n):
            X[i, j] *= f
            Y[i, j] *= f
            Zb[i, j] *= f
    # Horner: E ← I + M E / k, k = 8 … 1, with M E = [[X e1, X e2 + Y e3], [0, Zb e3]]
    for i in range(n):
        for j in range(n):
            e1[i, j] = 1.0 if i == j else 0.0
            e2[i, j] = 0.0
            e3[i, j] = e1[i, j]
    for k in range(8, 0, -1):
        _matmul_rows(X, e1, t1)
        _matmul_rows(X, e2, t2)
        _matmul_rows(Y, e3, t3)
        for i in range(n):
            for j in range(n):
                t2[i, j] += t3[i, j]
        _matmul_rows(Zb, e3, t3)
        inv = 1.0 / k
        for i in range(n):
            for j in range(n):
                d = 1.0 if i == j else 0.0
                e1[i, j] = d + t1[i, j] * inv
                e2[i, j] = t2[i, j] * inv
                e3[i, j] = d + t3[i, j] * inv
    # squarings: [[e1, e2], [0, e3]]² = [[e1², e1 e2 + e2 e3], [0, e3²]]
    for _ in range(s):
        _matmul_rows(e1, e2, t1)
        _matmul_rows(e2, e3, t2)
        for i in range(n):
            for j in range(n):
                t1[i, j] += t2[i, j]
        _matmul_rows(e1, e1, t2)
        _matmul_rows(e3, e3, t3)
        for i in range(n):
            for j in range(n):
                e2[i, j] = t1[i, j]
                e1[i, j] = t2[i, j]
                e3[i, j] = t3[i, j]
    # Qd' = e2 e1ᵀ (scaled), then Qd = S Qd' S, symmetrised
    _abt(e2, e1, t1)
    for i in range(n):
        for j in range(n):
            Qd[i, j] = 0.5 * (t1[i, j] + t1[j, i]) * scale[i] * scale[j]


@njit(cache=True)
def _chol(A, L):
    """Cholesky factor L (lower) of the SPD matrix A; returns False if A is not positive definite."""
    n = A.shape[0]
    for i in range(n):
        for j in range(i + 1):
            acc = A[i, j]
            for q in range(j):
                acc -= L[i, q] * L[j, q]
            if i == j:
                if not acc > 0.0:
                    return False
                L[i, i] = math.sqrt(acc)
            else:
                L[i, j] = acc / L[j, j]
        for j in range(i + 1, n):
            L[i, j] = 0.0
    return True


@njit(cache=True)
def _inv_spd(A, out, L):
    """out = A⁻¹ for a small SPD matrix via Cholesky; NaN-filled if A is not positive definite."""
    n = A.shape[0]
    if not _chol(A, L):
        for i in range(n):
            for j in range(n):
                out[i, j] = np.nan
        return
    for col in range(n):
        # solve L y = e_col, then Lᵀ z = y
        for i in range(n):
            acc = 1.0 if i == col else 0.0
            for q in range(i):
                acc -= L[i, q] * out[q, col]
            out[i, col] = acc / L[i, i]
        for i in range(n - 1, -1, -1):
            acc = out[i, col]
            for q in range(i + 1, n):
                acc -= L[q, i] * out[q, col]
            out[i, col] = acc / L[i, i]


@njit(cache=True)
def _quad_inv(A, e, L, tmp):
    """eᵀ A⁻¹ e for SPD A (Cholesky); NaN if A is not positive definite."""
    n = A.shape[0]
    if not _chol(A, L):
        return np.nan
    acc2 = 0.0
    for i in range(n):
        acc = e[i]
        for q in range(i):
            acc -= L[i, q] * tmp[q]
        tmp[i] = acc / L[i, i]
        acc2 += tmp[i] * tmp[i]
    return acc2


@njit(cache=True)
def _joseph(P, K, H, R, tmpA, tmpB, W):
    """P ← (I − K H) P (I − K H)ᵀ + K R Kᵀ (Joseph form: stays symmetric positive definite).

    The product is formed with H's low rank: T = P − K(HP), then T − (THᵀ)Kᵀ (m ≤ n).
    ``tmpA``, ``tmpB``, ``W``: n × n scratch (no slice of ``W``: a view costs a reference count).
    """
    n = P.shape[0]
    m = H.shape[0]
    for a in range(m):
        for j in range(n):
            acc = 0.0
            for q in range(n):
                acc += H[a, q] * P[q, j]
            W[a, j] = acc  # H P, in W's first m rows
    for i in range(n):
        for j in range(n):
            acc = P[i, j]
            for a in range(m):
                acc -= K[i, a] * W[a, j]
            tmpA[i, j] = acc  # (I − KH) P
    for i in range(n):
        for a in range(m):
            acc = 0.0
            for q in range(n):
                acc += tmpA[i, q] * H[a, q]
            tmpB[i, a] = acc  # (I − KH) P Hᵀ
            acc = 0.0
            for b in range(m):
                acc += K[i, b] * R[b, a]
            W[i, a] = acc  # K R (HP is no longer needed)
    for i in range(n):
        for j in range(n):
            acc = tmpA[i, j]
            for a in range(m):
                acc += (W[i, a] - tmpB[i, a]) * K[j, a]
            P[i, j] = acc
    for i in range(n):
        for j in range(i + 1, n):
            v = 0.5 * (P[i, j] + P[j, i])
            P[i, j] = v
            P[j, i] = v


@njit(cache=True)
def _pack(v, store, x, th, P, Pw, Psi, Pz, Qd):
    """Copy the filter state into ``v`` (``store``) or out of it: x, θ, P, P^w, Ψ, P_z, Q_d."""
    o = 0
    for arr in (x, th):
        for i in range(arr.shape[0]):
            if store:
                v[o] = arr[i]
            else:
                arr[i] = v[o]
            o += 1
    for arr in (P, Pw, Psi, Pz, Qd):
        for i in range(arr.shape[0]):
            for j in range(arr.shape[1]):
                if store:
                    v[o] = arr[i, j]
                else:
                    arr[i, j] = v[o]
                o += 1


@njit(cache=True, nogil=True)
def dekf_runs(
    first,
    stride,
    model,
    prm,
    H,
    R,
    Qc,
    Ru,
    x0,
    P0,
    th0,
    Pw0,
    Qw,
    y,
    u,
    T,
    nsub,
    linear_input,
    mode,
    qd_every,
    scale,
    truth_x,
    truth_th,
    use_truth,
    store_x,
    innov,
    nis,
    theta,
    sig_th,
    xpost,
    xsd,
    nees,
    nees_par,
    k0,
    state_in,
    save_at,
    state_out,
):
    """Run the dual (or joint) EKF over runs ``first, first + stride, …`` of a batch.

    The GIL is released (``nogil``): the engine runs one call per thread with ``stride`` = the
    number of threads. Runs are independent, so a run's bits do not depend on the split. (No
    ``parallel=True``: a parfor around this body tripled its compile time.)

    Shapes: ``y`` (runs, N, m) measurements, ``u`` (runs, N) input samples; ``H`` (m, n), ``R``
    (m, m), ``Qc`` (n, n) continuous process noise density, ``Ru`` input-noise variance; ``x0``
    (n,), ``P0`` (n, n), ``th0`` (p,), ``Pw0``/``Qw`` (p, p). Outputs (written): ``innov``
    (runs, N, m) prior innovations, ``nis`` (runs, N), ``theta``/``sig_th`` (runs, N, p) posterior
    parameters and their σ, ``xpost``/``xsd`` (runs, N or 1, n) posterior states and σ, ``nees``/``nees_par`` (runs, N) against
    ``truth_x`` (runs, N, n) and ``truth_th`` (runs, N, p) when ``use_truth``.

    Checkpoints: with ``k0 > 0`` each run starts at sample ``k0`` from ``state_in[r]`` (the
    filter as it was after sample ``k0 − 1``) and the outputs before ``k0`` are left untouched;
    with ``0 ≤ save_at ≤ N`` the filter after sample ``save_at − 1`` is written to
    ``state_out[r]``. Both hold the ``engine.state_size(n, p)`` numbers packed by :func:`_pack`
    (x, θ, P, P^w, Ψ, P_z, Q_d: everything the next step reads), so a resumed run gives the bits
    of an uninterrupted one.
    """
    for r in range(first, y.shape[0], stride):
        N, m = y.shape[1], y.shape[2]
        n = x0.shape[0]
        p = th0.shape[0]
        nz = n + p
        x = x0.copy()
        xp = np.zeros(n)
        th = th0.copy()
        P = P0.copy()
        Pw = Pw0.copy()
        Psi = np.zeros((n, p))
        Pz = np.zeros((nz, nz))
        # element loops, not slice assignments: numba compiles a shape-mismatch error path per
        # array-to-slice copy (~0.7 s each)
        for i in range(n):
            for j in range(n):
                Pz[i, j] = P0[i, j]
        for i in range(p):
            for j in range(p):
                Pz[n + i, n + j] = Pw0[i, j]
        # the input columns Γ₀, Γ₁ are only propagated when the input is noisy
        c = n + p + 2 if Ru > 0.0 else n + p
        Z3 = np.zeros((n, (c + L - 1) // L, L))  # rk4_tl's layout: rows of lane vectors
        Z = Z3.reshape((n, Z3.shape[1] * L))
        wrk = rk4_work(n, p, c)
        wvl = np.zeros((9 * n, n))
        A = np.zeros((n, n))
        Fth = np.zeros((n, p))
        Fu = np.zeros(n)
        fq = np.zeros(n)
        Qd = np.zeros((n, n))
        Qt = np.zeros((n, n))
        Phi = np.zeros((n, n))
        G = np.zeros((n, p))
        Gs = np.zeros((n, p))
        t_nn = np.zeros((n, n))
        t_nn2 = np.zeros((n, n))
        t_nn3 = np.zeros((n, n))
        t_np = np.zeros((n, p))
        Fz = np.zeros((nz, nz))
        t_zz = np.zeros((nz, nz))
        t_zz2 = np.zeros((nz, nz))
        t_zz3 = np.zeros((nz, nz))
        Hz = np.zeros((m, nz))
        for a in range(m):
            for j in range(n):
                Hz[a, j] = H[a, j]
        Kz = np.zeros((nz, m))
        nu = np.zeros(m)
        HPb = np.zeros((m, nz))
        qq = max(p, m)  # the parameter Joseph update needs m ≤ its scratch size
        jp1 = np.zeros((qq, qq))
        jp2 = np.zeros((qq, qq))
        jp3 = np.zeros((qq, qq))
        S = np.zeros((m, m))
        Si = np.zeros((m, m))
        Lm = np.zeros((m, m))
        Kx = np.zeros((n, m))
        C = np.zeros((m, p))
        Sw = np.zeros((m, m))
        Swi = np.zeros((m, m))
        Kw = np.zeros((p, m))
        t_pp = np.zeros((p, p))
        Lp = np.zeros((p, p))
        Ln = np.zeros((n, n))
        tmpn = np.zeros(n)
        tmpp = np.zeros(p)
        e = np.zeros(n)
        eth = np.zeros(p)
        Ptot = np.zeros((n, n))
        if k0 > 0:
            _pack(state_in[r], False, x, th, P, Pw, Psi, Pz, Qd)
        for k in range(k0, N):
            if k == save_at:
                _pack(state_out[r], True, x, th, P, Pw, Psi, Pz, Qd)
            if k > 0:
                # --- time update: mean by RK4 substeps, [Φ | G | Γ] by its tangent-linear map
                rk4_tl(
                    model, x, u[r, k - 1], u[r, k], linear_input, th, prm, T, nsub, c, xp, Z3, wrk
                )
                for i in range(n):
                    for j in range(n):
                        Phi[i, j] = Z[i, j]
                    for j in range(p):
                        G[i, j] = Z[i, n + j]
                if (k - 1) % qd_every == 0:
                    # Q_d by van Loan on the Jacobian at the step's start (the posterior)
                    # model_fj, not model_jac: one model kernel to compile (f is unused)
                    model_fj(model, x, u[r, k - 1], th, prm, fq, A, Fth, Fu)
                    vanloan(A, Qc, T, scale, Qd, wvl)
                # measured-input noise through the discrete map's input derivatives:
                # Q += σ_u² (Γ₀Γ₀ᵀ + Γ₁Γ₁ᵀ) (Γ₁ = 0 for a zero-order hold)
                for i in range(n):
                    for j in range(n):
                        Qt[i, j] = Qd[i, j]
                        if Ru > 0.0:
                            Qt[i, j] += Ru * (
                                Z[i, n + p] * Z[j, n + p] + Z[i, n + p + 1] * Z[j, n + p + 1]
                            )
                for i in range(n):
                    x[i] = xp[i]
                if mode == MODE_JOINT:
                    # F_z = [[Φ, G], [0, I]], Q_z = blkdiag(Q, Q_w)
                    for i in range(nz):
                        for j in range(nz):
                            Fz[i, j] = 0.0
                    for i in range(n):
                        for j in range(n):
                            Fz[i, j] = Phi[i, j]
                        for j in range(p):
                            Fz[i, n + j] = G[i, j]
                    for j in range(p):
                        Fz[n + j, n + j] = 1.0
                    _matmul(Fz, Pz, t_zz)
                    _abt(t_zz, Fz, t_zz2)
                    for i in range(nz):
                        for j in range(nz):
                            if i < n and j < n:
                                q_ij = Qt[i, j]
                            elif i >= n and j >= n:
                                q_ij = Qw[i - n, j - n]
                            else:
                                q_ij = 0.0
                            Pz[i, j] = 0.5 * (t_zz2[i, j] + t_zz2[j, i]) + q_ij
                else:
                    # parameter time update (random walk), state covariance, sensitivity
                    for i in range(p):
                        for j in range(p):
                            Pw[i, j] += Qw[i, j]
                    _matmul_rows(Phi, P, t_nn)
                    _abt(t_nn, Phi, t_nn2)
                    for i in range(n):
                        for j in range(n):
                            P[i, j] = 0.5 * (t_nn2[i, j] + t_nn2[j, i]) + Qt[i, j]
                    if mode == MODE_DUAL:
                        # recurrent sensitivity Ψ⁻ = G + Φ Ψ (Wan & Nelson's dual EKF)
                        _matmul(Phi, Psi, t_np)
                        for i in range(n):
                            for j in range(p):
                                Psi[i, j] = G[i, j] + t_np[i, j]
                    else:
                        for i in range(n):
                            for j in range(p):
                                Gs[i, j] = G[i, j]
            # --- innovation (shared by both filters)
            for a in range(m):
                acc = y[r, k, a]
                for q in range(n):
                    acc -= H[a, q] * x[q]
                nu[a] = acc
                innov[r, k, a] = acc
            # HP = H P⁻ (m × n, or m × (n + p) for the joint filter); S = HP Hᵀ + R, P⁻Hᵀ = (HP)ᵀ
            if mode == MODE_JOINT:
                _matmul(H, Pz, HPb)  # (m, n + p): the sum runs over H's n columns
            else:
                _matmul(H, P, HPb)  # HPb[:, :n]
            for a in range(m):
                for b in range(m):
                    acc = R[a, b]
                    for j in range(n):
                        acc += HPb[a, j] * H[b, j]
                    S[a, b] = acc
            _inv_spd(S, Si, Lm)
            acc = 0.0
            for a in range(m):
                for b in range(m):
                    acc += nu[a] * Si[a, b] * nu[b]
            nis[r, k] = acc
            if mode == MODE_JOINT:
                _atb(HPb, Si, Kz)  # K = P⁻Hᵀ S⁻¹ = (HP)ᵀ S⁻¹
                for i in range(nz):
                    acc = 0.0
                    for a in range(m):
                        acc += Kz[i, a] * nu[a]
                    if i < n:
                        x[i] += acc
                    else:
                        th[i - n] += acc
                _joseph(Pz, Kz, Hz, R, t_zz, t_zz2, t_zz3)
            else:
                # parameter filter's linearisation C = H Ψ⁻ (recurrent) or H G (static)
                if mode == MODE_DUAL:
                    _matmul(H, Psi, C)
                else:
                    _matmul(H, Gs, C)
                # state update, Joseph form
                _atb(HPb, Si, Kx)  # K = P⁻Hᵀ S⁻¹ = (HP)ᵀ S⁻¹
                for i in range(n):
                    acc = 0.0
                    for a in range(m):
                        acc += Kx[i, a] * nu[a]
                    x[i] += acc
                _joseph(P, Kx, H, R, t_nn, t_nn2, t_nn3)
                if p > 0:
                    # parameter update with R^e = S (prediction-error reading): S^w = C P^w Cᵀ + S
                    for a in range(m):
                        for b in range(m):
                            acc = S[a, b]
                            for i in range(p):
                                for j in range(p):
                                    acc += C[a, i] * Pw[i, j] * C[b, j]
                            Sw[a, b] = acc
                    _inv_spd(Sw, Swi, Lm)
                    for i in range(p):
                        for a in range(m):
                            acc = 0.0
                            for b in range(m):
                                for j in range(p):
                                    acc += Pw[i, j] * C[b, j] * Swi[b, a]
                            Kw[i, a] = acc
                    for i in range(p):
                        acc = 0.0
                        for a in range(m):
                            acc += Kw[i, a] * nu[a]
                        th[i] += acc
                    _joseph(Pw, Kw, C, S, jp1, jp2, jp3)
                    if mode == MODE_DUAL:
                        # Ψ ← (I − K H) Ψ⁻ (the ∂K/∂θ·ν term is dropped, §A.4)
                        for i in range(n):
                            for j in range(p):
                                acc = Psi[i, j]
                                for a in range(m):
                                    for q in range(n):
                                        acc -= Kx[i, a] * H[a, q] * Psi[q, j]
                                t_np[i, j] = acc
                        for i in range(n):
                            for j in range(p):
                                Psi[i, j] = t_np[i, j]
            # --- outputs
            for j in range(p):
                theta[r, k, j] = th[j]
                v = Pz[n + j, n + j] if mode == MODE_JOINT else Pw[j, j]
                sig_th[r, k, j] = math.sqrt(max(v, 0.0))
            if store_x or use_truth:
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
                nees[r, k] = _quad_inv(Ptot, e, Ln, tmpn)
                if p > 0:
                    for j in range(p):
                        eth[j] = th[j] - truth_th[r, k, j]
                    if mode == MODE_JOINT:
                        for i in range(p):
                            for j in range(p):
                                t_pp[i, j] = Pz[n + i, n + j]
                        nees_par[r, k] = _quad_inv(t_pp, eth, Lp, tmpp)
                    else:
                        nees_par[r, k] = _quad_inv(Pw, eth, Lp, tmpp)
        if save_at == N:
            _pack(state_out[r], True, x, th, P, Pw, Psi, Pz, Qd)
