"""The model's equations and analytic Jacobians, written once for both of the engine's kernels.

States ``x v P_m x_n``, input ``u = x_c``, θ = (θ_K, θ_β); ``prm`` is ehafdi's packed plant vector
(``ehafdi.estimators.dekf.models.plant_vector``). The position loop's PI controller gives the
current ``i_c = K_v (x_n + K_p K_pfb x_c)``; the valve is quasi-static, spool ``d = r k_s i_c``
through the softplus-smoothed dead zone ``s(d)``; flow ``Q = C_o s √max(P_s − P_m tanh(s/ε), floor)``::

    dx/dt   = v
    dv/dt   = g/m (−k_s x − b v + a P_m),            k_s = 5730 K_SD / l_T²
    dP_m/dt = 4β/V (Q − a v − C_2g P_m)
    dx_n/dt = K_pfb (−K_i x − K_p v + K_i x_c)
"""

from __future__ import annotations

import math

from numba import njit

from ehafdi.estimators.dekf.lanes import lv, sel, st, sv, vmap, vmax, vsqrt

# indices into ehafdi's packed plant vector
_M, _LT, _B, _A, _V, _C2G, _CO, _PS, _WV, _RKS, _KV, _KP, _KI, _KPFB = range(14)
_DZ, _EPSDZ, _EPSSGN, _FLOOR, _KNOM, _BNOM = range(14, 20)


@njit(cache=True)
def _exp(z):
    return math.exp(z)


@njit(cache=True)
def _sp_tail(z):
    # e^{-|z|} of the softplus; below 5e-18 beyond |z| = 40 (skipped there)
    return math.exp(-abs(z)) if abs(z) < 40.0 else 0.0


@njit(cache=True)
def _log1p(e):
    return math.log1p(e)


@njit(cache=True)
def _tanh(z):
    return math.tanh(z)


@njit(cache=True)
def aux(th, prm, out):
    """θ-only term, once per filter period: β = β_nom e^θ_β."""
    sv(out, 0, prm[_BNOM] * vmap(_exp, lv(th, 1)))


@njit(cache=True)
def fj(x, u, th, aux, prm, f, A, Fth, Fu):
    """f(x, u, θ) and its structural Jacobian entries (the same on every call)."""
    x0, x1, x2, x3 = lv(x, 0), lv(x, 1), lv(x, 2), lv(x, 3)
    g_m = 981.0 / prm[_M]
    ks_nom = 5730.0 * prm[_KNOM] / (prm[_LT] * prm[_LT])
    ks = ks_nom * (1.0 + lv(th, 0))
    sv(f, 0, x1)
    st(A, 0, 1, 1.0)
    sv(f, 1, g_m * (-ks * x0 - prm[_B] * x1 + prm[_A] * x2))
    st(A, 1, 0, -g_m * ks)
    st(A, 1, 1, -g_m * prm[_B])
    st(A, 1, 2, g_m * prm[_A])
    st(Fth, 1, 0, -g_m * ks_nom * x0)
    # quasi-static valve: spool d = r k_s K_v (x_n + K_p K_pfb u); ∂d/∂x_n, ∂d/∂u
    dd_dxn = prm[_RKS] * prm[_KV]
    dd_du = dd_dxn * prm[_KP] * prm[_KPFB]
    d = dd_dxn * x3 + dd_du * u
    dz, eps_dz = prm[_DZ], prm[_EPSDZ]
    z1 = (d - dz) / eps_dz
    z2 = (-d - dz) / eps_dz
    e1 = vmap(_sp_tail, z1)
    e2 = vmap(_sp_tail, z2)
    s = eps_dz * ((vmax(z1, 0.0) + vmap(_log1p, e1)) - (vmax(z2, 0.0) + vmap(_log1p, e2)))
    ds = sel(z1 >= 0.0, 1.0, e1) / (1.0 + e1) + sel(z2 >= 0.0, 1.0, e2) / (1.0 + e2)  # σ + σ
    eps = prm[_EPSSGN]
    sg = vmap(_tanh, s / eps)
    arg = prm[_PS] - x2 * sg
    on = arg > prm[_FLOOR]  # else the floor holds the root constant
    r = vsqrt(sel(on, arg, prm[_FLOOR]))
    dr_ds = sel(on, -x2 * (1.0 - sg * sg) / eps / (2.0 * r), 0.0)
    dr_dP = sel(on, -sg / (2.0 * r), 0.0)
    c = 4.0 * lv(aux, 0) / prm[_V]
    fP = c * (prm[_CO] * s * r - prm[_A] * x1 - prm[_C2G] * x2)
    dQ_dd = prm[_CO] * ds * (r + s * dr_ds)
    sv(f, 2, fP)
    st(A, 2, 1, -c * prm[_A])
    st(A, 2, 2, c * (prm[_CO] * s * dr_dP - prm[_C2G]))
    st(A, 2, 3, c * dQ_dd * dd_dxn)
    st(Fth, 2, 1, fP)  # f_P is linear in β = β_nom e^θ_β
    sv(Fu, 2, c * dQ_dd * dd_du)
    sv(f, 3, prm[_KPFB] * (-prm[_KI] * x0 - prm[_KP] * x1 + prm[_KI] * u))
    st(A, 3, 0, -prm[_KPFB] * prm[_KI])
    st(A, 3, 1, -prm[_KPFB] * prm[_KP])
    sv(Fu, 3, prm[_KPFB] * prm[_KI])
