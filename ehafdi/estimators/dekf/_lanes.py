"""The dual EKF over ``L`` runs at once in SIMD lanes, bit-identical to :func:`._kernels.dekf_runs`.

Every per-run scalar, vector and matrix of the scalar kernel gets a trailing lane axis of size
:data:`L` (structure of arrays: ``P`` is ``(n, n, L)``), and every operation of the scalar kernel is
done on a whole lane vector at once. LLVM does not vectorise such lane loops by itself here: it
cannot prove that numba's arrays do not overlap, so the loads of one lane cannot move above the
store of the previous one. The kernel therefore works on explicit vector values: :data:`F8` is a
numba type lowered to LLVM's ``<L x double>``, with ``+ − × ÷``, comparisons, ``sqrt``, ``abs`` and
selects, loaded from and stored to a lane array by :func:`ld`/:func:`st` (``a[i, j, :]``) and
:func:`lv`/:func:`sv` (``a[i, :]``).

Bits: each lane performs exactly the scalar kernel's IEEE operations in its order (no fastmath, so
no FMA contraction or reassociation; vector and scalar ``+ − × ÷ √`` round the same). The scalar
code's data-dependent branches become per-lane selects: ``rk4_tl``'s skip of a zero Jacobian
entry keeps the lane's old value, van Loan's squaring count differs per lane (loop to the largest,
keep a lane's blocks once it has done its own), a failed Cholesky gives that lane NaN. The model's
transcendental terms (exp, log1p, tanh) are evaluated lane by lane with the same libm calls and
the same guards as :func:`.models.model_fj` (without SVML, LLVM would call the scalar libm anyway).
A run's bits therefore do not depend on its lane-mates, its lane or the batch split; a partial
last group is padded with copies of a real run, whose outputs are discarded.

Call through :func:`ehafdi.estimators.dekf.engine.run_filter`, which validates the arrays. The
truth (NEES) and stored-state outputs are not computed here: the engine runs the scalar kernel
for them (test and tuning paths only).
"""

from __future__ import annotations

import math
import operator

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.core.typing.templates import AbstractTemplate, infer_global, signature
from numba.extending import intrinsic, lower_builtin, register_model
from numba.extending import models as nb_models

from ehafdi.estimators.dekf.models import (
    _A,
    _B,
    _BNOM,
    _C2G,
    _CO,
    _DZ,
    _EPSDZ,
    _EPSSGN,
    _FLOOR,
    _KI,
    _KNOM,
    _KP,
    _KPFB,
    _KV,
    _LT,
    _M,
    _PS,
    _RKS,
    _V,
    _WV,
    G_KGF,
    SEAL,
)

__all__ = ["L", "dekf_lanes"]

# lanes per group: one AVX-512 register of float64 (two AVX2 registers elsewhere)
L = 8
MODE_DUAL, MODE_DUAL_STATIC, MODE_JOINT = 0, 1, 2

# --- a float64 lane vector as a numba type ------------------------------------------------------

_VT = ir.VectorType(ir.DoubleType(), L)
_MT = ir.VectorType(ir.IntType(1), L)


class _F8Type(types.Type):
    def __init__(self) -> None:
        super().__init__(name=f"f64x{L}")


class _M8Type(types.Type):
    def __init__(self) -> None:
        super().__init__(name=f"b1x{L}")


F8 = _F8Type()  # L float64 lanes
M8 = _M8Type()  # L booleans (a comparison's result)


@register_model(_F8Type)
class _F8Model(nb_models.PrimitiveModel):
    def __init__(self, dmm, fe_type):
        super().__init__(dmm, fe_type, _VT)


@register_model(_M8Type)
class _M8Model(nb_models.PrimitiveModel):
    def __init__(self, dmm, fe_type):
        super().__init__(dmm, fe_type, _MT)


def _splat(builder, v):
    t = builder.insert_element(ir.Constant(_VT, ir.Undefined), v, ir.Constant(ir.IntType(32), 0))
    zeros = ir.Constant(ir.VectorType(ir.IntType(32), L), [0] * L)
    return builder.shuffle_vector(t, ir.Constant(_VT, ir.Undefined), zeros)


def _vec(context, builder, ty, v):
    """A lane vector from an F8 or a scalar (broadcast: every lane gets the scalar's bits)."""
    if ty is F8:
        return v
    return _splat(builder, context.cast(builder, v, ty, types.float64))


def _vec_operands(args) -> bool:
    return (
        len(args) == 2
        and F8 in args
        and all(a is F8 or isinstance(a, (types.Float, types.Integer)) for a in args)
    )


def _register_binary(op, build, result) -> None:
    class _Template(AbstractTemplate):
        def generic(self, args, kws):
            if _vec_operands(args):
                return signature(result, *args)

    infer_global(op)(_Template)

    def impl(context, builder, sig, args):
        a, b = (_vec(context, builder, t, v) for t, v in zip(sig.args, args, strict=True))
        return build(builder, a, b)

    for tys in ((_F8Type, _F8Type), (_F8Type, types.Number), (types.Number, _F8Type)):
        lower_builtin(op, *tys)(impl)


