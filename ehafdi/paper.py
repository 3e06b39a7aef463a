"""The paper's constants, defined once: residual names, Tables 1-6, the figures' fault cases.

Plain data (tuples, dicts of numbers and strings); this module imports nothing of ehafdi, so
any layer may read it. ``ehafdi.scenario.FAULTS`` is built from :data:`TABLE1`, the D-matrix
report compares with :data:`TABLE2`, the logic report with :data:`TABLE3`.
"""

from __future__ import annotations

__all__ = [
    "DH1_ABS_TEXT",
    "DH2_TARGETS",
    "FIGURE_CASES",
    "K3_SIGN_CASE",
    "RESIDUALS",
    "RESIDUAL_ROC_MAGNITUDES",
    "ROC_MAGNITUDES",
    "TABLE1",
    "TABLE2",
    "TABLE3",
    "TABLE4",
    "TABLE5",
    "TABLE6",
    "TABLE6_FAS",
]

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

# --- the numbers the paper report sets beside ours (Tables 4-6, the figures' cases) ---

FIGURE_CASES: dict[str, tuple[str, float]] = {
    # the paper's own magnitudes for its residual figures (F4 = +150 is beyond Table 1's +100)
    "fig3": ("F1", 0.09),
    "fig4": ("F5", -1200.0),
    "fig10": ("F2", 5.0),
    "fig11": ("F4", 150.0),
}
"""Figures 3, 4, 10, 11: the fault case whose residuals each shows."""

RESIDUAL_ROC_MAGNITUDES: tuple[float, ...] = (0.03, 0.05, 0.07, 0.09, 0.11)
"""Figures 5 and 6: F1 magnitudes of the single-residual ROCs of Rx3 and Rx1 [V]."""

K3_SIGN_CASE: tuple[str, float] = ("F2", -5.0)
"""§4.3: "for negative bias in fault F2 the K_SD estimate decreases (K3 positive)"; −5 ksc is
the mirror of Table 1's largest F2 (outside its 0 ... +5 range, marked so)."""

# (Tx3, Tp1) → (P_D, P_FA) as printed; rows Tx3, columns Tp1 in the paper's order
TABLE4: dict[tuple[float, float], tuple[float, float]] = {
    (0.06, 2.4): (0.91, 0.08),
    (0.06, 2.1): (0.898, 0.105),
    (0.06, 1.8): (0.895, 0.095),
    (0.06, 1.5): (0.913, 0.103),
    (0.06, 1.2): (0.853, 0.098),
    (0.055, 2.4): (0.975, 0.193),
    (0.055, 2.1): (0.978, 0.17),
    (0.055, 1.8): (0.968, 0.195),
    (0.055, 1.5): (0.958, 0.173),
    (0.055, 1.2): (0.928, 0.148),
}
"""Table 4: DH1 at F1 = +0.07 V, FAS {NF}."""

TABLE5: dict[tuple[float, float], tuple[float, float]] = {
    (0.065, 3.0): (0.94, 0.03),
    (0.065, 2.7): (0.925, 0.018),
    (0.065, 2.1): (0.955, 0.033),
    (0.065, 1.8): (0.955, 0.045),
    (0.065, 1.5): (0.95, 0.043),
    (0.06, 3.0): (0.99, 0.093),
    (0.06, 2.7): (0.983, 0.09),
    (0.06, 2.1): (0.975, 0.098),
    (0.06, 1.8): (0.988, 0.06),
    (0.06, 1.5): (0.988, 0.123),
}
"""Table 5: DH1 at F1 = +0.09 V, FAS {NF}."""

TABLE6: dict[tuple[float, float], tuple[float, float]] = {
    # the paper's header names the columns "Thresholds for Rp2"; DH1 reads Rp1
    (0.065, 1.1): (0.843, 0.095),
    (0.065, 1.0): (0.803, 0.038),
    (0.06, 1.1): (0.88, 0.093),
    (0.06, 1.0): (0.843, 0.045),
    (0.055, 1.1): (0.915, 0.075),
    (0.055, 1.0): (0.855, 0.055),
    (0.05, 1.1): (0.91, 0.09),
    (0.05, 1.0): (0.845, 0.063),
    (0.025, 1.1): (0.923, 0.088),
    (0.025, 1.0): (0.855, 0.035),
    (0.01, 1.1): (0.933, 0.093),
    (0.01, 1.0): (0.86, 0.058),
}
"""Table 6: DH1 at F1 = +0.09 V with F2 = +5 ksc the only FAS case."""

TABLE6_FAS: tuple[str, float] = ("F2", 5.0)
"""Table 6's false-alarm set: F2 = +5 ksc only."""

DH1_ABS_TEXT = """\
# DH1 with |Rx3| (a variant, not the paper's form): the paper's Table 6 remark
# "Rx3 is highly affected by fault F2" holds for |Rx3|, not for the signed Rx3 of Eq. 3.
hypothesis DH1_abs targets F1
  consec(abs(Rx3) > Tx3, 2) & abs(mean(Rp1, 30)) < Tp1 & abs(B1) < 200
note variant of DH1: abs(Rx3) replaces the signed Rx3 (not the paper's form)
sweep Tx3 = 0.01, 0.025, 0.05, 0.055, 0.06, 0.065
sweep Tp1 = 1.0, 1.1
"""
"""The ``|Rx3|`` form of DH1 used for Table 6's variant (built here, not shipped as a file)."""

DH2_TARGETS: tuple[tuple[str, float], ...] = (("F2", 2.0), ("F4", 60.0))
"""Figures 12 and 13."""
