"""The function table of the hypothesis language, as data.

The checker (argument count and kinds), the compiler and streaming evaluator (which kernel), the
docs page and ``ehafdi hyp explain`` all read :data:`FUNCTIONS`; a new primitive is one entry here
plus its kernel.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["BOOL", "FUNCTIONS", "NUM", "WINDOW", "Primitive"]

NUM = "number"
"""A numeric signal (residual, constant, or anything computed from them)."""
BOOL = "decision"
"""A three-valued decision signal (true, false, undefined), e.g. a comparison."""
WINDOW = "window"
"""A literal window: a positive whole number of samples (``30``) or a duration (``30ms``, ``0.5s``)."""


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
    """

    name: str
    params: tuple[str, ...]
    kinds: tuple[str, ...]
    result: str
    summary: str
    undefined: str
    example: str

    @property
    def window(self) -> bool:
        """True for a window function (its last parameter is a window)."""
        return bool(self.kinds) and self.kinds[-1] == WINDOW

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
        args = ", ".join(f"{name}: {kind}" for name, kind in zip(p.params, p.kinds, strict=True))
        lines.append(
            f"| `{p.signature}` | {args} | {p.result} | {p.summary} | {p.undefined} | "
            f"`{p.example}` |"
        )
    return "\n".join(lines)
