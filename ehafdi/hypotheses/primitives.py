"""The function table of the hypothesis language, as data.

The checker (argument count and kinds), the compiler and streaming evaluator (which kernel), the
docs page and ``ehafdi hyp explain`` all read :data:`FUNCTIONS`; a new primitive is one entry here
plus its kernel.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["BOOL", "FUNCTIONS", "NUM", "PARAM", "WINDOW", "Primitive"]

NUM = "number"
"""A numeric signal (residual, constant, or anything computed from them)."""
BOOL = "decision"
"""A three-valued decision signal (true, false, undefined), e.g. a comparison."""
WINDOW = "window"
"""A literal window: a positive whole number of samples (``30``) or a duration (``30ms``, ``0.5s``)."""
PARAM = "parameter"
"""A constant parameter: a literal number (``0.5``, ``-1``) or a threshold name (``Tnu``), so a
sweep can move it; never a signal. Its admissible range is :attr:`Primitive.ranges`."""


@dataclass(frozen=True)
class Primitive:
    """One function of the language.

    Attributes
    ----------
    name
        How it is called in an expression.
    params
        Parameter names, in order.
    kinds
        The kind of each parameter: :data:`NUM`, :data:`BOOL` or :data:`WINDOW`.
    result
        The kind of the result.
    summary
        One sentence: what it computes at sample k (trailing, causal windows).
    undefined
        When the result is undefined.
    example
        An expression using it.
    ranges
        For each :data:`PARAM` parameter with a restricted range: name → ``(low, low_open, high,
        high_open)``, e.g. ``(0, True, 1, False)`` for 0 < λ ≤ 1. Checked on literals by the
        checker and on threshold values before every evaluation.
    state
        True when the value at k depends on every earlier sample (a recursion such as cusum),
        not only on a bounded trailing window: such a hypothesis cannot be evaluated on a run
        cut short at its start.
    """

    name: str
    params: tuple[str, ...]
    kinds: tuple[str, ...]
    result: str
    summary: str
    undefined: str
    example: str
    ranges: tuple[tuple[str, tuple[float, bool, float, bool]], ...] = ()
    state: bool = False

    @property
    def window(self) -> bool:
        """True for a window function (its last parameter is a window)."""
        return bool(self.kinds) and self.kinds[-1] == WINDOW

    @property
    def lookback(self) -> str:
        """How far back the value at k reads its argument: ``"window"`` (n - 1 samples),
        ``"one"`` (the previous sample), ``"state"`` (every earlier sample) or ``"none"``."""
        if self.state:
            return "state"
        if self.window:
            return "window"
        return "one" if self.name == "rise" else "none"

    @property
    def signature(self) -> str:
        return f"{self.name}({', '.join(self.params)})"


_WARM = "for k < n-1 (window not full) or when any sample in the window is undefined"

FUNCTIONS: dict[str, Primitive] = {
    p.name: p
    for p in (
        Primitive(
            "abs",
            ("x",),
            (NUM,),
            NUM,
            "the absolute value of x[k].",
            "when x[k] is undefined",
            "abs(B1) < 200",
        ),
        Primitive(
            "mean",
            ("x", "n"),
            (NUM, WINDOW),
            NUM,
            "(x[k-n+1] + ... + x[k]) / n, summed oldest first in every evaluator.",
            _WARM,
            "abs(mean(Rp1, 30)) < Tp1",
        ),
        Primitive(
            "min",
            ("x", "n"),
            (NUM, WINDOW),
            NUM,
            "the smallest of x[k-n+1..k].",
            _WARM,
            "min(Rx3, 5) > T",
        ),
        Primitive(
            "max",
            ("x", "n"),
            (NUM, WINDOW),
            NUM,
            "the largest of x[k-n+1..k].",
            _WARM,
            "max(abs(Rp2), 10ms) < T",
        ),
        Primitive(
            "consec",
            ("b", "n"),
            (BOOL, WINDOW),
            BOOL,
            "b held at every sample k-n+1..k (Kleene and over the window: false as soon as one "
            "sample is false).",
            "for k < n-1; otherwise when no sample in the window is false and one is undefined",
            "consec(Rx3 > T, 2)",
        ),
        Primitive(
            "count",
            ("b", "n"),
            (BOOL, WINDOW),
            NUM,
            "the number of samples in k-n+1..k at which b is true (so count(b, 10) >= 3 is "
            "3-of-10 logic).",
            _WARM,
            "count(Rx3 > T, 10) >= 3",
        ),
        Primitive(
            "cusum",
            ("x", "nu"),
            (NUM, PARAM),
            NUM,
            "Page's one-sided CUSUM g[k] = max(0, g[k'] + (x[k] - nu)), g[k'] the value at the "
            "latest earlier sample where x is defined (0 before the first); x - nu is formed "
            "first. Two-sided: cusum(x, nu) > h | cusum(-x, nu) > h.",
            "exactly where x[k] is undefined (the recursion skips those samples)",
            "cusum(Rx1 / 0.05, 0.25) > Tz1",
            state=True,
        ),
        Primitive(
            "ewma",
            ("x", "lam"),
            (NUM, PARAM),
            NUM,
            "z[k] = lam * x[k] + (1 - lam) * z[k'], z[k'] as in cusum (0 before the first "
            "defined sample), 0 < lam <= 1.",
            "exactly where x[k] is undefined (the recursion skips those samples)",
            "ewma(Rx3, 0.1) > T",
            ranges=(("lam", (0.0, True, 1.0, False)),),
            state=True,
        ),
        Primitive(
            "glr",
            ("x", "n"),
            (NUM, WINDOW),
            NUM,
            "the GLR statistic of a mean change of unknown size in unit-variance noise: the "
            "largest over m = 1..n of s_m * s_m / (2m), s_m = x[k] + x[k-1] + ... + x[k-m+1] "
            "summed newest first (ties keep the smaller m).",
            _WARM,
            "glr(Rx1 / 0.05, 200) > T",
        ),
        Primitive(
            "std",
            ("x", "n"),
            (NUM, WINDOW),
            NUM,
            "the population (ddof 0) standard deviation of x[k-n+1..k]: m = mean(x, n), then "
            "sqrt(((x[k-n+1] - m)^2 + ... + (x[k] - m)^2) / n), summed oldest first.",
            _WARM,
            "std(Rp2, 100) > T",
        ),
        Primitive(
            "once",
            ("b", "n"),
            (BOOL, WINDOW),
            BOOL,
            "b held at some sample of k-n+1..k (Kleene or over the window: true as soon as one "
            "sample is true).",
            "for k < n-1; otherwise when no sample in the window is true and one is undefined",
            "once(Rx3 > T, 50)",
        ),
        Primitive(
            "rise",
            ("b",),
            (BOOL,),
            BOOL,
            "b[k] & ~b[k-1] in Kleene logic: b true now and false at the previous sample.",
            "at k = 0; otherwise when neither b[k] is false nor b[k-1] is true and one of them "
            "is undefined",
            "rise(Rx3 > T)",
        ),
        Primitive(
            "latch",
            ("b",),
            (BOOL,),
            BOOL,
            "true from the first sample at which b is true to the end of the run (a permanent "
            "alarm); before that, b[k] itself.",
            "before b is first true, where b[k] is undefined",
            "latch(cusum(Rx1 / 0.05, 0.25) > T)",
            state=True,
        ),
    )
}


def function_table_markdown() -> str:
    """The function reference table of ``docs/hypotheses.md``, generated from :data:`FUNCTIONS`.

    A test checks the docs page holds exactly this text.
    """
    lines = [
        "| function | arguments | result | value at sample k | undefined | example |",
        "|---|---|---|---|---|---|",
    ]
    for p in FUNCTIONS.values():
        ranges = dict(p.ranges)
        args = ", ".join(
            f"{name}: {kind}" + (f" ({range_text(name, ranges[name])})" if name in ranges else "")
            for name, kind in zip(p.params, p.kinds, strict=True)
        )
        lines.append(
            f"| `{p.signature}` | {args} | {p.result} | {p.summary} | {p.undefined} | "
            f"`{p.example}` |"
        )
    return "\n".join(lines)


def range_text(name: str, bounds: tuple[float, bool, float, bool]) -> str:
    """``0 < lam <= 1`` for ``("lam", (0, True, 1, False))``."""
    lo, lo_open, hi, hi_open = bounds
    return f"{lo:g} {'<' if lo_open else '<='} {name} {'<' if hi_open else '<='} {hi:g}"


def in_range(value: float, bounds: tuple[float, bool, float, bool]) -> bool:
    """Whether ``value`` lies in ``bounds`` (NaN never does)."""
    lo, lo_open, hi, hi_open = bounds
    above = value > lo if lo_open else value >= lo
    below = value < hi if hi_open else value <= hi
    return bool(above and below)