for _op, _name in ((operator.add, "fadd"), (operator.sub, "fsub"), (operator.mul, "fmul"),
                   (operator.truediv, "fdiv")):  # fmt: skip
    _register_binary(_op, lambda b, x, y, _n=_name: getattr(b, _n)(x, y), F8)
# numba's float comparisons: ordered, except != (unordered: NaN != 0 is true)
for _op, _c in ((operator.gt, ">"), (operator.lt, "<"), (operator.ge, ">="), (operator.le, "<=")):
    _register_binary(_op, lambda b, x, y, _c=_c: b.fcmp_ordered(_c, x, y), M8)
_register_binary(operator.ne, lambda b, x, y: b.fcmp_unordered("!=", x, y), M8)


class _NegTemplate(AbstractTemplate):
    def generic(self, args, kws):
        if len(args) == 1 and args[0] is F8:
            return signature(F8, F8)


infer_global(operator.neg)(_NegTemplate)


@lower_builtin(operator.neg, _F8Type)
def _neg_impl(context, builder, sig, args):
    # numba negates a float as −0.0 − x (exact, signed zeros kept)
    return builder.fsub(ir.Constant(_VT, [-0.0] * L), args[0])


def _lane_ptr(context, builder, aryty, ary, idx_tys, idx):
    arr = context.make_array(aryty)(context, builder, ary)
    inds = [context.cast(builder, v, t, types.intp) for t, v in zip(idx_tys, idx, strict=True)]
    inds.append(ir.Constant(ir.IntType(64), 0))
    ptr = cgutils.get_item_pointer(context, builder, aryty, arr, inds, wraparound=False)
    return builder.bitcast(ptr, _VT.as_pointer())


@intrinsic
def ld(typingctx, arr, i, j):
    """``a[i, j, :]`` of a C-contiguous ``(·, ·, L)`` float64 array as a lane vector."""

    def codegen(context, builder, sig, args):
        return builder.load(_lane_ptr(context, builder, sig.args[0], args[0], sig.args[1:],
                                      args[1:]), align=8)  # fmt: skip

    return signature(F8, arr, i, j), codegen


@intrinsic
def lv(typingctx, arr, i):
    """``a[i, :]`` of a C-contiguous ``(·, L)`` float64 array as a lane vector."""

    def codegen(context, builder, sig, args):
        return builder.load(_lane_ptr(context, builder, sig.args[0], args[0], sig.args[1:],
                                      args[1:]), align=8)  # fmt: skip

    return signature(F8, arr, i), codegen


@intrinsic
def st(typingctx, arr, i, j, v):
    """``a[i, j, :] = v``."""

    def codegen(context, builder, sig, args):
        ptr = _lane_ptr(context, builder, sig.args[0], args[0], sig.args[1:3], args[1:3])
        builder.store(_vec(context, builder, sig.args[3], args[3]), ptr, align=8)
        return context.get_dummy_value()

    return signature(types.none, arr, i, j, v), codegen


@intrinsic
def sv(typingctx, arr, i, v):
    """``a[i, :] = v``."""

    def codegen(context, builder, sig, args):
        ptr = _lane_ptr(context, builder, sig.args[0], args[0], sig.args[1:2], args[1:2])
        builder.store(_vec(context, builder, sig.args[2], args[2]), ptr, align=8)
        return context.get_dummy_value()

    return signature(types.none, arr, i, v), codegen


@intrinsic
def bc(typingctx, x):
    """The scalar ``x`` in every lane."""

    def codegen(context, builder, sig, args):
        return _vec(context, builder, sig.args[0], args[0])

    return signature(F8, x), codegen


@intrinsic
def sel(typingctx, m, a, b):
    """Lane-wise ``a if m else b``."""

    def codegen(context, builder, sig, args):
        return builder.select(args[0], _vec(context, builder, sig.args[1], args[1]),
                              _vec(context, builder, sig.args[2], args[2]))  # fmt: skip

    return signature(F8, m, a, b), codegen


def _unary_llvm(name):
    def codegen(context, builder, sig, args):
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(_VT, [_VT]), name)
        return builder.call(fn, [args[0]])

    return codegen


@intrinsic
def vsqrt(typingctx, a):
    """Lane-wise √ (correctly rounded, as the scalar ``math.sqrt``)."""
    return signature(F8, a), _unary_llvm(f"llvm.sqrt.v{L}f64")


@intrinsic
def vabs(typingctx, a):
    """Lane-wise ``abs`` (clears the sign bit, as the scalar ``abs``)."""
    return signature(F8, a), _unary_llvm(f"llvm.fabs.v{L}f64")


@intrinsic
def vany(typingctx, m):
    """True if any lane of the mask is set."""

    def codegen(context, builder, sig, args):
        bits = builder.bitcast(args[0], ir.IntType(L))
        return builder.icmp_unsigned("!=", bits, ir.Constant(ir.IntType(L), 0))

    return signature(types.boolean, m), codegen


