"""One-pass threshold sweeps: alarm counts, defined counts and first alarms over a grid.

How (notes/estimation-and-semantics.md §B.5, in grid-index form):

1. **Plan.** A swept threshold ``t`` sweeps in one pass when it appears only as a whole side of
   comparisons ``S op t`` (``S`` free of ``t``), or inside ``count(b, n) op K`` with a constant
   ``K``, under ``~ & | consec`` only, and always with one polarity (after pushing ``~`` down).
   The top-level conjunction (``&``, and ``~(a | b)``) is split into conjuncts; a conjunct that
   holds two one-pass thresholds (under ``|`` or inside one window) keeps the first and demotes the
   others to *direct*. Every other threshold is *direct* too, with the reason reported.
2. **Cuts.** For a one-pass ``t`` with ascending grid ``g`` (G values), each of its conjuncts is,
   at every sample, true on a prefix ``j < c`` or a suffix ``j >= c`` of grid indices. An atom's
   cut is a ``searchsorted`` of ``S`` in ``g`` (``side`` chosen by strictness, so each cut says
   exactly which ``S op g[j]`` hold); ``~`` swaps prefix/suffix, ``&``/``|`` take min/max,
   ``consec`` a windowed min/max, ``count(b, n) >= K`` the K-th largest cut in the window.
3. **Joint counting.** With every factor turned into a prefix cut ``u_a`` (suffix axes reversed),
   the decision at a sample holds at grid point ``j`` iff ``j_a < u_a`` for every ``a`` (and the
   threshold-free conjuncts hold). One pass over the samples fills a joint histogram of the cut
   tuples and the earliest sample of each; suffix sums / suffix minima over the grid axes give the
   alarm counts and first alarms of every grid point.
4. **Direct thresholds** loop over their grid values, each time running steps 2–3 for the rest.
5. **Warm-up.** Past the static warm-up every node is defined, so steps 2–3 run there; the samples
   before it (where Kleene logic makes definedness data dependent) are evaluated directly with the
   thresholds broadcast over the grid. So results equal direct evaluation exactly.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ehafdi.errors import HypothesisError
from ehafdi.hypotheses import ast
from ehafdi.hypotheses.batch import Batch, check_threads, prepare_signals, run_blocks

__all__ = ["Plan", "Sweep", "plan", "sweep"]

_FLIP = {">": "<", ">=": "<=", "<": ">", "<=": ">="}
_CHUNK_SAMPLES = 1 << 20  # samples (rows × n) per chunk: bounds the working memory of one call
_PREFIX_CELLS = 20_000_000  # grid points × rows × warm-up samples per direct warm-up chunk


_LINEAR_CUTS = 256  # grids up to this size: cuts by a linear count (grid_cuts), else searchsorted


@dataclass(frozen=True)
class Sweep:
    """The result of :meth:`Hypothesis.sweep`.

    Attributes
    ----------
    axes
        Swept threshold names, in grid order.
    values
        The grid values of each axis (ascending float arrays).
    alarms
        int64 (*runs, *grid shape): samples inside ``window`` where the decision holds.
    defined
        int64, same shape: samples inside ``window`` where the decision is defined.
    first
        int64, same shape: absolute index of the first alarm inside ``window``; -1 if none.
    direct
        Threshold names evaluated per grid point because the expression is not one-pass in them.
    reasons
        Name → why it is direct.
    window
        The ``(start, stop)`` sample indices counted.
    fixed
        The values of the thresholds that were not swept.
    dt
        Sample period [s] of the data swept, when the caller sets it (``dataclasses.replace``);
        the ROC rates need it for delays.
    """

    axes: tuple[str, ...]
    values: tuple[np.ndarray, ...]
    alarms: np.ndarray
    defined: np.ndarray
    first: np.ndarray
    direct: tuple[str, ...]
    reasons: dict[str, str] = field(default_factory=dict)
    window: tuple[int, int] = (0, 0)
    fixed: dict[str, float] = field(default_factory=dict)
    dt: float | None = None


# --- the plan -------------------------------------------------------------------------------


class _NotOnePass(Exception):
    """Internal: raised during planning, always caught in :func:`_polarity`."""


def _thresholds_in(node: ast.Node) -> set[str]:
    return {n.name for n in ast.walk(node) if isinstance(n, ast.Threshold)}


def _has_residual(node: ast.Node) -> bool:
    return any(isinstance(n, ast.Residual) for n in ast.walk(node))


def _strip(node: ast.Node) -> ast.Node:
    """``node`` with any let uses around it removed (a let is its body)."""
    while isinstance(node, ast.Let):
        node = node.body
    return node


def _has_warmup(node: ast.Node) -> bool:
    """True when ``node`` may be undefined at some sample (a window or rise inside it)."""
    return any(
        isinstance(n, ast.Call) and n.func not in ("abs", "cusum", "ewma", "latch")
        for n in ast.walk(node)
    )


def _polarity(tree: ast.Node, t: str) -> tuple[int | None, str | None]:
    """+1 if the decision only gets truer as ``t`` decreases, -1 as it increases; else a reason."""
    found: set[int] = set()

    def visit(node: ast.Node, pol: int) -> None:
        node = _strip(node)
        if t not in _thresholds_in(node):
            return
        if isinstance(node, ast.Not):
            visit(node.operand, -pol)
        elif isinstance(node, (ast.And, ast.Or)):
            visit(node.left, pol)
            visit(node.right, pol)
        elif isinstance(node, ast.Call) and node.func in ("consec", "once"):
            visit(node.args[0], pol)  # a windowed and / or keeps the direction of its argument
        elif isinstance(node, ast.Call) and node.func == "latch":
            if _has_warmup(node.args[0]):
                raise _NotOnePass(
                    f"{t} is inside latch() of a decision with a warm-up (latch reaches back "
                    "into samples where its argument may be undefined)"
                )
            visit(node.args[0], pol)  # a running or keeps the direction of its argument
        elif isinstance(node, ast.Call) and node.func == "rise":
            raise _NotOnePass(f"{t} is inside rise(), which is not monotone in a threshold")
        elif isinstance(node, ast.Compare):
            in_left, in_right = t in _thresholds_in(node.left), t in _thresholds_in(node.right)
            if in_left and in_right:
                raise _NotOnePass(f"{t} is on both sides of one comparison")
            side, other, op = (
                (node.left, node.right, node.op)
                if in_left
                else (node.right, node.left, _FLIP[node.op])
            )  # now "side op other", side holds t
            side = _strip(side)
            if isinstance(side, ast.Threshold):
                # t op S: 't > S' grows truer as t increases
                found.add(-pol if op in (">", ">=") else pol)
            elif isinstance(side, ast.Call) and side.func == "count":
                if _has_residual(other) or _thresholds_in(other) & {t}:
                    raise _NotOnePass(f"count() holding {t} is compared with a signal")
                visit(side.args[0], pol if op in (">", ">=") else -pol)
            else:
                raise _NotOnePass(f"{t} is inside arithmetic or a numeric function")
        else:
            raise _NotOnePass(f"{t} is inside arithmetic or a numeric function")

    try:
        visit(tree, 1)
    except _NotOnePass as why:
        return None, str(why)
    if len(found) != 1:
        return None, f"{t} appears with both polarities (> and <, or under ~)"
    return found.pop(), None


def _conjuncts(node: ast.Node, neg: bool = False) -> list[tuple[ast.Node, bool]]:
    """The top-level conjunction as (node, negated) leaves, pushing ~ through & and |."""
    node = _strip(node)
    if isinstance(node, ast.Not):
        return _conjuncts(node.operand, not neg)
    if (isinstance(node, ast.And) and not neg) or (isinstance(node, ast.Or) and neg):
        return _conjuncts(node.left, neg) + _conjuncts(node.right, neg)
    return [(node, neg)]


@dataclass(frozen=True)
class Plan:
    """How a sweep over ``swept`` is computed (see the module docstring)."""

    swept: tuple[str, ...]
    onepass: tuple[str, ...]
    polarity: dict[str, int]
    factors: dict[str, list[tuple[ast.Node, bool]]]
    rest: list[tuple[ast.Node, bool]]
    reasons: dict[str, str | None]

    @property
    def direct(self) -> tuple[str, ...]:
        return tuple(t for t in self.swept if t not in self.onepass)


def plan(tree: ast.Node, swept: tuple[str, ...]) -> Plan:
    """Decide which swept thresholds are one-pass and split the expression into factors."""
    reasons: dict[str, str | None] = {}
    polarity: dict[str, int] = {}
    for t in swept:
        pol, why = _polarity(tree, t)
        reasons[t] = why
        if pol is not None:
            polarity[t] = pol
    leaves = _conjuncts(tree)
    candidates = [t for t in swept if t in polarity]
    for node, _ in leaves:
        inside = [t for t in candidates if t in _thresholds_in(node)]
        for t in inside[1:]:
            reasons[t] = (
                f"{t} shares one conjunct with {inside[0]} (under | or inside one window), "
                "so it is swept per grid value"
            )
            candidates.remove(t)
            del polarity[t]
    factors: dict[str, list[tuple[ast.Node, bool]]] = {t: [] for t in candidates}
    rest: list[tuple[ast.Node, bool]] = []
    for node, neg in leaves:
        inside = [t for t in candidates if t in _thresholds_in(node)]
        (factors[inside[0]] if inside else rest).append((node, neg))
    return Plan(tuple(swept), tuple(candidates), polarity, factors, rest, reasons)


# --- cuts -----------------------------------------------------------------------------------


class _Cuts:
    """Cut evaluation of one threshold's factor (valid past the warm-up, where all is defined)."""

    def __init__(self, batch: Batch, t: str, grid: np.ndarray, shape: tuple[int, int], lo: int = 0):
        self.batch = batch
        self.t = t
        self.grid = grid
        self.G = len(grid)
        self.shape = shape  # (rows, n_samples)
        # cuts are needed from sample lo on (a factor with no window over t: only the counted
        # samples); earlier entries are left 0 and never read
        self.lo = lo

    def const(self, node: ast.Node) -> np.ndarray:
        data, _ = self.batch.value(node)
        return np.broadcast_to(data, self.shape)

    def cut(self, node: ast.Node):
        """('const', bool array) or ('cut', int32 array, prefix: bool)."""
        node = _strip(node)
        if self.t not in _thresholds_in(node):
            return ("const", self.const(node))
        if isinstance(node, ast.Not):
            inner = self.cut(node.operand)
            if inner[0] == "const":
                return ("const", ~inner[1])
            return ("cut", inner[1], not inner[2])
        if isinstance(node, (ast.And, ast.Or)):
            return self.combine(
                isinstance(node, ast.And), self.cut(node.left), self.cut(node.right)
            )
        if isinstance(node, ast.Call) and node.func in ("consec", "once", "latch"):
            inner = self.cut(node.args[0])
            if inner[0] == "const":  # the argument does not depend on t after all
                return ("const", self.const(node))
            _, c, prefix = inner
            largest = (node.func != "consec") == prefix
            if node.func == "latch":
                # a running or from sample 0 (its argument has no warm-up: all cuts are valid)
                acc = np.maximum if largest else np.minimum
                return ("cut", acc.accumulate(c, axis=-1).astype(np.int32), prefix)
            n = self.batch.windows[id(node.args[1])]
            out = np.empty_like(c)
            # Kleene and over the window = the window's smallest prefix cut (largest suffix
            # cut); Kleene or (once) = the largest prefix cut (smallest suffix cut)
            from ehafdi.hypotheses import _kernels

            _kernels.window_extreme(c, n, largest, out)
            return ("cut", out, prefix)
        if isinstance(node, ast.Compare):
            return self.compare(node)
        raise TypeError(f"sweep plan let through {type(node).__name__}")  # a bug

    def combine(self, is_and: bool, a, b):
        G = self.G
        if a[0] == "const" and b[0] == "const":
            return ("const", (a[1] & b[1]) if is_and else (a[1] | b[1]))
        if a[0] == "const":
            a, b = b, a
        if b[0] == "const":
            _, c, prefix = a
            keep = b[1]
            if is_and:  # false & x is false: no grid point holds
                return ("cut", np.where(keep, c, 0 if prefix else G).astype(np.int32), prefix)
            return ("cut", np.where(keep, G if prefix else 0, c).astype(np.int32), prefix)
        (_, ca, pa), (_, cb, pb) = a, b
        assert pa == pb, "planned polarity guarantees one direction"
        # a prefix is an interval [0, c): & shrinks to the smaller; a suffix [c, G): the larger
        take_min = is_and == pa
        return ("cut", (np.minimum if take_min else np.maximum)(ca, cb), pa)

    def compare(self, node: ast.Compare):
        in_left = self.t in _thresholds_in(node.left)
        side, other, op = (
            (node.left, node.right, node.op) if in_left else (node.right, node.left, _FLIP[node.op])
        )  # "side op other", side holds t
        side = _strip(side)
        if isinstance(side, ast.Threshold):
            s = np.asarray(self.const(other), dtype=np.float64)
            # "t op S" at grid index j is "g[j] op S": g[j] < S for j < searchsorted(g, S, left)
            if op in ("<", "<="):
                right = op == "<="
                prefix, nan_cut = True, 0
            else:  # g[j] > S for j >= searchsorted(g, S, right); >= uses left
                right = op == ">"
                prefix, nan_cut = False, self.G  # NaN compares false against every threshold
            if self.lo and s.shape == self.shape and len(self.grid) <= _LINEAR_CUTS:
                from ehafdi.hypotheses import _kernels

                c = np.empty(self.shape, dtype=np.int32)
                c[:, : self.lo] = 0  # never read (the factor is pointwise)
                grid = np.ascontiguousarray(self.grid, dtype=np.float64)
                _kernels.grid_cuts_rows(grid, s, self.lo, right, nan_cut, c)
                return ("cut", c, prefix)
            return ("cut", self._grid_cuts(s, right, nan_cut), prefix)
        return self._count_compare(node, side, other, op)

    def _grid_cuts(self, s: np.ndarray, right: bool, nan_cut: int) -> np.ndarray:
        """The cut of ``s`` in the grid (int32, s's shape): how many grid values lie below."""
        if len(self.grid) <= _LINEAR_CUTS:  # a linear count beats a binary search per sample
            from ehafdi.hypotheses import _kernels

            flat = np.ascontiguousarray(s).reshape(-1)
            c = np.empty(flat.shape, dtype=np.int32)
            grid = np.ascontiguousarray(self.grid, dtype=np.float64)
            _kernels.grid_cuts(grid, flat, right, nan_cut, c)
            return c.reshape(s.shape)
        c = np.searchsorted(self.grid, s, side="right" if right else "left").astype(np.int32)
        nan = np.isnan(s)
        if nan.any():
            c[nan] = nan_cut
        return c

    def _count_compare(self, node: ast.Compare, side: ast.Node, other: ast.Node, op: str):
        """``count(b, n) op K`` with K constant, as a cut."""
        k_value = float(np.asarray(self.batch.value(other)[0]))
        n = self.batch.windows[id(side.args[1])]
        inner = self.cut(side.args[0])
        if inner[0] == "const":  # the counted decision does not depend on t after all
            return ("const", self.const(node))
        _, c, prefix = inner
        fn = {">": float.__gt__, ">=": float.__ge__, "<": float.__lt__, "<=": float.__le__}[op]
        sat = [m for m in range(n + 1) if fn(float(m), k_value)]  # the counts that satisfy it
        if not sat:
            return ("const", np.zeros(self.shape, dtype=bool))
        if op in (">", ">="):  # upward closed: count >= m
            return self.at_least(c, prefix, n, sat[0])
        # downward closed: count <= M is not (count >= M + 1)
        if sat[-1] + 1 > n:
            return ("const", np.ones(self.shape, dtype=bool))
        kind, cc, pp = self.at_least(c, prefix, n, sat[-1] + 1)
        return (kind, cc, not pp) if kind == "cut" else (kind, ~cc)

    def at_least(self, c: np.ndarray, prefix: bool, n: int, m: int):
        """count of true cuts in the window >= m, as a cut."""
        if m <= 0:
            return ("const", np.ones(self.shape, dtype=bool))
        from ehafdi.hypotheses import _kernels

        out = np.empty_like(c)
        # prefix cuts: j holds in >= m samples iff j < the m-th largest cut; suffix: the m-th smallest
        _kernels.window_kth_largest(c, n, m if prefix else n - m + 1, out)
        return ("cut", out, prefix)


