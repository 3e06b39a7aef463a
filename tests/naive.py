"""Slow, plain-loop reference implementations that the fast kernels are tested against.

Each section belongs to one part of ehafdi; keep them readable rather than fast.
"""

from __future__ import annotations

# --- plant (one RK4 step, reference input) ------------------------------------------------------

# --- estimators (one EKF predict/update, van Loan by quadrature) --------------------------------

# --- hypotheses (a loop interpreter of the expression semantics) --------------------------------
