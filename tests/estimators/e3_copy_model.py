"""A plugin-style declaration of a copy of E3's model (tests/estimators/test_plugin_posloop.py):
its own ``fj``, written like a plugin's, must give E3's residuals bit for bit."""

from __future__ import annotations

from numba import njit

from ehafdi.estimators.dekf import DekfModel, DualEKFEstimator, Output, Param
from ehafdi.estimators.dekf.declarations import eha_pack
from ehafdi.estimators.dekf.estimators import E3Config
from ehafdi.estimators.dekf.lanes import lv, st, sv


@njit(cache=True)
def fj(x, u, th, aux, prm, f, A, Fth, Fu):
    g_m = 981.0 / prm[0]
    ks_nom = 5730.0 * prm[18] / (prm[1] * prm[1])
    ks = ks_nom * (1.0 + lv(th, 0))
    sv(f, 0, lv(x, 1))
    st(A, 0, 1, 1.0)
    st(A, 1, 0, -g_m * ks)
    st(A, 1, 1, -g_m * prm[2])
    st(Fth, 1, 0, -g_m * ks_nom * lv(x, 0))
    sv(f, 1, g_m * (-ks * lv(x, 0) - prm[2] * lv(x, 1) + prm[3] * u))
    sv(Fu, 1, g_m * prm[3])


def _eq(plant, x0, prm):
    from ehafdi.estimators.dekf.models import equilibrium

    return equilibrium("E3", plant, x0, prm)


E3_COPY = DekfModel(
    "E3copy", ("x", "v"), "P_mm", (Param("K", "K_SD"),), fj, (Output("x_m", "x", "K_pfb"),),
    pack=eha_pack, equilibrium=_eq,
)  # fmt: skip


class E3Copy(DualEKFEstimator):
    name = "E3c"
    consumes = ("P_mm", "x_m")
    residuals = ("Rx3c", "K3c")
    Config = E3Config
    model = E3_COPY