# --- masked row access: a run of up to L elements of one row of a plain 2-D array ---------------
# (the scalar kernel's small matrix products work on whole rows with these; lanes past ``cnt``
# are neither read nor written, so a short row of an (n, n) array needs no padding)

_I32 = ir.IntType(32)


def _row_ptr_mask(context, builder, sig, args):
    arr = context.make_array(sig.args[0])(context, builder, args[0])
    inds = [context.cast(builder, v, t, types.intp) for t, v in zip(sig.args[1:3], args[1:3],
                                                                    strict=True)]  # fmt: skip
    ptr = cgutils.get_item_pointer(context, builder, sig.args[0], arr, inds, wraparound=False)
    cnt = builder.trunc(context.cast(builder, args[3], sig.args[3], types.int64), _I32)
    vi32 = ir.VectorType(_I32, L)
    splat = builder.insert_element(ir.Constant(vi32, ir.Undefined), cnt, ir.Constant(_I32, 0))
    splat = builder.shuffle_vector(splat, ir.Constant(vi32, ir.Undefined),
                                   ir.Constant(vi32, [0] * L))  # fmt: skip
    return ptr, builder.icmp_signed("<", ir.Constant(vi32, list(range(L))), splat)


@intrinsic
def ldm(typingctx, arr, i, j, cnt):
    """``a[i, j : j + cnt]`` of a 2-D float64 array as a lane vector (``cnt ≤ L``; lanes from
    ``cnt`` on are 0.0 and their memory is not touched)."""

    def codegen(context, builder, sig, args):
        ptr, mask = _row_ptr_mask(context, builder, sig, args)
        fnty = ir.FunctionType(_VT, [ptr.type, _I32, _MT, _VT])
        fn = cgutils.get_or_insert_function(builder.module, fnty, f"llvm.masked.load.v{L}f64.p0")
        return builder.call(fn, [ptr, ir.Constant(_I32, 8), mask, ir.Constant(_VT, [0.0] * L)])

    return signature(F8, arr, i, j, cnt), codegen


@intrinsic
def stm(typingctx, arr, i, j, cnt, v):
    """``a[i, j : j + cnt] = v[:cnt]`` (the elements from ``j + cnt`` on are left as they are)."""

    def codegen(context, builder, sig, args):
        ptr, mask = _row_ptr_mask(context, builder, sig, args)
        fnty = ir.FunctionType(ir.VoidType(), [_VT, ptr.type, _I32, _MT])
        fn = cgutils.get_or_insert_function(builder.module, fnty, f"llvm.masked.store.v{L}f64.p0")
        val = _vec(context, builder, sig.args[4], args[4])
        builder.call(fn, [val, ptr, ir.Constant(_I32, 8), mask])
        return context.get_dummy_value()

    return signature(types.none, arr, i, j, cnt, v), codegen


@intrinsic
def vins(typingctx, v, i, x):
    """The lane vector ``v`` with lane ``i`` (a run-time index) set to the scalar ``x``."""

    def codegen(context, builder, sig, args):
        idx = context.cast(builder, args[1], sig.args[1], types.int32)
        val = context.cast(builder, args[2], sig.args[2], types.float64)
        return builder.insert_element(args[0], val, idx)

    return signature(F8, v, i, x), codegen


@njit(cache=True)
def vmax(a, b):
    """Lane-wise ``max(a, b)`` with numba's semantics for floats: ``b if b > a else a``."""
    return sel(b > a, b, a)


# --- lane versions of the scalar kernel's helpers (same loops, same summation order) ------------


@njit(cache=True)
def _mm(A, B, out):
    """out = A @ B (lanes); the sum runs over A's columns, from 0.0, as ``_matmul``."""
    n, k = A.shape[0], A.shape[1]
    m = B.shape[1]
    for i in range(n):
        for j in range(m):
            acc = bc(0.0)
            for q in range(k):
                acc = acc + ld(A, i, q) * ld(B, q, j)
            st(out, i, j, acc)


@njit(cache=True)
def _abt(A, B, out):
    """out = A @ Bᵀ over out's shape (lanes), as ``_kernels._abt``."""
    k = A.shape[1]
    for i in range(out.shape[0]):
        for j in range(out.shape[1]):
            acc = bc(0.0)
            for q in range(k):
                acc = acc + ld(A, i, q) * ld(B, j, q)
            st(out, i, j, acc)


@njit(cache=True)
def _atb(A, B, out):
    """out = Aᵀ @ B over out's shape (lanes), as ``_kernels._atb``."""
    k = A.shape[0]
    for i in range(out.shape[0]):
        for j in range(out.shape[1]):
            acc = bc(0.0)
            for q in range(k):
                acc = acc + ld(A, q, i) * ld(B, q, j)
            st(out, i, j, acc)


