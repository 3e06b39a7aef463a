"""The paper's constants, defined once: residual names, Table 1 faults, Table 2, Table 3.

Plain data (tuples, dicts of numbers and strings); this module imports nothing of ehafdi, so
any layer may read it. ``ehafdi.scenario.FAULTS`` is built from :data:`TABLE1`, the D-matrix
report compares with :data:`TABLE2`, the logic report with :data:`TABLE3`.
"""

from __future__ import annotations

__all__ = ["RESIDUALS", "ROC_MAGNITUDES", "TABLE1", "TABLE2", "TABLE3"]

RESIDUALS: tuple[str, ...] = ("Rx1", "Rp1", "K1", "B1", "Rx2", "Rp2", "K2", "B2", "Rx3", "K3")
"""The residuals of the paper's Estimators 1-3, in Table 2's column order."""

TABLE1: dict[str, tuple[str, str, str, tuple[float, ...], str]] = {
    # code: (faulty channel or parameter, kind, unit, magnitudes (range and step, without 0), what)
    "F1": ("x_m", "bias", "V", (0.03, 0.05, 0.07, 0.09, 0.11), "LVDT bias"),
    "F2": ("P_mm", "bias", "ksc", (1.0, 2.0, 3.0, 4.0, 5.0), "pressure-sensor bias"),
    "F3": ("i_cm", "bias", "mA", (0.2, 0.4, 0.6, 0.8, 1.0), "current-sensor bias"),
    "F4": ("K_SD", "parameter", "kgf·m/deg", (20.0, 40.0, 60.0, 80.0, 100.0), "seal stiffness up"),
    "F5": (
        "beta",
        "parameter",
        "kgf/cm²",
        (-400.0, -800.0, -1200.0, -1600.0, -2000.0),
        "bulk modulus down",
    ),
}
"""Table 1's faults F1-F5: channel or parameter, kind, unit, magnitudes, description."""

TABLE2: dict[str, tuple[int, ...]] = {
    # the paper's Table 2, columns RESIDUALS
    "F1": (1, 0, 1, 0, 1, 1, 1, 0, 1, 1),
    "F2": (1, 1, 1, 0, 1, 1, 1, 0, 1, 1),
    "F3": (0, 0, 0, 0, 1, 1, 1, 1, 0, 0),
    "F4": (1, 1, 1, 0, 1, 1, 1, 0, 1, 1),
    "F5": (0, 0, 0, 1, 0, 0, 0, 1, 0, 0),
    "NF": (0, 0, 0, 0, 0, 0, 0, 0, 0, 0),
}
"""The paper's D-matrix (Table 2): fault → 0/1 per residual of :data:`RESIDUALS`."""

TABLE3: dict[str, str] = {
    # the paper's Table 3, overbars written ¬
    "F1": "Rx3·¬Rp1·¬B1",
    "F2 or F4": "Rx3·Rp1",
    "F3": "¬Rx1·Rx2·Rp2",
    "F5": "B1",
}
"""The paper's isolation logic (Table 3): fault group → conjunction of residual tests."""

ROC_MAGNITUDES: dict[str, tuple[float, ...]] = {
    "F1": (0.07, 0.09),  # Tables 4 and 5, Figures 7 and 8
    "F2": (2.0,),  # Figure 12
    "F4": (60.0,),  # Figure 13
}
"""The magnitudes the paper's joint ROCs use; other faults default to their smallest one."""
