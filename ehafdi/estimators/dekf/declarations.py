"""The paper's Estimators 1-3 as three dual-EKF model declarations (no numba until a filter runs).

Their equations (``fj``, analytic Jacobians included) are in :mod:`ehafdi.estimators.dekf.models`,
named here by ``"module:name"`` so that building an estimator does not import numba.
"""

from __future__ import annotations

import numpy as np

from ehafdi.estimators.dekf.model import DekfModel, Output, Param

__all__ = ["E1", "E2", "E3", "eha_pack"]

_M = "ehafdi.estimators.dekf.models"


def eha_pack(plant, config) -> np.ndarray:
    """E1-E3's ``prm``: the nominal plant and the config's smoothing widths (``plant_vector``)."""
    from ehafdi.estimators.dekf.models import plant_vector

    return plant_vector(plant, eps_dz=config.eps_dz, eps_sgn=config.eps_sgn, floor=config.floor)


def _equilibrium(name: str):
    def eq(plant, x0: float, prm: np.ndarray) -> np.ndarray:
        from ehafdi.estimators.dekf.models import equilibrium

        return equilibrium(name, plant, x0, prm)

    return eq


K = Param("K", "K_SD", "relative", "tau_K", "sigma0_K")  # K_SD = K_nom (1 + θ_K)
BETA = Param("B", "beta", "log", "tau_beta", "sigma0_beta")  # β = β_nom e^θ_β (β̂ > 0)
X_M = Output("x_m", "x", "K_pfb")  # x_m = K_pfb·x
P_MM = Output("P_mm", "P_m")  # P_mm = P_m

E1 = DekfModel(
    "E1", ("x", "v", "P_m", "d_a", "d_b", "x_n"), "x_c", (K, BETA), f"{_M}:e1_fj", (X_M, P_MM),
    f"{_M}:beta_aux", 1, eha_pack, _equilibrium("E1"), linear_input=True,
)  # fmt: skip
E2 = DekfModel(
    "E2", ("x", "v", "P_m", "d_a", "d_b"), "i_cm", (K, BETA), f"{_M}:e2_fj", (X_M, P_MM),
    f"{_M}:beta_aux", 1, eha_pack, _equilibrium("E2"), linear_input=True,
)  # fmt: skip
E3 = DekfModel(
    "E3", ("x", "v"), "P_mm", (K,), f"{_M}:e3_fj", (X_M,), None, 0, eha_pack,
    _equilibrium("E3"), linear_input=False,
)  # fmt: skip