# --- the sweep ------------------------------------------------------------------------------


def _check_grid(hyp, grid: Mapping[str, Any], fixed: Mapping[str, float] | None):
    if not isinstance(grid, Mapping) or not grid:
        raise HypothesisError("grid must map at least one threshold name to its values")
    fixed = dict(fixed or {})
    axes = tuple(grid)
    for name in axes:
        if name not in hyp.thresholds:
            raise HypothesisError(
                f"cannot sweep {name}: not a threshold of this hypothesis "
                f"(it has: {', '.join(hyp.thresholds) or 'none'})"
            )
        if name in fixed:
            raise HypothesisError(f"threshold {name} is both swept and fixed")
    values = []
    for name in axes:
        try:
            v = np.asarray(grid[name], dtype=np.float64)
        except (TypeError, ValueError):
            raise HypothesisError(f"grid values of {name} must be numbers") from None
        if v.ndim == 1 and v.size and np.isfinite(v).all():
            hyp.check_params(name, v)
        if v.ndim != 1 or v.size == 0 or not np.isfinite(v).all() or np.any(np.diff(v) <= 0):
            raise HypothesisError(
                f"grid values of {name} must be a non-empty, strictly ascending list of finite numbers"
            )
        values.append(v)
    missing = [t for t in hyp.thresholds if t not in grid and t not in fixed]
    if missing:
        raise HypothesisError(
            f"threshold(s) {', '.join(missing)} neither swept nor fixed (pass fixed={{...}})"
        )
    placeholders = {a: float(v[0]) for a, v in zip(axes, values, strict=True)}  # range-checked
    fixed_values = hyp.check_thresholds({**fixed, **placeholders})
    return axes, tuple(values), {k: fixed_values[k] for k in fixed}


