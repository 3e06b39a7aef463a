"""Lane vectors for the dual EKF engine, and the accessors that make one source serve two widths.

The engine (:mod:`._filter`) and every model (:mod:`.models`, a plugin's own) are written once, in
terms of the accessors below, and numba compiles them for two *array kinds*:

* **one run** (the scalar kernel): a vector is a plain ``(n,)`` array and a matrix ``(n, m)``;
  ``lv(x, i)`` is ``x[i]``, a float;
* **L runs in SIMD lanes** (the lane kernel): every vector gets a trailing lane axis, ``(n, L)``,
  and every matrix ``(n, m, L)``; ``lv(x, i)`` is the lane vector ``x[i, :]``, of the numba type
  :data:`F8` lowered to LLVM's ``<L x double>``.

Each accessor is a numba ``@overload`` that picks its implementation from the array's number of
dimensions at compile time, so one Python function compiles to both kernels: that is the single
source, with no copy to keep in step. The arithmetic ``+ − × ÷``, comparisons and negation work
on :data:`F8` and floats alike. Bits: a lane performs exactly the IEEE operations the one-run
kernel does, in its order (no fastmath: no FMA contraction or reassociation; vector and scalar
``+ − × ÷ √`` round the same); data-dependent branches become selects (:func:`sel`) whose chosen
value is the branch's; transcendental functions go lane by lane through :func:`vmap` with the
scalar libm call and the scalar guard (without SVML LLVM calls the scalar libm anyway).

The vector type uses numba's public extension API (``types.Type``, ``register_model``,
``intrinsic``, ``lower_builtin``, ``overload``) and llvmlite's IR builder; the versions it is
tested on are pinned in ``pyproject.toml`` and checked by :func:`check_toolchain`.

Accessors a model uses (``x``: a vector, ``A``: a matrix, ``v``: a float or a lane vector)::

    lv(x, i)  sv(x, i, v)         vector element (read, write)
    ld(A, i, j)  st(A, i, j, v)   matrix element
    bcv(x, c)  bcm(A, c)          the constant c in x's (A's) kind: a float or c in every lane
    sel(m, a, b)                  a where m else b (m: a comparison's result)
    vmax(a, b)  vsqrt(a)  vabs(a) max (numba's float semantics), √, |·|
    vmap(fn, v)                   fn (an @njit scalar function) applied lane by lane
"""

from __future__ import annotations

import operator

import numpy as np

from ehafdi.errors import PluginError

# the range the lane type is tested on (pyproject.toml pins the same): it lowers to LLVM IR
# through llvmlite's builder and numba's cgutils, which change between releases
NUMBA_RANGE = ((0, 68), (0, 69))
LLVMLITE_RANGE = ((0, 50), (0, 51))


def _version(mod) -> tuple[int, int]:
    return tuple(int(p) for p in mod.__version__.split(".")[:2])  # type: ignore[return-value]


def check_toolchain() -> None:
    """Raise a one-line :class:`PluginError` unless numba/llvmlite are the tested versions."""
    try:
        import llvmlite
        import numba
    except ImportError as e:  # pragma: no cover (a dependency of the package)
        raise PluginError(f"dual EKF: numba and llvmlite are needed ({e})") from None
    for mod, (lo, hi) in ((numba, NUMBA_RANGE), (llvmlite, LLVMLITE_RANGE)):
        v = _version(mod)
        if not lo <= v < hi:
            raise PluginError(
                f"dual EKF: {mod.__name__} {mod.__version__} is outside the tested range "
                f">={lo[0]}.{lo[1]},<{hi[0]}.{hi[1]} (the lane kernel uses its code generator); "
                f"install e.g. 'pip install \"{mod.__name__}>={lo[0]}.{lo[1]},<{hi[0]}.{hi[1]}\"'"
            )


check_toolchain()

try:  # the internals the lane type is built on
    from llvmlite import ir
    from numba import njit, types
    from numba.core import cgutils
    from numba.core.typing.templates import AbstractTemplate, infer_global, signature
    from numba.extending import intrinsic, lower_builtin, overload, register_model
    from numba.extending import models as nb_models
except ImportError as e:  # pragma: no cover (a numba release without them)
    raise PluginError(f"dual EKF: numba/llvmlite lack what the lane kernel uses ({e})") from None

__all__ = [
    "F8",
    "L",
    "bcm",
    "bcv",
    "borrow",
    "ld",
    "lv",
    "sel",
    "st",
    "sv",
    "vabs",
    "vany",
    "vext",
    "vmap",
    "vmax",
    "vset",
    "vsqrt",
]

# lanes per group: one AVX-512 register of float64 (two AVX2 registers elsewhere)
L = 8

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
def _ld8(typingctx, arr, i, j):
    """``a[i, j, :]`` of a C-contiguous ``(·, ·, L)`` float64 array as a lane vector."""

    def codegen(context, builder, sig, args):
        return builder.load(_lane_ptr(context, builder, sig.args[0], args[0], sig.args[1:],
                                      args[1:]), align=8)  # fmt: skip

    return signature(F8, arr, i, j), codegen


