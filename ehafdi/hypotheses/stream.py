"""The streaming evaluator: one sample at a time, the same decisions as the batch evaluator.

Every window node keeps a ring buffer of its last n input values (memory bounded by the windows).
Values are Python floats (IEEE doubles, like numpy's float64) and ``None`` for undefined; window
statistics are computed exactly as the batch kernels do (``mean``: summed oldest first, then divided
by n), so a stream and :meth:`Hypothesis.evaluate` agree to the bit.
"""

from __future__ import annotations

import math
import operator
from collections import deque
from collections.abc import Mapping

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
        for node in ast.walk(hypothesis.tree):
            if isinstance(node, ast.Call) and node.func != "abs":
                n = self._windows[id(node.args[1])]
                self._buffers[id(node)] = deque(maxlen=n)
        self.k = 0

    def reset(self) -> None:
        """Forget every sample pushed (start a new run)."""
        for buf in self._buffers.values():
            buf.clear()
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
        buf = self._buffers[id(node)]
        buf.append(v)
        n = buf.maxlen
        if len(buf) < n:  # window not full: undefined
            return None
        if node.func == "consec":  # Kleene and over the window
            if any(x is False for x in buf):
                return False
            return None if any(x is None for x in buf) else True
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
        raise TypeError(f"no streaming rule for {node.func}")  # a bug: table and code disagree