@njit(cache=True)
def _model_fj(model, x, u, th, beta, prm, f, A, Fth, Fu, w):
    """``models.model_fj`` for E1, E2, E3 on lane vectors (the same expressions, term by term).

    ``A``, ``Fth``, ``Fu`` must hold zeros outside the model's structural entries (the scalar
    function zeroes them on every call; here they are zeroed once and only the structural
    entries are written, the same set on every call). ``beta`` = ``prm[_BNOM]·exp(θ_β)`` per
    lane: θ is constant over a filter period, so the lane kernel evaluates it once per step (the
    same value the scalar code recomputes). ``w``: scratch ``(≥ 6, L)``.
    """
    g_m = G_KGF / prm[_M]
    ks_nom = SEAL * prm[_KNOM] / (prm[_LT] * prm[_LT])
    ks = ks_nom * (1.0 + lv(th, 0))  # K_SD = K_nom (1 + θ_K)
    x0 = lv(x, 0)
    x1 = lv(x, 1)
    sv(f, 0, x1)
    st(A, 0, 1, 1.0)
    st(A, 1, 0, -g_m * ks)
    st(A, 1, 1, -g_m * prm[_B])
    st(Fth, 1, 0, -g_m * ks_nom * x0)
    if model == 3:
        sv(f, 1, g_m * (-ks * x0 - prm[_B] * x1 + prm[_A] * u))
        sv(Fu, 1, g_m * prm[_A])
        return
    x2 = lv(x, 2)
    x3 = lv(x, 3)
    x4 = lv(x, 4)
    sv(f, 1, g_m * (-ks * x0 - prm[_B] * x1 + prm[_A] * x2))
    st(A, 1, 2, g_m * prm[_A])
    c = 4.0 * beta / prm[_V]
    dz = prm[_DZ]
    eps_dz = prm[_EPSDZ]
    z1 = (x3 - dz) / eps_dz
    z2 = (-x3 - dz) / eps_dz
    sv(w, 0, z1)
    sv(w, 1, z2)
    for ln in range(L):
        # the scalar code's guards, lane by lane: the softplus tails e^{-|z|} beyond |z| = 40
        # are skipped (0.0); log1p(+0.0) is +0.0 exactly (C99 F.9.3.9), so it is not called there
        for a in range(2):
            z = w[a, ln]
            e = math.exp(-abs(z)) if abs(z) < 40.0 else 0.0
            w[2 + a, ln] = e
            w[4 + a, ln] = math.log1p(e) if e != 0.0 else 0.0
    e1 = lv(w, 2)
    e2 = lv(w, 3)
    s = eps_dz * ((vmax(z1, 0.0) + lv(w, 4)) - (vmax(z2, 0.0) + lv(w, 5)))
    # 1/(1 + e) if z ≥ 0 else e/(1 + e): the same division on the selected numerator
    ds = sel(z1 >= 0.0, 1.0, e1) / (1.0 + e1) + sel(z2 >= 0.0, 1.0, e2) / (1.0 + e2)
    eps = prm[_EPSSGN]
    zs = s / eps
    sv(w, 0, zs)
    for ln in range(L):
        z = w[0, ln]
        # tanh(z) rounds to ±1 in float64 for |z| > 19.1 (as models.model_fj)
        w[1, ln] = math.tanh(z) if abs(z) < 20.0 else math.copysign(1.0, z)
    sg = lv(w, 1)
    arg = prm[_PS] - x2 * sg
    on = arg > prm[_FLOOR]  # else the floor is active: the root is constant
    r = vsqrt(sel(on, arg, prm[_FLOOR]))
    dr_ds = sel(on, -x2 * (1.0 - sg * sg) / eps / (2.0 * r), 0.0)
    dr_dP = sel(on, -sg / (2.0 * r), 0.0)
    Q = prm[_CO] * s * r
    fP = c * (Q - prm[_A] * x1 - prm[_C2G] * x2)
    sv(f, 2, fP)
    st(A, 2, 1, -c * prm[_A])
    st(A, 2, 2, c * (prm[_CO] * s * dr_dP - prm[_C2G]))
    st(A, 2, 3, c * prm[_CO] * ds * (r + s * dr_ds))
    st(Fth, 2, 1, fP)  # ∂f_P/∂θ_β = f_P
    sv(f, 3, x4)
    st(A, 3, 4, 1.0)
    wv = prm[_WV]
    st(A, 4, 3, -wv * wv)
    st(A, 4, 4, -1.4 * wv)
    if model == 1:
        i_c = prm[_KV] * (lv(x, 5) + prm[_KP] * prm[_KPFB] * u)
        sv(f, 4, -wv * wv * x3 - 1.4 * wv * x4 + prm[_RKS] * wv * wv * i_c)
        sv(f, 5, prm[_KPFB] * (-prm[_KI] * x0 - prm[_KP] * x1 + prm[_KI] * u))
        st(A, 4, 5, prm[_RKS] * wv * wv * prm[_KV])
        st(A, 5, 0, -prm[_KPFB] * prm[_KI])
        st(A, 5, 1, -prm[_KPFB] * prm[_KP])
        sv(Fu, 4, prm[_RKS] * wv * wv * prm[_KV] * prm[_KP] * prm[_KPFB])
        sv(Fu, 5, prm[_KPFB] * prm[_KI])
    else:
        sv(f, 4, -wv * wv * x3 - 1.4 * wv * x4 + prm[_RKS] * wv * wv * u)
        sv(Fu, 4, prm[_RKS] * wv * wv)


