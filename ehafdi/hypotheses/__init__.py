"""The detection-hypothesis language: text → parse tree → AST → checked AST → compiled evaluator.

Stages you can call one at a time: :func:`parse_tree` (lark tree), :func:`parse` (raw AST),
:func:`check` (names, kinds, windows), :func:`compile_hypothesis` (a :class:`Hypothesis` with
``evaluate``, ``stream`` and ``sweep``). ``.hyp`` files: :func:`load_hyp`. This package never imports
the estimators or the residual bank: it works on any mapping of residual name → array.
"""

from ehafdi.hypotheses.check import check, threshold_for
from ehafdi.hypotheses.compile import Hypothesis, compile_hypothesis
from ehafdi.hypotheses.files import PAPER_RESIDUALS, HypFile, load_hyp, parse_hyp
from ehafdi.hypotheses.parser import parse, parse_tree
from ehafdi.hypotheses.primitives import FUNCTIONS, Primitive
from ehafdi.hypotheses.stream import Stream
from ehafdi.hypotheses.sweep import Sweep

__all__ = [
    "FUNCTIONS",
    "PAPER_RESIDUALS",
    "HypFile",
    "Hypothesis",
    "Primitive",
    "Stream",
    "Sweep",
    "check",
    "compile_hypothesis",
    "load_hyp",
    "parse",
    "parse_hyp",
    "parse_tree",
    "threshold_for",
]
