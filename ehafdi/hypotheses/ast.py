"""The abstract syntax tree of a hypothesis expression; every node carries its source span.

The parser (:mod:`ehafdi.hypotheses.parser`) produces a *raw* tree in which every identifier is a
:class:`Name`; the checker (:mod:`ehafdi.hypotheses.check`) returns a *checked* tree in which names
are :class:`Residual` or :class:`Threshold` and window arguments are :class:`Window`. Nodes are
frozen: a pass builds a new tree, it never edits one.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field

from ehafdi.errors import Span

__all__ = [
    "And",
    "Arith",
    "Call",
    "Compare",
    "Duration",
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
        from ehafdi.hypotheses.check import resolve_window

        return resolve_window(self, rate)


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
    return type(node).__name__


def dump(node: Node, indent: str = "") -> str:
    """An indented one-node-per-line rendering of the tree, with ``line:col`` of each node."""
    lines = [f"{indent}{_label(node)}  @{node.span.line}:{node.span.column}"]
    for child in children(node):
        lines.append(dump(child, indent + "  "))
    return "\n".join(lines)