@njit(cache=True)
def _rk4_tl(model, x, u0, u1, linear_input, th, beta, prm, T, nsub, xo, Z, w):
    """``_kernels.rk4_tl`` on lanes: one period of RK4 and its tangent-linear map ``Z``.

    ``u0``, ``u1``: lane vectors of the input samples. ``w`` = (xs, kacc, ksum, f, Fu, A, Fth,
    Zs, dK, dKsum, scratch) as :func:`_rk4_work`; ``kacc`` and ``dK`` carry over from the
    previous call as in the scalar kernel (a stage at node 0 adds ``0·k_prev``).
    """
    xs, kacc, ksum, f, Fu, A, Fth, Zs, dK, dKsum, ws = w
    n = x.shape[0]
    p = th.shape[0]
    c = Z.shape[1]
    h = T / nsub
    for i in range(n):
        sv(xo, i, lv(x, i))
        for j in range(c):
            st(Z, i, j, 1.0 if j == i else 0.0)
    for sub in range(nsub):
        for i in range(n):
            sv(ksum, i, 0.0)
            for j in range(c):
                st(dKsum, i, j, 0.0)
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
            tau = sub * h + a
            if linear_input:
                lam = tau / T
                u = u0 + lam * (u1 - u0)
                du0 = 1.0 - lam
                du1 = lam
            else:
                u = u0
                du0 = 1.0
                du1 = 0.0
            for i in range(n):
                sv(xs, i, lv(xo, i) + a * lv(kacc, i))
                for j in range(c):
                    st(Zs, i, j, ld(Z, i, j) + a * ld(dK, i, j))
            _model_fj(model, xs, u, th, beta, prm, f, A, Fth, Fu, ws)
            for i in range(n):
                fi = lv(f, i)
                sv(kacc, i, fi)
                sv(ksum, i, lv(ksum, i) + wt * fi)
                for j in range(c):
                    st(dK, i, j, 0.0)
                for q in range(n):
                    aiq = ld(A, i, q)
                    nz = aiq != 0.0
                    # the scalar code skips a zero entry: keep those lanes' old value
                    if vany(nz):
                        for j in range(c):
                            old = ld(dK, i, j)
                            st(dK, i, j, sel(nz, old + aiq * ld(Zs, q, j), old))
                for j in range(p):
                    st(dK, i, n + j, ld(dK, i, n + j) + ld(Fth, i, j))
                if c > n + p:
                    fu = lv(Fu, i)
                    st(dK, i, n + p, ld(dK, i, n + p) + fu * du0)
                    st(dK, i, n + p + 1, ld(dK, i, n + p + 1) + fu * du1)
                for j in range(c):
                    st(dKsum, i, j, ld(dKsum, i, j) + wt * ld(dK, i, j))
        for i in range(n):
            sv(xo, i, lv(xo, i) + h / 6.0 * lv(ksum, i))
            for j in range(c):
                st(Z, i, j, ld(Z, i, j) + h / 6.0 * ld(dKsum, i, j))


@njit(cache=True)
def _rk4_work(n, p):
    """Scratch lane arrays for :func:`_rk4_tl` (zeros: ``kacc``, ``dK`` start at 0 per run)."""
    c = n + p + 2
    return (
        np.zeros((n, L)), np.zeros((n, L)), np.zeros((n, L)), np.zeros((n, L)),
        np.zeros((n, L)), np.zeros((n, n, L)), np.zeros((n, p, L)), np.zeros((n, c, L)),
        np.zeros((n, c, L)), np.zeros((n, c, L)), np.zeros((8, L)),
    )  # fmt: skip


