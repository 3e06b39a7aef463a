"""The streaming evaluator: one sample at a time, the same decisions as the batch evaluator.

Every window node keeps a ring buffer of its last n input values (memory bounded by the windows);
the recursive functions keep their state (cusum's g, ewma's z, rise's previous decision, latch's
flag), and a ``let`` body shared by several uses is evaluated once per sample.
Values are Python floats (IEEE doubles, like numpy's float64) and ``None`` for undefined; window
statistics are computed exactly as the batch kernels do (``mean``: summed oldest first, then divided
by n), so a stream and :meth:`Hypothesis.evaluate` agree to the bit.
"""

from __future__ import annotations

import math
import operator
from collections import deque
from collections.abc import Mapping
from typing import Any

from ehafdi.errors import HypothesisError
from ehafdi.hypotheses import ast

__all__ = ["Stream"]


def _div(a: float, b: float) -> float:
    """IEEE division (numpy's float64 semantics): x/0 is ±inf, 0/0 and nan/0 are nan."""
    if b == 0.0:
        if a == 0.0 or a != a:
            return math.nan
        return math.copysign(math.inf, a) * math.copysign(1.0, b)
    return a / b


_ARITH = {"+": operator.add, "-": operator.sub, "*": operator.mul, "/": _div}
_CMP = {">": operator.gt, ">=": operator.ge, "<": operator.lt, "<=": operator.le}