@intrinsic
def _lv8(typingctx, arr, i):
    """``a[i, :]`` of a C-contiguous ``(·, L)`` float64 array as a lane vector."""

    def codegen(context, builder, sig, args):
        return builder.load(_lane_ptr(context, builder, sig.args[0], args[0], sig.args[1:],
                                      args[1:]), align=8)  # fmt: skip

    return signature(F8, arr, i), codegen


@intrinsic
def _st8(typingctx, arr, i, j, v):
    """``a[i, j, :] = v``."""

    def codegen(context, builder, sig, args):
        ptr = _lane_ptr(context, builder, sig.args[0], args[0], sig.args[1:3], args[1:3])
        builder.store(_vec(context, builder, sig.args[3], args[3]), ptr, align=8)
        return context.get_dummy_value()

    return signature(types.none, arr, i, j, v), codegen


@intrinsic
def _sv8(typingctx, arr, i, v):
    """``a[i, :] = v``."""

    def codegen(context, builder, sig, args):
        ptr = _lane_ptr(context, builder, sig.args[0], args[0], sig.args[1:2], args[1:2])
        builder.store(_vec(context, builder, sig.args[2], args[2]), ptr, align=8)
        return context.get_dummy_value()

    return signature(types.none, arr, i, v), codegen


@intrinsic
def _bc8(typingctx, x):
    """The scalar ``x`` in every lane."""

    def codegen(context, builder, sig, args):
        return _vec(context, builder, sig.args[0], args[0])

    return signature(F8, x), codegen


@intrinsic
def _sel8(typingctx, m, a, b):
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
def _vsqrt8(typingctx, a):
    """Lane-wise √ (correctly rounded, as the scalar ``math.sqrt``)."""
    return signature(F8, a), _unary_llvm(f"llvm.sqrt.v{L}f64")


@intrinsic
def _vabs8(typingctx, a):
    """Lane-wise ``abs`` (clears the sign bit, as the scalar ``abs``)."""
    return signature(F8, a), _unary_llvm(f"llvm.fabs.v{L}f64")


@intrinsic
def _vany8(typingctx, m):
    """True if any lane of the mask is set."""

    def codegen(context, builder, sig, args):
        bits = builder.bitcast(args[0], ir.IntType(L))
        return builder.icmp_unsigned("!=", bits, ir.Constant(ir.IntType(L), 0))

    return signature(types.boolean, m), codegen


@intrinsic
def borrow(typingctx, a):
    """``a`` (an array, or a tuple of arrays) as borrowed views: the same data, shape and strides
    with no meminfo (nor parent).

    Numba's reference counting on a view is then a null test instead of an atomic add (a locked
    instruction, which drains the store buffer). A compiled function increfs each array argument
    on entry and decrefs it on exit, and where a call with an error check lies between, LLVM's
    refcount pruning keeps both: a model's ``fj``, called 4 times a step, paid ~15 atomic pairs
    a call. Valid only while ``a`` itself is alive: the kernels borrow only their own arguments,
    which the caller holds for the whole call.
    """

    def view(context, builder, ty, val):
        ary = context.make_array(ty)(context, builder, value=val)
        ary.meminfo = cgutils.get_null_value(ary.meminfo.type)
        ary.parent = cgutils.get_null_value(ary.parent.type)
        return ary._getvalue()

    if isinstance(a, types.Array):
        return signature(a, a), lambda context, builder, sig, args: view(
            context, builder, sig.args[0], args[0]
        )
    if isinstance(a, types.BaseTuple) and all(isinstance(t, types.Array) for t in a):

        def codegen(context, builder, sig, args):
            out = args[0]
            for i, t in enumerate(sig.args[0]):
                el = builder.extract_value(args[0], i)
                out = builder.insert_value(out, view(context, builder, t, el), i)
            return out

        return signature(a, a), codegen
    return None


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


@intrinsic
def _vext8(typingctx, v, i):
    def codegen(context, builder, sig, args):
        return builder.extract_element(args[0], context.cast(builder, args[1], sig.args[1],
                                                             types.int32))  # fmt: skip

    return signature(types.float64, v, i), codegen


# --- the accessors: one name, an implementation per array kind (chosen by ndim at compile time) --


def _stub(*args):  # the Python bodies of the overloaded accessors: they run only when compiled
    raise NotImplementedError("dual-EKF accessors run inside numba-compiled code only")


def _arr(t, ndim: int) -> bool:
    return isinstance(t, types.Array) and t.ndim == ndim


def lv(x, i):
    """``x[i]`` of a vector: a float (``(n,)``) or the lane vector ``x[i, :]`` (``(n, L)``)."""
    _stub()


def sv(x, i, v):
    """``x[i] = v`` (a float, or a lane vector / a float broadcast to every lane)."""
    _stub()


def ld(a, i, j):
    """``a[i, j]`` of a matrix: a float (``(n, m)``) or the lane vector ``a[i, j, :]``."""
    _stub()


def st(a, i, j, v):
    """``a[i, j] = v``."""
    _stub()


