"""The declaration: the model (states, input, output, parameters, equations) and its estimator."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ehafdi.estimators.dekf import DekfConfig, DekfModel, DualEKFEstimator, Output, Param
from ehafdi.estimators.dekf.declarations import eha_pack


def _equilibrium(plant, x0: float, prm: np.ndarray) -> np.ndarray:
    # E1's steady state without the valve's d_a, d_b (here the spool follows the current)
    from ehafdi.estimators.dekf.models import equilibrium

    x = equilibrium("E1", plant, x0, prm)
    return x[[0, 1, 2, 5]].copy()


POSLOOP = DekfModel(
    name="posloop",
    states=("x", "v", "P_m", "x_n"),
    input="x_c",
    params=(
        Param("K", "K_SD", "relative", "tau_K", "sigma0_K"),  # K_SD = K_nom (1 + θ_K)
        Param("B", "beta", "log", "tau_beta", "sigma0_beta"),  # β = β_nom e^θ_β
    ),
    fj="ehafdi_posloop.equations:fj",
    outputs=(Output("P_mm", "P_m"),),  # only the pressure is measured
    aux_fn="ehafdi_posloop.equations:aux",
    n_aux=1,
    pack=eha_pack,  # ehafdi's packed plant vector (the indices equations.py reads)
    equilibrium=_equilibrium,
    linear_input=True,  # x_c is exact: interpolated over a filter period
)


@dataclass(frozen=True)
class PosLoopConfig(DekfConfig):
    """Tunables of Q1 (states x v P_m x_n): E1's densities for the states it shares."""

    q_c: tuple[float, ...] = (2e-10, 2e-6, 2e-3, 2e-10)
    p0: tuple[float, ...] = (1e-4, 1e-2, 1.0, 1e-4)
    substeps: int = 2
    eps_dz: float = 0.002


class PosLoop(DualEKFEstimator):
    """Q1: the position loop driven by x_c, measuring only P_mm (a dual EKF on ehafdi's engine)."""

    name = "Q1"
    consumes = ("x_c", "P_mm")
    residuals = ("Rpq", "Kq", "Bq")
    Config = PosLoopConfig
    model = POSLOOP
