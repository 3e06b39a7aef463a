"""The batch evaluator: every node of a checked tree as ``(data, und)`` arrays over runs × samples.

Semantics (issue 4): windows are trailing (causal) over the last axis; before a window is full a
window function is undefined and so is anything computed from an undefined value; decisions use
Kleene three-valued logic; a final undefined decision is *no alarm*.

Representation: every node evaluates to ``(data, und)``. ``data`` broadcasts to
``(..., n_samples)``; ``und`` is ``None`` (defined everywhere) or a boolean array over the first
``w`` samples only, ``w`` being the node's static warm-up: undefinedness can only come from window
warm-up (and from rise's first sample), so past it every node is defined. A decision's ``data`` is
False wherever it is undefined. The recursive statistics (cusum, ewma) skip undefined samples.

Shared by :mod:`ehafdi.hypotheses.compile` and :mod:`ehafdi.hypotheses.sweep` (neither imports the
other's internals, so the package has no import circle).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from ehafdi.errors import HypothesisError
from ehafdi.hypotheses import ast

__all__ = ["Batch", "check_threads", "prepare_signals", "run_blocks"]

_CMP = {">": np.greater, ">=": np.greater_equal, "<": np.less, "<=": np.less_equal}
_OPCODE = {">": 0, ">=": 1, "<": 2, "<=": 3}  # the op argument of _kernels.compare_scalar
_FLIP = {">": "<", ">=": "<=", "<": ">", "<=": ">="}  # c OP x  <=>  x FLIP[OP] c
_ARITH = {"+": np.add, "-": np.subtract, "*": np.multiply, "/": np.divide}


def _kernels():  # numba is imported on first evaluation only, so `ehafdi --help` stays fast
    from ehafdi.hypotheses import _kernels

    return _kernels


# --- signal preparation ---------------------------------------------------------------------


def prepare_signals(
    signals: Any, names: tuple[str, ...], rate: float | None
) -> tuple[dict[str, np.ndarray], int, tuple[int, ...], float | None]:
    """Validate and collect the signals a hypothesis needs.

    Parameters
    ----------
    signals
        A mapping name → array of shape (..., n_samples), or a :class:`ehafdi.signals.SignalSet`
        (whose rate is used when ``rate`` is None).
    names
        The residual names needed.
    rate
        Samples per second, for duration windows.

    Returns
    -------
    arrays, n_samples, leading shape (broadcast of all signals' leading axes), rate
    """
    from ehafdi.signals import SignalSet

    if isinstance(signals, SignalSet) and rate is None:
        rate = signals.rate
    if not isinstance(signals, (Mapping, SignalSet)):
        raise HypothesisError(
            f"signals must be a mapping of residual name → array, got {type(signals).__name__}"
        )
    arrays: dict[str, np.ndarray] = {}
    n_samples: int | None = None
    lead: tuple[int, ...] = ()
    for name in names:
        if name not in signals:
            have = ", ".join(sorted(map(str, signals))) or "none"
            raise HypothesisError(f"missing residual signal {name!r} (given: {have})")
        arr = np.asarray(signals[name], dtype=np.float64)
        if arr.ndim == 0:
            raise HypothesisError(f"signal {name!r} must have a samples axis, got a scalar")
        if n_samples is None:
            n_samples = arr.shape[-1]
        elif arr.shape[-1] != n_samples:
            raise HypothesisError(
                f"signal {name!r} has {arr.shape[-1]} samples, expected {n_samples} like the others"
            )
        try:
            lead = np.broadcast_shapes(lead, arr.shape[:-1])
        except ValueError:
            raise HypothesisError(
                f"signal {name!r} has shape {arr.shape}, which does not broadcast with the "
                f"other signals' leading shape {lead}"
            ) from None
        arrays[name] = arr
    if n_samples is None or n_samples < 1:
        raise HypothesisError("signals must have at least one sample")
    return arrays, n_samples, lead, rate


# --- the batch evaluator --------------------------------------------------------------------


def _ext(und: np.ndarray | None, w: int) -> np.ndarray | None:
    """``und`` padded with False (defined) to length ``w`` on the last axis."""
    if und is None or und.shape[-1] >= w:
        return und
    pad = np.zeros((*und.shape[:-1], w - und.shape[-1]), dtype=bool)
    return np.concatenate([und, pad], axis=-1)


def _merge(a: np.ndarray | None, b: np.ndarray | None) -> np.ndarray | None:
    if a is None:
        return b
    if b is None:
        return a
    w = max(a.shape[-1], b.shape[-1])
    return _ext(a, w) | _ext(b, w)


def _sparse(need: np.ndarray | None, shape: tuple[int, ...]) -> bool:
    """A need mask of ``shape`` holding at under 1/8 of the samples (the per-sample scalar sum
    costs a few times the vectorised one, so denser needs take the full kernel)."""
    if need is None or need.shape != shape or need.dtype != np.bool_:
        return False
    return np.count_nonzero(need) * 8 < need.size


def _sliding_any(x: np.ndarray, n: int, pad_value: bool) -> np.ndarray:
    """any(x[..., k-n+1..k]) for every k, positions before 0 counting as ``pad_value``."""
    pad = np.full((*x.shape[:-1], n - 1), pad_value, dtype=bool)
    padded = np.concatenate([pad, x], axis=-1)
    return np.lib.stride_tricks.sliding_window_view(padded, n, axis=-1).any(axis=-1)


class Batch:
    """Evaluates nodes of one checked tree on prepared signals, memoised per node.

    Parameters
    ----------
    signals
        name → float64 array (..., n_samples), validated by :func:`prepare_signals`.
    thresholds
        name → float (or, inside sweeps, an array broadcasting against (..., n_samples)).
    windows
        ``id(Window node)`` → samples.
    n_samples
        Length of the samples axis.
    """

    def __init__(
        self,
        signals: Mapping[str, np.ndarray],
        thresholds: Mapping[str, Any],
        windows: Mapping[int, int],
        n_samples: int,
        lazy: bool = False,
    ) -> None:
        self.signals = signals
        self.lazy = lazy
        self._needs: list[np.ndarray] = []  # keeps every need mask alive (memo keys use its id)
        self.thresholds = thresholds
        self.windows = windows
        self.n = n_samples
        self.memo: dict[int, tuple[np.ndarray, np.ndarray | None]] = {}
        self._outer = True  # no value() call in progress (a Batch is used by one thread)

    def full(self, data: np.ndarray) -> np.ndarray:
        """``data`` broadcast to have the samples axis."""
        return np.broadcast_to(data, np.broadcast_shapes(np.shape(data), (self.n,)))

    def rows(self, data: np.ndarray, dtype) -> tuple[np.ndarray, tuple[int, ...]]:
        """A C-contiguous 2-D (rows, n_samples) copy of ``data`` for a kernel, and its shape."""
        full = self.full(data)
        return np.ascontiguousarray(full, dtype=dtype).reshape(-1, self.n), full.shape

    def mask(self, data: np.ndarray, und: np.ndarray | None) -> np.ndarray:
        """Decision ``data`` with False where ``und`` says undefined."""
        if und is None:
            return data
        w = und.shape[-1]
        shape = np.broadcast_shapes(np.shape(data), (*und.shape[:-1], self.n))
        if np.shape(data) != shape or not isinstance(data, np.ndarray) or not data.flags.writeable:
            data = np.array(np.broadcast_to(data, shape))
        data[..., :w] &= ~und
        return data

    def window_und(self, und: np.ndarray | None, n: int) -> np.ndarray | None:
        """Where a window function over an input with ``und`` is undefined (prefix only)."""
        if und is None:
            if n == 1:
                return None
            return np.ones(min(n - 1, self.n), dtype=bool)  # window not full
        w = min(und.shape[-1] + n - 1, self.n)
        # samples before 0 count as undefined: that is the "window not full" rule
        return _sliding_any(_ext(und, w), n, True)

    def value(
        self, node: ast.Node, need: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """``(data, und)`` of ``node``; with a ``need`` mask (lazy batches only), both are exact
        where ``need`` holds and may be arbitrary elsewhere, where the parent and/or ignores them."""
        key = (id(node), id(need))
        hit = self.memo.get(key)
        if hit is None:
            if self._outer:  # one errstate for the whole tree, entered by the outermost call
                self._outer = False
                try:
                    with np.errstate(all="ignore"):  # IEEE semantics: x/0 is ±inf or nan
                        hit = self._value(node, need)
                finally:
                    self._outer = True
            else:
                hit = self._value(node, need)
            self.memo[key] = hit
        return hit

    def _value(
        self, node: ast.Node, need: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray | None]:
        if isinstance(node, ast.Residual):
            return self.signals[node.name], None
        if isinstance(node, ast.Number):
            return np.float64(node.value), None
        if isinstance(node, ast.Threshold):
            return np.asarray(self.thresholds[node.name], dtype=np.float64), None
        if isinstance(node, ast.Let):  # one shared body: memoised once for all its uses
            return self.value(node.body, need)
        # elementwise nodes need their operands where they are needed themselves
        if isinstance(node, ast.Neg):
            data, und = self.value(node.operand, need)
            return np.negative(data), und
        if isinstance(node, ast.Arith):
            (a, ua), (b, ub) = self.value(node.left, need), self.value(node.right, need)
            return _ARITH[node.op](a, b), _merge(ua, ub)
        if isinstance(node, ast.Compare):
            fused = self._compare_scalar(node, need)
            if fused is not None:
                return fused
            (a, ua), (b, ub) = self.value(node.left, need), self.value(node.right, need)
            und = _merge(ua, ub)
            return self.mask(_CMP[node.op](a, b), und), und
        if isinstance(node, ast.Not):
            data, und = self.value(node.operand, need)
            return self.mask(np.logical_not(data), und), und
        if isinstance(node, (ast.And, ast.Or)):
            return self._kleene(node, need)
        if isinstance(node, ast.Call):
            return self._call(node, need)
        raise TypeError(f"not a checked AST node: {node!r}")  # a bug, not a user error

    def _compare_scalar(
        self, node: ast.Compare, need: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray | None] | None:
        """``[abs](signal) OP scalar`` (either side) in one kernel pass, or None if not that form.

        Saves the abs and comparison temporaries of the common ``abs(B1) < 200``; the kernel's
        IEEE comparisons equal numpy's bit for bit. Array thresholds (sweeps) take the ufuncs.
        """
        op, side, other = node.op, node.left, node.right
        if not isinstance(other, (ast.Number, ast.Threshold)):
            op, side, other = _FLIP[op], node.right, node.left
            if not isinstance(other, (ast.Number, ast.Threshold)):
                return None
        c = self.value(other)[0]
        if np.ndim(c) != 0:
            return None
        absolute = isinstance(side, ast.Call) and side.func == "abs"
        data, und = self.value(side.args[0] if absolute else side, need)
        if not (
            isinstance(data, np.ndarray)
            and data.dtype == np.float64
            and data.ndim >= 1
            and data.shape[-1] == self.n
        ):
            return None
        x = np.ascontiguousarray(data).reshape(-1, self.n)
        out = np.empty(x.shape, dtype=np.bool_)
        _kernels().compare_scalar(x, float(c), _OPCODE[op], absolute, out)
        return self.mask(out.reshape(data.shape), und), und

    def _kleene(
        self, node: ast.And | ast.Or, need: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray | None]:
        is_and = isinstance(node, ast.And)
        a, ua = self.value(node.left, need)
        b, ub = self.value(node.right, self._need_right(a, ua, is_and, need))
        # with data False wherever undefined, the two-valued and/or already give Kleene's true
        data = np.logical_and(a, b) if is_and else np.logical_or(a, b)
        if ua is None and ub is None:
            return data, None
        w = max(u.shape[-1] for u in (ua, ub) if u is not None)
        ua = _ext(ua, w) if ua is not None else np.zeros(w, dtype=bool)
        ub = _ext(ub, w) if ub is not None else np.zeros(w, dtype=bool)
        ha, hb = self.full(a)[..., :w], self.full(b)[..., :w]
        if is_and:  # false & u is false: undefined only where no operand is (defined) false
            und = (ua | ub) & ~((~ha & ~ua) | (~hb & ~ub))
        else:  # true | u is true
            und = (ua | ub) & ~(ha | hb)
        return data, und

    def _need_right(
        self, a: np.ndarray, ua: np.ndarray | None, is_and: bool, need: np.ndarray | None
    ) -> np.ndarray | None:
        """Where the right operand of a Kleene and/or decides anything (lazy batches only).

        ``false & x`` is false and ``true | x`` is true whatever x is, defined or not, so the right
        operand is needed only where the left one is true or undefined (and), or not true (or).
        ``a`` is False wherever undefined. None means everywhere.
        """
        if not self.lazy or not isinstance(a, np.ndarray) or a.ndim == 0:
            return need
        if is_and:
            right = a.copy()
            if ua is not None:
                right[..., : ua.shape[-1]] |= ua
        else:
            right = ~a
        if need is not None:
            if np.shape(need) != right.shape:
                return need
            right &= need
        self._needs.append(right)
        return right

    def _call(
        self, node: ast.Call, need: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray | None]:
        k = _kernels()
        if node.func == "abs":
            data, und = self.value(node.args[0], need)
            return np.abs(data), und
        if node.func in ("cusum", "ewma", "rise", "latch"):
            return self._recursive(node)
        n = self.windows[id(node.args[1])]
        data, und = self.value(node.args[0])  # a window needs all its input samples
        if node.func in ("mean", "min", "max"):
            x, shape = self.rows(data, np.float64)
            out = np.empty_like(x)
            if node.func == "mean" and _sparse(need, x.shape):
                # a few needed samples: n scalar additions each, the same order as window_mean
                k.window_mean_where(x, n, need, out)
            elif node.func == "mean":
                k.window_mean(x, n, out)
            else:
                k.window_extreme(x, n, node.func == "max", out)
            return out.reshape(shape), self.window_und(und, n)
        if node.func in ("glr", "std"):
            x, shape = self.rows(data, np.float64)
            out = np.empty_like(x)
            (k.window_glr if node.func == "glr" else k.window_std)(x, n, out)
            return out.reshape(shape), self.window_und(und, n)
        if node.func == "once":
            return self._once(data, und, n)
        if node.func == "count":
            b, shape = self.rows(data, np.bool_)
            out = np.empty(b.shape, dtype=np.int64)
            k.window_count(b, n, out)
            return out.astype(np.float64).reshape(shape), self.window_und(und, n)
        if node.func == "consec":
            b, shape = self.rows(data, np.bool_)
            out = np.empty(b.shape, dtype=np.bool_)
            k.window_all(b, n, out)
            out = out.reshape(shape)
            if und is None:
                return out, (np.ones(min(n - 1, self.n), dtype=bool) if n > 1 else None)
            w = min(und.shape[-1] + n - 1, self.n)
            u = _ext(und, w)
            false = ~self.full(data)[..., :w] & ~u
            # Kleene and over the window: undefined if some sample is and none is false,
            # and always undefined while the window is not full (k < n-1)
            res = _sliding_any(u, n, False) & ~_sliding_any(false, n, False)
            res[..., : n - 1] = True
            return self.mask(out, res), res
        raise TypeError(f"no batch kernel for {node.func}")  # a bug: the table and this disagree

    def _once(
        self, data: np.ndarray, und: np.ndarray | None, n: int
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """once(b, n): Kleene or over the window (``data`` is False wherever b is undefined, so
        a defined true anywhere in the window makes it true)."""
        b, shape = self.rows(data, np.bool_)
        out = np.empty(b.shape, dtype=np.bool_)
        _kernels().window_any(b, n, out)
        out = out.reshape(shape)
        if und is None:
            return out, (np.ones(min(n - 1, self.n), dtype=bool) if n > 1 else None)
        w = min(und.shape[-1] + n - 1, self.n)
        u = _ext(und, w)
        true = self.full(data)[..., :w]
        # undefined if some sample is and none is true, and always while the window is not full
        res = _sliding_any(u, n, False) & ~_sliding_any(true, n, False)
        res[..., : n - 1] = True
        return self.mask(out, res), res

    def _with_und(
        self, data: np.ndarray, und: np.ndarray | None, dtype, *extra: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, int, tuple[int, ...], list[np.ndarray]]:
        """``data`` (and ``extra`` arrays) as C-contiguous (rows, n) rows of one broadcast shape,
        with ``und`` as (rows, w) rows; for the recursive kernels, which skip undefined samples."""
        shape = np.broadcast_shapes(np.shape(data), *(np.shape(e) for e in extra), (self.n,))
        if und is not None:
            shape = np.broadcast_shapes(shape, (*und.shape[:-1], self.n))
        rows = [
            np.ascontiguousarray(np.broadcast_to(a, shape), dtype=dtype).reshape(-1, self.n)
            for a in (data, *extra)
        ]
        if und is None:
            w, u = 0, np.zeros((rows[0].shape[0], 1), dtype=np.bool_)
        else:
            w = und.shape[-1]
            u = np.ascontiguousarray(np.broadcast_to(und, (*shape[:-1], w))).reshape(-1, w)
        return rows[0], u, w, shape, rows[1:]

    def _recursive(self, node: ast.Call) -> tuple[np.ndarray, np.ndarray | None]:
        """cusum, ewma (recursions over defined samples), rise (one step back), latch."""
        k = _kernels()
        data, und = self.value(node.args[0])  # a recursion needs all its input samples
        if node.func == "cusum":
            nu = self.value(node.args[1])[0]
            if np.ndim(nu) == 0:  # the kernel forms x - nu itself: no temporary
                x, u, w, shape, _ = self._with_und(data, und, np.float64)
                out = np.empty_like(x)
                k.cusum_scalar(x, float(nu), u, w, out)
                return out.reshape(shape), und
            d = np.subtract(data, nu)  # x - nu first: the documented order of the recursion
            x, u, w, shape, _ = self._with_und(d, und, np.float64)
            out = np.empty_like(x)
            k.cusum(x, u, w, out)
            return out.reshape(shape), und
        if node.func == "ewma":
            lam = self.value(node.args[1])[0]
            x, u, w, shape, (lr,) = self._with_und(data, und, np.float64, lam)
            out = np.empty_like(x)
            k.ewma(x, lr, u, w, out)
            return out.reshape(shape), und
        if node.func == "latch":
            b, shape = self.rows(data, np.bool_)
            out = np.empty(b.shape, dtype=np.bool_)
            k.running_any(b, out)
            out = out.reshape(shape)
            if und is None:
                return out, None
            # before the first true, latch is b itself: undefined where b is
            res = und & ~out[..., : und.shape[-1]]
            return out, res
        # rise: b[k] & ~b[k-1] in Kleene logic; undefined at k = 0
        full = self.full(data)
        false = np.logical_not(full)
        if und is not None:
            false = np.array(false)
            false[..., : und.shape[-1]] &= ~und
        out = np.zeros(full.shape, dtype=bool)
        out[..., 1:] = full[..., 1:] & false[..., :-1]
        w = min((0 if und is None else und.shape[-1]) + 1, self.n)
        u = _ext(und, w) if und is not None else np.zeros(w, dtype=bool)
        lead = np.broadcast_shapes(u.shape[:-1], full.shape[:-1])
        res = np.zeros((*lead, w), dtype=bool)
        res[..., 0] = True
        if w > 1:
            # undefined unless b[k] is (defined) false or b[k-1] is true, and one is undefined
            res[..., 1:] = (u[..., 1:w] | u[..., : w - 1]) & ~false[..., 1:w] & ~full[..., : w - 1]
        return self.mask(out, res), res


def run_blocks(block: Callable[[int, int], None], rows: int, step: int, threads: int) -> None:
    """Call ``block(r0, r1)`` on consecutive blocks of ``step`` rows, on up to ``threads`` threads.

    Each block must write only its own rows: runs are independent, so the results do not depend
    on the thread count (numpy ufuncs and the nogil kernels release the GIL).
    """
    blocks = [(r0, min(rows, r0 + step)) for r0 in range(0, rows, step)]
    workers = min(threads, len(blocks))
    if workers <= 1:
        for r0, r1 in blocks:
            block(r0, r1)
        return
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=workers) as pool:
        for fut in [pool.submit(block, r0, r1) for r0, r1 in blocks]:
            fut.result()


def check_threads(threads: Any) -> int:
    """The thread count of a batch evaluation: ``None`` → the CPU count, else an int >= 1."""
    if threads is None:
        return os.cpu_count() or 1
    if isinstance(threads, bool) or not isinstance(threads, (int, np.integer)) or threads < 1:
        raise HypothesisError(f"threads must be a whole number >= 1, got {threads!r}")
    return int(threads)