def bcv(x, c):
    """The scalar ``c`` in the kind of the vector ``x``: a float, or ``c`` in every lane."""
    _stub()


def bcm(a, c):
    """The scalar ``c`` in the kind of the matrix ``a``."""
    _stub()


def sel(m, a, b):
    """``a if m else b``, lane-wise for a lane mask."""
    _stub()


def vsqrt(a):
    """√a (correctly rounded: ``math.sqrt``'s bits in every lane)."""
    _stub()


def vabs(a):
    """|a| (clears the sign bit, as ``abs``)."""
    _stub()


def vany(m):
    """True if any lane of ``m`` (or the boolean ``m``) is set."""
    _stub()


def vext(v, i):
    """Lane ``i`` of ``v`` as a float (``v`` itself for a float)."""
    _stub()


def vset(v, i, x):
    """``v`` with lane ``i`` set to the float ``x`` (``x`` itself for a float ``v``)."""
    _stub()


def vmap(fn, v):
    """``fn(v)`` for a float; ``fn`` on each lane of a lane vector (``fn``: an @njit scalar
    function of one float, e.g. a guarded ``exp``; its guard and libm call are the one-run
    kernel's, lane by lane)."""
    _stub()


@overload(lv, inline="always")
def _ov_lv(x, i):
    if _arr(x, 1):
        return lambda x, i: x[i]
    if _arr(x, 2):
        return lambda x, i: _lv8(x, i)


@overload(sv, inline="always")
def _ov_sv(x, i, v):
    if _arr(x, 1):

        def impl(x, i, v):
            x[i] = v

        return impl
    if _arr(x, 2):
        return lambda x, i, v: _sv8(x, i, v)


@overload(ld, inline="always")
def _ov_ld(a, i, j):
    if _arr(a, 2):
        return lambda a, i, j: a[i, j]
    if _arr(a, 3):
        return lambda a, i, j: _ld8(a, i, j)


@overload(st, inline="always")
def _ov_st(a, i, j, v):
    if _arr(a, 2):

        def impl(a, i, j, v):
            a[i, j] = v

        return impl
    if _arr(a, 3):
        return lambda a, i, j, v: _st8(a, i, j, v)


@overload(bcv, inline="always")
def _ov_bcv(x, c):
    if _arr(x, 1):
        return lambda x, c: np.float64(c)
    if _arr(x, 2):
        return lambda x, c: _bc8(c)


@overload(bcm, inline="always")
def _ov_bcm(a, c):
    if _arr(a, 2):
        return lambda a, c: np.float64(c)
    if _arr(a, 3):
        return lambda a, c: _bc8(c)


@overload(sel, inline="always")
def _ov_sel(m, a, b):
    if m is M8:
        return lambda m, a, b: _sel8(m, a, b)
    if isinstance(m, types.Boolean):
        if a is F8 or b is F8:
            return lambda m, a, b: _sel8(_m8_of(m), a, b)
        return lambda m, a, b: np.float64(a) if m else np.float64(b)


@overload(vsqrt, inline="always")
def _ov_vsqrt(a):
    if a is F8:
        return lambda a: _vsqrt8(a)
    if isinstance(a, types.Float):
        return lambda a: np.sqrt(a)


@overload(vabs, inline="always")
def _ov_vabs(a):
    if a is F8:
        return lambda a: _vabs8(a)
    if isinstance(a, types.Float):
        return lambda a: abs(a)


@overload(vany, inline="always")
def _ov_vany(m):
    if m is M8:
        return lambda m: _vany8(m)
    if isinstance(m, types.Boolean):
        return lambda m: m


@overload(vext, inline="always")
def _ov_vext(v, i):
    if v is F8:
        return lambda v, i: _vext8(v, i)
    if isinstance(v, types.Float):
        return lambda v, i: v


@overload(vset, inline="always")
def _ov_vset(v, i, x):
    if v is F8:
        return lambda v, i, x: vins(v, i, x)
    if isinstance(v, types.Float):
        return lambda v, i, x: np.float64(x)


@overload(vmap, inline="always")
def _ov_vmap(fn, v):
    if v is F8:

        def impl(fn, v):
            out = v
            for ln in range(L):
                out = vins(out, ln, fn(_vext8(v, ln)))
            return out

        return impl
    if isinstance(v, types.Float):
        return lambda fn, v: fn(v)


@intrinsic
def _m8_of(typingctx, b):
    """A boolean in every lane of a mask."""

    def codegen(context, builder, sig, args):
        t = builder.insert_element(ir.Constant(_MT, ir.Undefined), args[0], ir.Constant(_I32, 0))
        return builder.shuffle_vector(t, ir.Constant(_MT, ir.Undefined),
                                      ir.Constant(ir.VectorType(_I32, L), [0] * L))  # fmt: skip

    return signature(M8, b), codegen


@njit(cache=True)
def vmax(a, b):
    """``max(a, b)`` with numba's semantics for floats, lane-wise: ``b if b > a else a``."""
    return sel(b > a, b, a)
