"""Checked AST → :class:`Hypothesis`, a compiled evaluator whose thresholds stay symbolic.

Semantics (issue 4): windows are trailing (causal) over the last axis; before a window is full a
window function is undefined and so is anything computed from an undefined value; decisions use
Kleene three-valued logic; a final undefined decision is *no alarm*.

Batch representation: every node evaluates to ``(data, und)``. ``data`` broadcasts to
``(..., n_samples)``; ``und`` is ``None`` (defined everywhere) or a boolean array over the first
``w`` samples only, ``w`` being the node's static warm-up: undefinedness can only come from window
warm-up, so past it every node is defined. A decision's ``data`` is False wherever it is undefined.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from ehafdi.errors import HypothesisError
from ehafdi.hypotheses import ast
from ehafdi.hypotheses.check import check, kind_of
from ehafdi.hypotheses.parser import parse

__all__ = ["Hypothesis", "compile_hypothesis", "prepare_signals"]

_EVAL_CHUNK = 1 << 18  # samples per block of runs: ~2 MB float arrays (L2/L3), ~0.15 ms Python each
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


def _check_threads(threads: Any) -> int:
    """The thread count of a batch evaluation: ``None`` → the CPU count, else an int >= 1."""
    if threads is None:
        return os.cpu_count() or 1
    if isinstance(threads, bool) or not isinstance(threads, (int, np.integer)) or threads < 1:
        raise HypothesisError(f"threads must be a whole number >= 1, got {threads!r}")
    return int(threads)


# --- the compiled hypothesis ----------------------------------------------------------------


def _first_seen(tree: ast.Node, cls: type, attr: str) -> tuple[str, ...]:
    seen: dict[str, None] = {}
    for node in ast.walk(tree):
        if isinstance(node, cls):
            seen.setdefault(getattr(node, attr))
    return tuple(seen)


class Hypothesis:
    """A compiled detection hypothesis: one expression, thresholds symbolic until evaluation.

    Build it with :func:`compile_hypothesis`. Attributes: ``text`` (the source), ``filename``,
    ``tree`` (the checked AST), ``residuals`` and ``thresholds`` (names, in order of first
    appearance), ``windows`` (the window nodes), ``expression`` (the text on one line).
    """

    def __init__(self, text: str, tree: ast.Node, filename: str | None = None) -> None:
        self.text = text
        self.tree = tree
        self.filename = filename
        self.source = text  # shown in errors; a .hyp file sets the whole file here
        self.expression = " ".join(text.split())
        self.residuals: tuple[str, ...] = _first_seen(tree, ast.Residual, "name")
        self.thresholds: tuple[str, ...] = _first_seen(tree, ast.Threshold, "name")
        self.windows: tuple[ast.Window, ...] = tuple(
            n for n in ast.walk(tree) if isinstance(n, ast.Window)
        )

    def __repr__(self) -> str:
        return f"Hypothesis({self.expression!r})"

    # --- helpers shared by the evaluators ------------------------------------------------------
    def located(self, err: HypothesisError) -> HypothesisError:
        """``err`` with this hypothesis's source attached (for errors raised after compiling)."""
        if err.source is not None or err.span is None:
            return err
        return HypothesisError(err.message, err.span, self.source, self.filename)

    def resolve_windows(self, rate: float | None) -> dict[int, int]:
        """``id(Window node)`` → samples at ``rate`` (errors located in the source)."""
        try:
            return {id(w): w.resolve(rate) for w in self.windows}
        except HypothesisError as err:
            raise self.located(err) from None

    def warmup(self, rate: float | None = None) -> int:
        """Samples at the start during which the decision may be undefined (a static bound)."""
        windows = self.resolve_windows(rate)

        def warm(node: ast.Node) -> int:
            kids = ast.children(node)
            inner = max((warm(c) for c in kids if not isinstance(c, ast.Window)), default=0)
            if isinstance(node, ast.Call) and node.func != "abs":
                return inner + windows[id(node.args[1])] - 1
            return inner

        return warm(self.tree)

    def check_thresholds(self, thresholds: Mapping[str, Any], scalar: bool = True) -> dict:
        """Validate a threshold mapping: every needed name, no unknown one, real values."""
        if not isinstance(thresholds, Mapping):
            raise HypothesisError(
                f"thresholds must be a mapping name → value, got {type(thresholds).__name__}"
            )
        missing = [t for t in self.thresholds if t not in thresholds]
        if missing:
            raise HypothesisError(
                f"missing threshold value(s) {', '.join(missing)} "
                f"(this hypothesis needs: {', '.join(self.thresholds) or 'none'})"
            )
        unknown = [t for t in thresholds if t not in self.thresholds]
        if unknown:
            raise HypothesisError(
                f"unknown threshold(s) {', '.join(map(str, unknown))} "
                f"(this hypothesis needs: {', '.join(self.thresholds) or 'none'})"
            )
        out: dict[str, Any] = {}
        for name, value in thresholds.items():
            if scalar:
                try:
                    v = float(value)
                except (TypeError, ValueError):
                    raise HypothesisError(
                        f"threshold {name} must be a number, got {value!r}"
                    ) from None
                if math.isnan(v):
                    raise HypothesisError(f"threshold {name} must be a number, got nan")
                out[name] = v
            else:
                out[name] = value
        return out

    # --- the public evaluators -----------------------------------------------------------------
    def evaluate(
        self,
        signals: Any,
        thresholds: Mapping[str, float],
        rate: float | None = None,
        *,
        threads: int | None = None,
    ) -> np.ndarray:
        """The decision at every sample.

        Parameters
        ----------
        signals
            Mapping residual name → array (..., n_samples), or a SignalSet (values
            (runs, signals, samples); its rate is used for duration windows).
        thresholds
            Threshold name → value, for every name in :attr:`thresholds`.
        rate
            Samples per second (needed only for duration windows).
        threads
            Threads evaluating blocks of runs (default: the CPU count); the result does not
            depend on it, bit for bit.

        Returns
        -------
        numpy.ndarray of bool, shape (..., n_samples)
            True where the hypothesis holds; undefined (warm-up) samples are False.
        """
        holds, _ = self._run(signals, thresholds, rate, defined=False, threads=threads)
        return holds

    def evaluate3(
        self,
        signals: Any,
        thresholds: Mapping[str, float],
        rate: float | None = None,
        *,
        threads: int | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Like :meth:`evaluate`, also returning where the decision is defined.

        Returns
        -------
        holds, defined : numpy.ndarray of bool, shape (..., n_samples)
        """
        holds, defined = self._run(signals, thresholds, rate, defined=True, threads=threads)
        return holds, defined

    def _run(self, signals, thresholds, rate, defined: bool, threads: int | None = None):
        values = self.check_thresholds(thresholds)
        threads = _check_threads(threads)
        arrays, n, lead, rate = prepare_signals(signals, self.residuals, rate)
        windows = self.resolve_windows(rate)
        rows = math.prod(lead)
        flat = {k: np.broadcast_to(v, (*lead, n)).reshape(rows, n) for k, v in arrays.items()}
        holds = np.empty((rows, n), dtype=bool)
        dfn = np.ones((rows, n), dtype=bool) if defined else None

        def block(r0: int, r1: int) -> None:
            # lazy: the right operand of and/or is computed only where it decides the result
            batch = Batch({k: v[r0:r1] for k, v in flat.items()}, values, windows, n, lazy=True)
            data, und = batch.value(self.tree)
            holds[r0:r1] = data
            if dfn is not None and und is not None:
                dfn[r0:r1, : und.shape[-1]] = ~und

        # a few runs at a time: every intermediate array of one block stays in cache
        run_blocks(block, rows, max(1, _EVAL_CHUNK // n), threads)
        return holds.reshape((*lead, n)), None if dfn is None else dfn.reshape((*lead, n))

    def stream(self, thresholds: Mapping[str, float], rate: float | None = None):
        """A sample-by-sample evaluator giving the same decisions as :meth:`evaluate`.

        Returns
        -------
        ehafdi.hypotheses.stream.Stream
            ``push(sample: Mapping[str, float]) -> bool``; memory bounded by the windows.
        """
        from ehafdi.hypotheses.stream import Stream

        return Stream(self, self.check_thresholds(thresholds), self.resolve_windows(rate))

    def sweep(
        self,
        signals: Any,
        grid: Mapping[str, Any],
        *,
        fixed: Mapping[str, float] | None = None,
        window: slice = slice(None),
        rate: float | None = None,
        threads: int | None = None,
    ):
        """Alarm counts, defined counts and first alarms over a threshold grid, in one pass.

        See :func:`ehafdi.hypotheses.sweep.sweep` for the parameters and the returned
        :class:`~ehafdi.hypotheses.sweep.Sweep`.
        """
        from ehafdi.hypotheses.sweep import sweep

        return sweep(self, signals, grid, fixed=fixed, window=window, rate=rate, threads=threads)

    def sweep_plan(self, names: tuple[str, ...] | list[str]) -> dict[str, str | None]:
        """For each swept threshold: None when it sweeps in one pass, else why it is direct."""
        from ehafdi.hypotheses.sweep import plan

        return plan(self.tree, tuple(names)).reasons


def compile_hypothesis(
    text: str,
    residuals: Any = None,
    filename: str | None = None,
) -> Hypothesis:
    """Parse, check and compile a hypothesis expression.

    Parameters
    ----------
    text
        The expression, e.g. ``"consec(Rx3 > T, 2) & abs(mean(Rp1, 30)) < Tp1 & abs(B1) < 200"``.
    residuals
        The known residual names (any collection of str); ``None`` accepts every identifier
        that does not start with ``T``.
    filename
        Shown in error messages (``file:line:col: message``).

    Raises
    ------
    HypothesisError
        Syntax, name, kind or window errors, located in ``text``.
    """
    if not isinstance(text, str):
        raise HypothesisError(f"a hypothesis must be text, got {type(text).__name__}")
    if residuals is not None:
        residuals = tuple(residuals)
    tree = check(parse(text, filename), residuals, text, filename)
    assert kind_of(tree) == "decision"
    return Hypothesis(text, tree, filename)