def _reduce(hist: np.ndarray, first: np.ndarray, dims: list[int], n: int):
    """Joint histogram → alarm counts and first alarms on the canonical grid."""
    rows = hist.shape[0]
    h = hist.reshape((rows, *[g + 1 for g in dims]))
    f = first.reshape(h.shape)
    for ax in range(1, len(dims) + 1):
        # suffix sums / minima: grid index j counts every cut tuple u with u > j on each axis
        h = np.flip(np.cumsum(np.flip(h, ax), axis=ax), ax)
        f = np.flip(np.minimum.accumulate(np.flip(f, ax), axis=ax), ax)
    inner = (slice(None),) + (slice(1, None),) * len(dims)
    alarms = h[inner]
    fa = f[inner]
    return alarms, np.where(fa >= n, -1, fa)


def sweep(
    hyp,
    signals: Any,
    grid: Mapping[str, Any],
    *,
    fixed: Mapping[str, float] | None = None,
    window: slice = slice(None),
    rate: float | None = None,
    threads: int | None = None,
) -> Sweep:
    """Alarm and defined counts and first alarms for every run and grid point.

    Parameters
    ----------
    hyp
        The compiled :class:`~ehafdi.hypotheses.compile.Hypothesis`.
    signals
        Mapping residual name → array (*runs, n_samples), or a SignalSet.
    grid
        Swept threshold name → ascending values; the result's grid axes follow this order.
    fixed
        Values of the thresholds not swept.
    window
        The samples counted (a slice of sample indices, step 1); the whole run by default.
    rate
        Samples per second, for duration windows.
    threads
        Threads for blocks of runs (default: the CPU count); the counts do not depend on it.

    Returns
    -------
    Sweep
        ``alarms``, ``defined``, ``first`` of shape (*runs, *grid shape); identical to evaluating
        the hypothesis once per grid point.
    """
    axes, values, fixed_values = _check_grid(hyp, grid, fixed)
    arrays, n, lead, rate = prepare_signals(signals, hyp.residuals, rate)
    if not isinstance(window, slice) or window.step not in (None, 1):
        raise HypothesisError(
            f"window must be a slice of sample indices with step 1, got {window!r}"
        )
    k0, k1, _ = window.indices(n)
    k1 = max(k0, k1)
    window_abs = (k0, k1)
    windows = hyp.fit_windows(n, rate)
    warm = min(hyp.warmup(rate), n)
    the_plan = plan(hyp.tree, axes)
    rows = math.prod(lead)
    flat = {k: np.broadcast_to(v, (*lead, n)).reshape(rows, n) for k, v in arrays.items()}
    # A decision at sample k reads samples k − warm … k only (trailing windows), so a window past
    # the warm-up needs the samples from k0 − warm on: evaluate only those, shift indices back.
    # (not so for a recursion such as cusum: its value at k depends on every earlier sample)
    lo = k0 - warm if k0 > warm and not hyp.stateful else 0
    if lo:
        flat = {k: v[:, lo:k1] for k, v in flat.items()}
        n, k0, k1 = k1 - lo, k0 - lo, k1 - lo
    shape = tuple(len(v) for v in values)
    alarms = np.zeros((rows, *shape), dtype=np.int64)
    defined = np.zeros((rows, *shape), dtype=np.int64)
    first = np.full((rows, *shape), -1, dtype=np.int64)
    grid_of = dict(zip(axes, values, strict=True))

    main0 = max(k0, warm)
    if main0 < k1:
        _main(
            hyp,
            the_plan,
            flat,
            rows,
            n,
            windows,
            fixed_values,
            grid_of,
            axes,
            main0,
            k1,
            alarms,
            first,
            threads,
        )
        defined += k1 - main0  # past the warm-up every sample is defined
    pre1 = min(k1, warm)
    if k0 < pre1:
        _prefix(
            hyp, flat, rows, windows, fixed_values, axes, values, k0, pre1, alarms, defined, first
        )
    if lo:
        first = np.where(first >= 0, first + lo, -1)
    out_shape = lead + shape
    return Sweep(
        axes=axes,
        values=values,
        alarms=alarms.reshape(out_shape),
        defined=defined.reshape(out_shape),
        first=first.reshape(out_shape),
        direct=the_plan.direct,
        reasons={t: r for t, r in the_plan.reasons.items() if t in the_plan.direct and r},
        window=window_abs,
        fixed=fixed_values,
    )