class Stream:
    """Sample-by-sample decisions of one compiled hypothesis (build with ``Hypothesis.stream``).

    ``push(sample)`` takes a mapping residual name → float for the next sample and returns the
    decision there (an undefined decision is False). ``k`` is the number of samples pushed.
    """

    def __init__(self, hypothesis, thresholds: Mapping[str, float], windows: Mapping[int, int]):
        self._hyp = hypothesis
        self._thresholds = dict(thresholds)
        self._windows = dict(windows)
        self._buffers: dict[int, deque] = {}
        self._recursive: dict[int, ast.Call] = {}
        for node in ast.walk(hypothesis.tree):
            if not isinstance(node, ast.Call) or id(node) in self._buffers:
                continue
            if node.func in _WINDOWED:
                n = self._windows[id(node.args[1])]
                self._buffers[id(node)] = deque(maxlen=n)
            elif node.func in _INITIAL:
                self._recursive[id(node)] = node
        self._state: dict[int, Any] = {}
        self._step: dict[int, Any] = {}  # values of let bodies at the current sample
        self.reset()

    def reset(self) -> None:
        """Forget every sample pushed (start a new run)."""
        for buf in self._buffers.values():
            buf.clear()
        self._state = {key: _INITIAL[node.func] for key, node in self._recursive.items()}
        self.k = 0

    def push(self, sample: Mapping[str, float]) -> bool:
        """The decision at the next sample.

        Parameters
        ----------
        sample
            Residual name → value at this sample (every name in ``hypothesis.residuals``).
        """
        return self.value(sample) is True

    def value(self, sample: Mapping[str, float]) -> bool | None:
        """Like :meth:`push`, but returns the three-valued decision (None = undefined)."""
        values: dict[str, float] = {}
        for name in self._hyp.residuals:
            if name not in sample:
                raise HypothesisError(f"missing residual {name!r} in the pushed sample")
            values[name] = float(sample[name])
        self._step.clear()
        result = self._eval(self._hyp.tree, values)
        self.k += 1
        return result

    def _eval(self, node: ast.Node, values: dict[str, float]):
        if isinstance(node, ast.Residual):
            return values[node.name]
        if isinstance(node, ast.Number):
            return node.value
        if isinstance(node, ast.Threshold):
            return self._thresholds[node.name]
        if isinstance(node, ast.Let):  # a shared body: evaluated (and its state advanced) once
            key = id(node.body)
            if key not in self._step:
                self._step[key] = self._eval(node.body, values)
            return self._step[key]
        if isinstance(node, ast.Neg):
            v = self._eval(node.operand, values)
            return None if v is None else -v
        if isinstance(node, (ast.Arith, ast.Compare)):
            # both sides are always evaluated: window buffers below must see every sample
            a, b = self._eval(node.left, values), self._eval(node.right, values)
            if a is None or b is None:
                return None
            table = _ARITH if isinstance(node, ast.Arith) else _CMP
            return table[node.op](a, b)
        if isinstance(node, ast.Not):
            v = self._eval(node.operand, values)
            return None if v is None else not v
        if isinstance(node, ast.And):
            a, b = self._eval(node.left, values), self._eval(node.right, values)
            if a is False or b is False:
                return False
            return None if a is None or b is None else True
        if isinstance(node, ast.Or):
            a, b = self._eval(node.left, values), self._eval(node.right, values)
            if a is True or b is True:
                return True
            return None if a is None or b is None else False
        if isinstance(node, ast.Call):
            return self._call(node, values)
        raise TypeError(f"not a checked AST node: {node!r}")  # a bug, not a user error

    def _call(self, node: ast.Call, values: dict[str, float]):
        v = self._eval(node.args[0], values)
        if node.func == "abs":
            return None if v is None else abs(v)
        if node.func in _INITIAL:
            return self._recursion(node, v, values)
        buf = self._buffers[id(node)]
        buf.append(v)
        n = buf.maxlen
        if len(buf) < n:  # window not full: undefined
            return None
        if node.func == "consec":  # Kleene and over the window
            if any(x is False for x in buf):
                return False
            return None if any(x is None for x in buf) else True
        if node.func == "once":  # Kleene or over the window
            if any(x is True for x in buf):
                return True
            return None if any(x is None for x in buf) else False
        if any(x is None for x in buf):
            return None
        if node.func == "mean":
            s = 0.0
            for x in buf:  # oldest first, the batch kernel's order
                s += x
            return s / n
        if node.func in ("min", "max"):
            it = iter(buf)
            acc = next(it)
            for x in it:  # a newer sample replaces only when strictly smaller (larger)
                if (x > acc) if node.func == "max" else (x < acc):
                    acc = x
            return acc
        if node.func == "count":
            return float(sum(1 for x in buf if x is True))
        if node.func == "glr":
            s = 0.0
            best = 0.0
            for m, x in enumerate(reversed(buf), start=1):  # newest first, the kernel's order
                s += x
                g = s * s / (2.0 * m)
                if m == 1 or g > best:
                    best = g
            return best
        if node.func == "std":
            s = 0.0
            for x in buf:
                s += x
            mu = s / n
            q = 0.0
            for x in buf:
                d = x - mu
                q += d * d
            return math.sqrt(q / n)
        raise TypeError(f"no streaming rule for {node.func}")  # a bug: table and code disagree

    def _recursion(self, node: ast.Call, v, values: dict[str, float]):
        """cusum, ewma, rise, latch: one step of the recursion, its state kept per node."""
        key = id(node)
        state = self._state[key]
        if node.func == "rise":
            self._state[key] = v
            if state is _START:  # no previous sample
                return None
            if v is False or state is True:
                return False
            return None if v is None or state is None else True
        if node.func == "latch":
            if state:
                return True
            if v is True:
                self._state[key] = True
            return v
        if v is None:  # undefined: skipped, the state carries over
            return None
        p = self._eval(node.args[1], values)
        if node.func == "cusum":
            t = state + (v - p)
            g = 0.0 if t < 0.0 else t  # max(0, t) with a NaN kept, as in the kernel
        else:  # ewma
            g = p * v + (1.0 - p) * state
        self._state[key] = g
        return g


_START = object()  # rise's state before the first sample
_INITIAL: dict[str, Any] = {"cusum": 0.0, "ewma": 0.0, "rise": _START, "latch": False}
_WINDOWED = ("mean", "min", "max", "consec", "count", "glr", "std", "once")
