"""The abstract syntax tree of a hypothesis expression; every node carries its source span.

The parser (:mod:`ehafdi.hypotheses.parser`) produces a *raw* tree in which every identifier is a
:class:`Name`; the checker (:mod:`ehafdi.hypotheses.check`) returns a *checked* tree in which names
are :class:`Residual` or :class:`Threshold` and window arguments are :class:`Window`. Nodes are
frozen: a pass builds a new tree, it never edits one.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field

from ehafdi.errors import HypothesisError, Span

__all__ = [
    "And",
    "Arith",
    "Call",
    "Compare",
    "Duration",
    "Let",
    "LetDef",
    "Name",
    "Neg",
    "Node",
    "Not",
    "Number",
    "Or",
    "Residual",
    "Threshold",
    "Window",
    "children",
    "dump",
    "resolve_window",
    "walk",
]


@dataclass(frozen=True, eq=False)
class Node:
    """Base of all nodes; ``span`` locates the node's text in its source."""

    span: Span


@dataclass(frozen=True, eq=False)
class Number(Node):
    value: float
    text: str

    @property
    def is_integer_literal(self) -> bool:
        """True when written without a decimal point or exponent (``30``, not ``30.0``)."""
        return self.text.isdigit()


@dataclass(frozen=True, eq=False)
class Duration(Node):
    seconds: float
    text: str


@dataclass(frozen=True, eq=False)
class Name(Node):
    id: str


@dataclass(frozen=True, eq=False)
class Residual(Node):
    name: str


@dataclass(frozen=True, eq=False)
class Threshold(Node):
    name: str
    bare: bool = False  # written as a bare ``T`` and named after the residual it is compared with


@dataclass(frozen=True, eq=False)
class Window(Node):
    """A checked window argument: a sample count, or a duration converted with the rate later."""

    samples: int | None
    seconds: float | None
    text: str

    def resolve(self, rate: float | None) -> int:
        """The window length in samples (``rate`` in Hz is needed for a duration)."""
        return resolve_window(self, rate)


def resolve_window(window: Window, rate: float | None) -> int:
    """The length of ``window`` in samples; a duration is converted with ``rate`` (Hz).

    Raises
    ------
    HypothesisError
        When a duration has no rate, or is not a whole number (≥ 1) of samples at that rate.
    """
    if window.samples is not None:
        return window.samples
    if rate is None:
        raise HypothesisError(
            f"window {window.text} is a duration: it needs the residuals' sample rate (pass rate=...)",
            window.span,
        )
    if not (isinstance(rate, (int, float)) and math.isfinite(rate) and rate > 0):
        raise HypothesisError(f"sample rate must be a positive number of Hz, got {rate!r}")
    exact = window.seconds * rate
    if not math.isfinite(exact) or exact > 2.0**62:
        raise HypothesisError(
            f"window {window.text} is {exact:g} samples at {rate:g} Hz; far longer than any run",
            window.span,
        )
    n = round(exact)
    # a duration must land on a whole sample count; 1e-9 relative absorbs decimal-to-binary rounding
    if n < 1 or abs(exact - n) > 1e-9 * max(1.0, abs(exact)):
        raise HypothesisError(
            f"window {window.text} is {exact:g} samples at {rate:g} Hz; "
            "expected a whole number of samples (at least 1)",
            window.span,
        )
    return n


@dataclass(frozen=True, eq=False)
class Let(Node):
    """A use of a named sub-expression (``let z3 = Rx3 / 0.05`` in a ``.hyp`` file).

    ``span`` is the use; ``body`` is the checked definition, one node shared by every use (so an
    evaluator computes it once); ``definition`` is the span of the name in its ``let`` line.
    """

    name: str
    body: Node
    definition: Span


@dataclass(frozen=True, eq=False)
class LetDef:
    """A raw ``let NAME = expression`` definition: the name, where it is written, its raw AST."""

    name: str
    span: Span
    body: Node
    source: str | None = None  # the text ``span`` and the body's spans refer to, if not the file's
    filename: str | None = None


@dataclass(frozen=True, eq=False)
class Neg(Node):
    operand: Node


@dataclass(frozen=True, eq=False)
class Arith(Node):
    op: str  # one of + - * /
    left: Node
    right: Node


@dataclass(frozen=True, eq=False)
class Compare(Node):
    op: str  # one of > >= < <=
    left: Node
    right: Node


@dataclass(frozen=True, eq=False)
class Not(Node):
    operand: Node


@dataclass(frozen=True, eq=False)
class And(Node):
    left: Node
    right: Node


@dataclass(frozen=True, eq=False)
class Or(Node):
    left: Node
    right: Node


@dataclass(frozen=True, eq=False)
class Call(Node):
    func: str
    args: tuple[Node, ...]
    name_span: Span = field(default=None)  # type: ignore[assignment]


def children(node: Node) -> tuple[Node, ...]:
    """The direct sub-nodes of ``node``, left to right."""
    if isinstance(node, (Neg, Not)):
        return (node.operand,)
    if isinstance(node, Let):
        return (node.body,)
    if isinstance(node, (Arith, Compare, And, Or)):
        return (node.left, node.right)
    if isinstance(node, Call):
        return node.args
    return ()


def walk(node: Node) -> Iterator[Node]:
    """All nodes of the tree under ``node``, pre-order."""
    yield node
    for child in children(node):
        yield from walk(child)


def _label(node: Node) -> str:
    if isinstance(node, Number):
        return f"Number {node.text}"
    if isinstance(node, Duration):
        return f"Duration {node.text}"
    if isinstance(node, Name):
        return f"Name {node.id}"
    if isinstance(node, Residual):
        return f"Residual {node.name}"
    if isinstance(node, Threshold):
        return f"Threshold {node.name}" + (" (bare T)" if node.bare else "")
    if isinstance(node, Window):
        n = f"{node.samples} samples" if node.samples is not None else f"{node.seconds:g} s"
        return f"Window {node.text} ({n})"
    if isinstance(node, (Arith, Compare)):
        return f"{type(node).__name__} {node.op}"
    if isinstance(node, Call):
        return f"Call {node.func}"
    if isinstance(node, Let):
        return f"Let {node.name} (defined at {node.definition.line}:{node.definition.column})"
    return type(node).__name__


def dump(node: Node, indent: str = "") -> str:
    """An indented one-node-per-line rendering of the tree, with ``line:col`` of each node."""
    lines = [f"{indent}{_label(node)}  @{node.span.line}:{node.span.column}"]
    for child in children(node):
        lines.append(dump(child, indent + "  "))
    return "\n".join(lines)