@njit(cache=True)
def _vanloan(A, Qc, T, scale, Qd, w, ws, si):
    """``_kernels.vanloan`` on lanes; ``w`` (≥ 9n, n, L), ``ws`` (≥ 2, L), ``si`` (L,) int64.

    The squaring count ``s`` is a lane's own: the loop runs to the largest and a lane keeps its
    blocks once it has done its ``s`` squarings (so its operations are the scalar kernel's).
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
    nrm = bc(0.0)
    for i in range(n):
        r1 = bc(0.0)
        r2 = bc(0.0)
        for j in range(n):
            xij = ld(A, i, j) * scale[j] / scale[i] * T
            yij = bc(Qc[i, j] / (scale[i] * scale[j]) * T)
            zij = -ld(A, j, i) * scale[i] / scale[j] * T
            st(X, i, j, xij)
            st(Y, i, j, yij)
            st(Zb, i, j, zij)
            r1 = r1 + (vabs(xij) + vabs(yij))
            r2 = r2 + vabs(zij)
        nrm = vmax(vmax(nrm, r1), r2)  # max(nrm, r1, r2), numba's left-to-right reduction
    sv(ws, 0, nrm)
    smax = 0
    for ln in range(L):
        s = 0
        if ws[0, ln] > 0.5:
            s = int(math.ceil(math.log2(ws[0, ln] / 0.5)))  # noqa: RUF046 (numba typing)
        si[ln] = s
        ws[1, ln] = 0.5**s
        smax = max(smax, s)
    fv = lv(ws, 1)
    for i in range(n):
        for j in range(n):
            st(X, i, j, ld(X, i, j) * fv)
            st(Y, i, j, ld(Y, i, j) * fv)
            st(Zb, i, j, ld(Zb, i, j) * fv)
    for i in range(n):
        for j in range(n):
            d = 1.0 if i == j else 0.0
            st(e1, i, j, d)
            st(e2, i, j, 0.0)
            st(e3, i, j, d)
    for k in range(8, 0, -1):
        _mm(X, e1, t1)
        _mm(X, e2, t2)
        _mm(Y, e3, t3)
        for i in range(n):
            for j in range(n):
                st(t2, i, j, ld(t2, i, j) + ld(t3, i, j))
        _mm(Zb, e3, t3)
        inv = 1.0 / k
        for i in range(n):
            for j in range(n):
                d = 1.0 if i == j else 0.0
                st(e1, i, j, d + ld(t1, i, j) * inv)
                st(e2, i, j, ld(t2, i, j) * inv)
                st(e3, i, j, d + ld(t3, i, j) * inv)
    for it in range(smax):
        for ln in range(L):
            ws[0, ln] = 1.0 if it < si[ln] else 0.0
        on = lv(ws, 0) != 0.0  # lanes still squaring
        _mm(e1, e2, t1)
        _mm(e2, e3, t2)
        for i in range(n):
            for j in range(n):
                st(t1, i, j, ld(t1, i, j) + ld(t2, i, j))
        _mm(e1, e1, t2)
        _mm(e3, e3, t3)
        for i in range(n):
            for j in range(n):
                st(e2, i, j, sel(on, ld(t1, i, j), ld(e2, i, j)))
                st(e1, i, j, sel(on, ld(t2, i, j), ld(e1, i, j)))
                st(e3, i, j, sel(on, ld(t3, i, j), ld(e3, i, j)))
    _abt(e2, e1, t1)
    for i in range(n):
        for j in range(n):
            st(Qd, i, j, 0.5 * (ld(t1, i, j) + ld(t1, j, i)) * scale[i] * scale[j])


@njit(cache=True)
def _inv_spd(A, out, Lc):
    """out = A⁻¹ via Cholesky (lanes); a lane whose A is not positive definite gets NaN."""
    n = A.shape[0]
    bad = bc(0.0)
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
        for i in range(n):
            acc = bc(1.0 if i == col else 0.0)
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
def _joseph(P, K, H, R, tmpA, tmpB, W, HP):
    """``_kernels._joseph`` on lanes: P ← (I − KH)P(I − KH)ᵀ + KRKᵀ, the same loops.

    ``HP`` (≥ m, n, L) holds H P (the scalar kernel keeps it in W's first rows).
    """
    n = P.shape[0]
    m = H.shape[0]
    for a in range(m):
        for j in range(n):
            acc = bc(0.0)
            for q in range(n):
                acc = acc + ld(H, a, q) * ld(P, q, j)
            st(HP, a, j, acc)
    for i in range(n):
        for j in range(n):
            acc = ld(P, i, j)
            for a in range(m):
                acc = acc - ld(K, i, a) * ld(HP, a, j)
            st(tmpA, i, j, acc)
    for i in range(n):
        for a in range(m):
            acc = bc(0.0)
            for q in range(n):
                acc = acc + ld(tmpA, i, q) * ld(H, a, q)
            st(tmpB, i, a, acc)
            acc = bc(0.0)
            for b in range(m):
                acc = acc + ld(K, i, b) * ld(R, b, a)
            st(W, i, a, acc)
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
    """``_kernels._pack`` for lane ``ln``: the same packed layout (x, θ, P, P^w, Ψ, P_z, Q_d)."""
    o = 0
    for arr in (x, th):
        for i in range(arr.shape[0]):
            if store:
                v[o] = arr[i, ln]
            else:
                arr[i, ln] = v[o]
            o += 1
    for arr in (P, Pw, Psi, Pz, Qd):
        for i in range(arr.shape[0]):
            for j in range(arr.shape[1]):
                if store:
                    v[o] = arr[i, j, ln]
                else:
                    arr[i, j, ln] = v[o]
                o += 1


@njit(cache=True)
def _bcast(src, dst):
    """dst[i, j, :] = src[i, j] (a shared matrix in lane layout)."""
    for i in range(src.shape[0]):
        for j in range(src.shape[1]):
            st(dst, i, j, src[i, j])


@njit(cache=True, nogil=True)
def dekf_lanes(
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
    innov,
    nis,
    theta,
    sig_th,
    k0,
    state_in,
    save_at,
    state_out,
):
    """``_kernels.dekf_runs`` (without truth or stored states) over groups of :data:`L` runs.

    Group ``g`` holds runs ``g·L … g·L + L − 1``; the call runs groups ``first, first + stride,
    …`` (one call per thread, the GIL released). In a partial last group the unused lanes repeat
    the group's last run and their outputs are discarded. Arguments, shapes, outputs and the
    checkpoints (``k0``, ``state_in``, ``save_at``, ``state_out``) are those of ``dekf_runs``; E1,
    E2 and E3 only (``model`` 1–3).
    """
    n_runs, N, m = y.shape[0], y.shape[1], y.shape[2]
    n = x0.shape[0]
    p = th0.shape[0]
    nz = n + p
    c = n + p + 2 if Ru > 0.0 else n + p  # Γ₀, Γ₁ only for a noisy input
    n_groups = (n_runs + L - 1) // L
    for g in range(first, n_groups, stride):
        r0 = g * L
        n_real = min(L, n_runs - r0)
        ridx = np.empty(L, np.int64)
        for ln in range(L):
            ridx[ln] = r0 + min(ln, n_real - 1)
        x = np.zeros((n, L))
        xp = np.zeros((n, L))
        th = np.zeros((p, L))
        beta = np.zeros((1, L))
        P = np.zeros((n, n, L))
        Pw = np.zeros((p, p, L))
        Psi = np.zeros((n, p, L))
        Pz = np.zeros((nz, nz, L))
        Hl = np.zeros((m, n, L))
        Rl = np.zeros((m, m, L))
        _bcast(H, Hl)
        _bcast(R, Rl)
        _bcast(P0, P)
        _bcast(Pw0, Pw)
        for i in range(n):
            sv(x, i, x0[i])
            for j in range(n):
                st(Pz, i, j, P0[i, j])
        for i in range(p):
            sv(th, i, th0[i])
            for j in range(p):
                st(Pz, n + i, n + j, Pw0[i, j])
        Hz = np.zeros((m, nz, L))
        for a in range(m):
            for j in range(n):
                st(Hz, a, j, H[a, j])
        Z = np.zeros((n, c, L))
        wrk = _rk4_work(n, p)
        wvl = np.zeros((9 * n, n, L))
        ws = np.zeros((8, L))
        si = np.zeros(L, np.int64)
        A = np.zeros((n, n, L))
        Fth = np.zeros((n, p, L))
        Fu = np.zeros((n, L))
        fq = np.zeros((n, L))
        Qd = np.zeros((n, n, L))
        Qt = np.zeros((n, n, L))
        Phi = np.zeros((n, n, L))
        G = np.zeros((n, p, L))
        Gs = np.zeros((n, p, L))
        t_nn = np.zeros((n, n, L))
        t_nn2 = np.zeros((n, n, L))
        t_np = np.zeros((n, p, L))
        Fz = np.zeros((nz, nz, L))
        t_zz = np.zeros((nz, nz, L))
        t_zz2 = np.zeros((nz, nz, L))
        t_zz3 = np.zeros((nz, nz, L))
        HPj = np.zeros((m, nz, L))
        Kz = np.zeros((nz, m, L))
        nu = np.zeros((m, L))
        HPb = np.zeros((m, nz, L))
        S = np.zeros((m, m, L))
        Si = np.zeros((m, m, L))
        Lm = np.zeros((m, m, L))
        Kx = np.zeros((n, m, L))
        jn1 = np.zeros((n, m, L))
        jn2 = np.zeros((n, m, L))
        C = np.zeros((m, p, L))
        Sw = np.zeros((m, m, L))
        Swi = np.zeros((m, m, L))
        Kw = np.zeros((p, m, L))
        jp1 = np.zeros((p, p, L))
        jp2 = np.zeros((p, m, L))
        jp3 = np.zeros((p, m, L))
        yv = np.zeros((m, L))
        uv = np.zeros((2, L))
        if k0 > 0:
            for ln in range(L):
                _pack(state_in[ridx[ln]], False, ln, x, th, P, Pw, Psi, Pz, Qd)
        for k in range(k0, N):
            if k == save_at:
                for ln in range(n_real):
                    _pack(state_out[r0 + ln], True, ln, x, th, P, Pw, Psi, Pz, Qd)
            if k > 0:
                for ln in range(L):
                    uv[0, ln] = u[ridx[ln], k - 1]
                    uv[1, ln] = u[ridx[ln], k]
                    if p > 1:
                        # β = β_nom e^θ_β, as models.model_fj computes it on every call
                        beta[0, ln] = prm[_BNOM] * math.exp(th[1, ln])
                bv = lv(beta, 0)
                u0 = lv(uv, 0)
                _rk4_tl(model, x, u0, lv(uv, 1), linear_input, th, bv, prm, T, nsub, xp, Z, wrk)
                for i in range(n):
                    for j in range(n):
                        st(Phi, i, j, ld(Z, i, j))
                    for j in range(p):
                        st(G, i, j, ld(Z, i, n + j))
                if (k - 1) % qd_every == 0:
                    # Q_d by van Loan on the Jacobian at the step's start (the posterior)
                    _model_fj(model, x, u0, th, bv, prm, fq, A, Fth, Fu, ws)
                    _vanloan(A, Qc, T, scale, Qd, wvl, ws, si)
                for i in range(n):
                    for j in range(n):
                        qt = ld(Qd, i, j)
                        if Ru > 0.0:
                            qt = qt + Ru * (
                                ld(Z, i, n + p) * ld(Z, j, n + p)
                                + ld(Z, i, n + p + 1) * ld(Z, j, n + p + 1)
                            )
                        st(Qt, i, j, qt)
                for i in range(n):
                    sv(x, i, lv(xp, i))
                if mode == MODE_JOINT:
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
                                q_ij = bc(Qw[i - n, j - n])
                            else:
                                q_ij = bc(0.0)
                            st(Pz, i, j, 0.5 * (ld(t_zz2, i, j) + ld(t_zz2, j, i)) + q_ij)
                else:
                    for i in range(p):
                        for j in range(p):
                            st(Pw, i, j, ld(Pw, i, j) + Qw[i, j])
                    _mm(Phi, P, t_nn)
                    _abt(t_nn, Phi, t_nn2)
                    for i in range(n):
                        for j in range(n):
                            st(P, i, j, 0.5 * (ld(t_nn2, i, j) + ld(t_nn2, j, i)) + ld(Qt, i, j))
                    if mode == MODE_DUAL:
                        # recurrent sensitivity Ψ⁻ = G + Φ Ψ
                        _mm(Phi, Psi, t_np)
                        for i in range(n):
                            for j in range(p):
                                st(Psi, i, j, ld(G, i, j) + ld(t_np, i, j))
                    else:
                        for i in range(n):
                            for j in range(p):
                                st(Gs, i, j, ld(G, i, j))
            # --- innovation (shared by both filters)
            for ln in range(L):
                for a in range(m):
                    yv[a, ln] = y[ridx[ln], k, a]
            for a in range(m):
                acc = lv(yv, a)
                for q in range(n):
                    acc = acc - H[a, q] * lv(x, q)
                sv(nu, a, acc)
            if mode == MODE_JOINT:
                _mm(Hl, Pz, HPb)  # the sum runs over H's n columns
            else:
                _mm(Hl, P, HPb)
            for a in range(m):
                for b in range(m):
                    acc = bc(R[a, b])
                    for j in range(n):
                        acc = acc + ld(HPb, a, j) * H[b, j]
                    st(S, a, b, acc)
            _inv_spd(S, Si, Lm)
            acc = bc(0.0)
            for a in range(m):
                for b in range(m):
                    acc = acc + lv(nu, a) * ld(Si, a, b) * lv(nu, b)
            nis_v = acc
            if mode == MODE_JOINT:
                _atb(HPb, Si, Kz)
                for i in range(nz):
                    acc = bc(0.0)
                    for a in range(m):
                        acc = acc + ld(Kz, i, a) * lv(nu, a)
                    if i < n:
                        sv(x, i, lv(x, i) + acc)
                    else:
                        sv(th, i - n, lv(th, i - n) + acc)
                _joseph(Pz, Kz, Hz, Rl, t_zz, t_zz2, t_zz3, HPj)
            else:
                if mode == MODE_DUAL:
                    _mm(Hl, Psi, C)
                else:
                    _mm(Hl, Gs, C)
                _atb(HPb, Si, Kx)
                for i in range(n):
                    acc = bc(0.0)
                    for a in range(m):
                        acc = acc + ld(Kx, i, a) * lv(nu, a)
                    sv(x, i, lv(x, i) + acc)
                _joseph(P, Kx, Hl, Rl, t_nn, jn1, jn2, HPj)
                if p > 0:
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
                            acc = bc(0.0)
                            for b in range(m):
                                for j in range(p):
                                    acc = acc + ld(Pw, i, j) * ld(C, b, j) * ld(Swi, b, a)
                            st(Kw, i, a, acc)
                    for i in range(p):
                        acc = bc(0.0)
                        for a in range(m):
                            acc = acc + ld(Kw, i, a) * lv(nu, a)
                        sv(th, i, lv(th, i) + acc)
                    _joseph(Pw, Kw, C, S, jp1, jp2, jp3, HPj)
                    if mode == MODE_DUAL:
                        # Ψ ← (I − K H) Ψ⁻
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
            sv(yv, 0, nis_v)
            for ln in range(n_real):
                r = r0 + ln
                for a in range(m):
                    innov[r, k, a] = nu[a, ln]
                nis[r, k] = yv[0, ln]
            for j in range(p):
                v = ld(Pz, n + j, n + j) if mode == MODE_JOINT else ld(Pw, j, j)
                sv(uv, 0, vsqrt(vmax(v, 0.0)))
                for ln in range(n_real):
                    theta[r0 + ln, k, j] = th[j, ln]
                    sig_th[r0 + ln, k, j] = uv[0, ln]
        if save_at == N:
            for ln in range(n_real):
                _pack(state_out[r0 + ln], True, ln, x, th, P, Pw, Psi, Pz, Qd)