def _main(
    hyp,
    the_plan: Plan,
    flat,
    rows,
    n,
    windows,
    fixed_values,
    grid_of,
    axes,
    k0,
    k1,
    alarms,
    first,
    threads=None,
) -> None:
    """Samples k0..k1-1 (all past the warm-up): one-pass cuts and joint counting."""
    from ehafdi.hypotheses import _kernels

    threads = check_threads(threads)

    direct = the_plan.direct
    onepass = the_plan.onepass
    dims = [len(grid_of[t]) for t in onepass]
    cells = math.prod(g + 1 for g in dims)
    # a factor with no window or latch over its threshold has cuts that depend on their own
    # sample only: they are computed on the counted samples k0..k1 alone
    temporal = ("consec", "once", "latch", "count")
    pointwise = {
        t: not any(
            isinstance(n, ast.Call) and n.func in temporal and t in _thresholds_in(n)
            for node, _ in the_plan.factors[t]
            for n in ast.walk(node)
        )
        for t in onepass
    }
    # blocks of runs: bounded working memory, and at least two per thread to balance them
    chunk = max(1, min(_CHUNK_SAMPLES // n, -(-rows // (2 * threads))))
    for combo in itertools.product(*(range(len(grid_of[t])) for t in direct)):
        thresholds = dict(fixed_values)
        thresholds.update({t: float(grid_of[t][i]) for t, i in zip(direct, combo, strict=True)})
        thresholds.update({t: 0.0 for t in onepass})  # never read: their atoms become cuts
        index = []
        it = iter(combo)
        for name in axes:
            index.append(next(it) if name in direct else slice(None))

        def block(r0: int, r1: int, thresholds=thresholds, index=index) -> None:
            batch = Batch({k: v[r0:r1] for k, v in flat.items()}, thresholds, windows, n)
            sub = (r1 - r0, n)
            psi = np.ones(sub, dtype=bool) if the_plan.rest or not onepass else None
            for node, neg in the_plan.rest:
                data = np.broadcast_to(batch.value(node)[0], sub)
                psi &= ~data if neg else data
            if not onepass:
                hold = psi[:, k0:k1]
                a = hold.sum(axis=1)
                f = np.where(hold.any(axis=1), np.argmax(hold, axis=1) + k0, -1)
                alarms[(slice(r0, r1), *index)] = a
                first[(slice(r0, r1), *index)] = f
                return
            cuts = np.empty((len(onepass), *sub), dtype=np.int32)
            for a, t in enumerate(onepass):
                ev = _Cuts(batch, t, grid_of[t], sub, lo=k0 if pointwise[t] else 0)
                acc = None
                for node, neg in the_plan.factors[t]:
                    cur = ev.cut(node)
                    if neg:
                        cur = (
                            ("const", ~cur[1]) if cur[0] == "const" else ("cut", cur[1], not cur[2])
                        )
                    acc = cur if acc is None else ev.combine(True, acc, cur)
                G = dims[a]
                if acc[0] == "const":  # the factor turned out not to depend on t
                    acc = ("cut", np.where(acc[1], G, 0).astype(np.int32), True)
                _, c, prefix = acc
                # suffix [c, G) is prefix [0, G-c) reversed; only samples k0..k1 are counted
                c = c[:, k0:k1]
                cuts[a][:, k0:k1] = c if prefix else G - c
            if psi is not None:  # threshold-free conjuncts gate every grid point
                cuts[0][:, k0:k1] = np.where(psi[:, k0:k1], cuts[0][:, k0:k1], 0)
            hist = np.zeros((r1 - r0, cells), dtype=np.int64)
            firsts = np.full((r1 - r0, cells), n, dtype=np.int64)
            _kernels.joint_histogram(cuts, np.asarray(dims, dtype=np.int64), k0, k1, hist, firsts)
            a_res, f_res = _reduce(hist, firsts, dims, n)
            for ax, t in enumerate(onepass, start=1):
                if the_plan.polarity[t] != 1:
                    a_res, f_res = np.flip(a_res, ax), np.flip(f_res, ax)
            alarms[(slice(r0, r1), *index)] = a_res
            first[(slice(r0, r1), *index)] = f_res

        # blocks of runs write disjoint rows of integer counts: the thread count changes nothing
        run_blocks(block, rows, chunk, threads)


def _prefix(hyp, flat, rows, windows, fixed_values, axes, values, k0, k1, alarms, defined, first):
    """Samples k0..k1-1 inside the warm-up: direct evaluation, thresholds broadcast on the grid."""
    axes_n = len(values)
    cells = math.prod(len(v) for v in values)
    chunk = max(1, _PREFIX_CELLS // max(1, cells * k1))
    for r0 in range(0, rows, chunk):
        r1 = min(rows, r0 + chunk)
        thresholds = dict(fixed_values)
        for i, (name, v) in enumerate(zip(axes, values, strict=True)):
            # axis i of the grid, then (rows, samples)
            thresholds[name] = v.reshape((1,) * i + (-1,) + (1,) * (axes_n - i - 1) + (1, 1))
        # the decision at k < k1 depends on samples <= k only: evaluate the truncated signals
        batch = Batch({k: v[r0:r1, :k1] for k, v in flat.items()}, thresholds, windows, k1)
        data, und = batch.value(hyp.tree)
        shape = (*tuple(len(v) for v in values), r1 - r0, k1)
        hold = np.broadcast_to(data, shape)[..., k0:k1]
        dfn = np.ones(shape, dtype=bool)
        if und is not None:
            dfn[..., : und.shape[-1]] = ~und
        dfn = dfn[..., k0:k1]
        # move the grid axes behind the rows axis
        order = (axes_n, *range(axes_n))
        a = np.transpose(hold.sum(axis=-1), order)
        d = np.transpose(dfn.sum(axis=-1), order)
        f = np.transpose(np.where(hold.any(axis=-1), np.argmax(hold, axis=-1) + k0, -1), order)
        sl = slice(r0, r1)
        alarms[sl] += a
        defined[sl] += d
        first[sl] = np.where(f >= 0, f, first[sl])
