"""Checked AST → :class:`Hypothesis`, a compiled evaluator whose thresholds stay symbolic.

The batch evaluator is :mod:`ehafdi.hypotheses.batch`, the streaming one
:mod:`ehafdi.hypotheses.stream`, the one-pass sweeps :mod:`ehafdi.hypotheses.sweep`; this module
ties them to one checked tree.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping
from typing import Any

import numpy as np

from ehafdi.errors import HypothesisError
from ehafdi.hypotheses import ast
from ehafdi.hypotheses.batch import Batch, check_threads, prepare_signals, run_blocks
from ehafdi.hypotheses.check import check, kind_of
from ehafdi.hypotheses.parser import parse
from ehafdi.hypotheses.primitives import FUNCTIONS, PARAM, in_range, range_text
from ehafdi.hypotheses.stream import Stream
from ehafdi.hypotheses.sweep import plan as sweep_plan
from ehafdi.hypotheses.sweep import sweep as run_sweep

__all__ = ["Hypothesis", "compile_hypothesis", "prepare_signals"]

_EVAL_CHUNK = 1 << 18  # samples per block of runs: ~2 MB float arrays (L2/L3), ~0.15 ms Python each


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
        seen: dict[int, ast.Window] = {}
        for n in ast.walk(tree):  # a let used twice is walked twice: keep each window once
            if isinstance(n, ast.Window):
                seen.setdefault(id(n), n)
        self.windows: tuple[ast.Window, ...] = tuple(seen.values())
        lets: dict[str, ast.Let] = {}
        for n in ast.walk(tree):
            if isinstance(n, ast.Let):
                lets.setdefault(n.name, n)
        self.lets: tuple[ast.Let, ...] = tuple(lets.values())
        # threshold → the (function, parameter, range) of every constant parameter it sets
        self.param_ranges: dict[str, list[tuple[str, str, tuple[float, bool, float, bool]]]] = {}
        for n in ast.walk(tree):
            if not isinstance(n, ast.Call):
                continue
            prim = FUNCTIONS[n.func]
            bounds = dict(prim.ranges)
            for arg, kind, param in zip(n.args, prim.kinds, prim.params, strict=True):
                if kind == PARAM and isinstance(arg, ast.Threshold) and param in bounds:
                    entry = (prim.name, param, bounds[param])
                    if entry not in self.param_ranges.setdefault(arg.name, []):
                        self.param_ranges[arg.name].append(entry)
        self.stateful: bool = any(
            isinstance(n, ast.Call) and FUNCTIONS[n.func].state for n in ast.walk(tree)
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
        memo: dict[int, int] = {}

        def warm(node: ast.Node) -> int:
            if id(node) in memo:
                return memo[id(node)]
            kids = ast.children(node)
            inner = max((warm(c) for c in kids if not isinstance(c, ast.Window)), default=0)
            if isinstance(node, ast.Call):
                back = FUNCTIONS[node.func].lookback
                if back == "window":
                    inner += windows[id(node.args[-1])] - 1
                elif back == "one":  # rise: undefined at sample 0 (no previous sample)
                    inner += 1
            memo[id(node)] = inner
            return inner

        return warm(self.tree)

    def lookback(self, rate: float | None = None) -> int | None:
        """How many samples before k the decision at k reads (trailing windows), or ``None``
        when it depends on every earlier sample (cusum, ewma, latch): then a run must be
        evaluated from its first sample, never from a slice that starts later."""
        if self.stateful:
            return None
        return self.warmup(rate)

    def check_windows(self, n_samples: int, rate: float | None = None) -> dict[int, int]:
        """Resolve the windows and reject any longer than a run of ``n_samples`` samples.

        Call it before any work (simulation, allocation): a window longer than the run is
        undefined at every sample and would only cost memory.

        Raises
        ------
        HypothesisError
            Located at the window, naming its length in samples and the run's length.
        """
        windows = self.resolve_windows(rate)
        for w in self.windows:
            n = windows[id(w)]
            if n > n_samples:
                at = "" if w.samples is not None else f" ({n} samples at {rate:g} Hz)"
                raise self.located(
                    HypothesisError(
                        f"window {w.text}{at} is longer than the run ({n_samples} samples): "
                        "the decision would be undefined at every sample",
                        w.span,
                    )
                )
        return windows

    def fit_windows(self, n_samples: int, rate: float | None = None) -> dict[int, int]:
        """The windows in samples, each clamped to ``n_samples + 1``.

        A window longer than the run is undefined at every sample of it, and so is one of
        ``n_samples + 1``: the same decisions, with memory bounded by the run (a window of 10⁹
        samples costs nothing). Studies that want such a window rejected call
        :meth:`check_windows` first.
        """
        return {k: min(v, n_samples + 1) for k, v in self.resolve_windows(rate).items()}

    def check_params(self, name: str, values: Any) -> None:
        """Reject threshold values outside the range of a parameter they set (e.g. ewma's lam)."""
        for func, param, bounds in self.param_ranges.get(name, ()):
            for v in np.atleast_1d(np.asarray(values, dtype=np.float64)).ravel():
                if not in_range(float(v), bounds):
                    raise HypothesisError(
                        f"threshold {name} = {float(v):g} sets {func}()'s {param}; expected "
                        f"{range_text(param, bounds)}"
                    )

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
                self.check_params(name, v)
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
        threads = check_threads(threads)
        arrays, n, lead, rate = prepare_signals(signals, self.residuals, rate)
        windows = self.fit_windows(n, rate)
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
        return run_sweep(
            self, signals, grid, fixed=fixed, window=window, rate=rate, threads=threads
        )

    def sweep_plan(self, names: tuple[str, ...] | list[str]) -> dict[str, str | None]:
        """For each swept threshold: None when it sweeps in one pass, else why it is direct."""
        return sweep_plan(self.tree, tuple(names)).reasons


def compile_hypothesis(
    text: str,
    residuals: Any = None,
    filename: str | None = None,
    lets: Mapping[str, str] | None = None,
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
    lets
        Named sub-expressions, name → expression text (``{"z3": "Rx3 / 0.05"}``); an error
        inside one is located in its own text. ``.hyp`` files write them as ``let`` lines.

    Raises
    ------
    HypothesisError
        Syntax, name, kind or window errors, located in ``text``.
    """
    if not isinstance(text, str):
        raise HypothesisError(f"a hypothesis must be text, got {type(text).__name__}")
    if residuals is not None:
        residuals = tuple(residuals)
    defs = _inline_lets(lets, residuals)
    tree = check(parse(text, filename), residuals, text, filename, defs)
    assert kind_of(tree) == "decision"
    return Hypothesis(text, tree, filename)


def _inline_lets(lets: Mapping[str, str] | None, residuals: Collection[str] | None):
    """``name → text`` lets as raw definitions, each parsed (and its errors located) alone."""
    from ehafdi.errors import Span

    if lets is None:
        return ()
    if not isinstance(lets, Mapping):
        raise HypothesisError(f"lets must map a name to an expression, got {type(lets).__name__}")
    defs = []
    for name, body in lets.items():
        where = f"<let {name}>"
        if not isinstance(name, str) or not name.isidentifier() or not isinstance(body, str):
            raise HypothesisError(f"let {name!r}: expected an identifier mapped to an expression")
        raw = parse(body, where)
        defs.append(ast.LetDef(name, Span(0, len(body), 1, 1), raw, body, where))
    return tuple(defs)
