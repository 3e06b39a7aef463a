"""Plugin files the CLI tests write into temporary plugin directories."""

from __future__ import annotations

import textwrap
from pathlib import Path

# Rdx = x_m − x_c: under F1 (a bias on x_m only, common noise) it shifts by exactly the bias.
DIFF = """
import numpy as np
from ehafdi.estimators import Estimator

class Diff(Estimator):
    name = "Dx"
    consumes = ("x_m", "x_c")
    residuals = ("Rdx",)

    def run(self, measurements):
        u = self.inputs(measurements)
        return self.output((u["x_m"] - u["x_c"])[:, None, :], u)

def register(registry):
    registry.add(Diff)
"""

RAISES = """
def register(registry):
    raise RuntimeError("boom in register")
"""

WRONG_SHAPE = """
import numpy as np
from ehafdi.estimators import Estimator
from ehafdi.signals import SignalSet

class Wrong(Estimator):
    name = "Wrong"
    consumes = ("x_m",)
    residuals = ("Rw",)

    def run(self, measurements):
        u = self.inputs(measurements)
        return SignalSet(self.residuals, u.values[:, :, 1:], u.dt)  # one sample short

def register(registry):
    registry.add(Wrong)
"""


def plugin_dir(root: Path, **files: str) -> Path:
    """``root`` with one ``<name>.py`` per keyword."""
    root.mkdir(parents=True, exist_ok=True)
    for name, text in files.items():
        (root / f"{name}.py").write_text(textwrap.dedent(text))
    return root
