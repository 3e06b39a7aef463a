"""Model equations of the paper's Estimators 1-3 (and a linear test model), with analytic Jacobians.

Each model is a continuous-time ODE ``dx/dt = f(x, u, θ)`` with one scalar input ``u`` and the
normalised parameters ``θ``; its measurements are linear, ``y = H x``. Each is one
:class:`~ehafdi.estimators.dekf.model.DekfModel` declaration around one ``fj`` function that
gives ``f`` and its analytic Jacobians, written with the accessors of
:mod:`ehafdi.estimators.dekf.lanes`: the engine compiles it into both its one-run and its
8-lane kernel. :func:`plant_vector` packs the scenario's nominal parameters into ``prm``.

Models (notes/estimation-and-semantics.md §A.1, eha-model.md §1)::

    LINEAR  dx/dt = (A + Σ_j θ_j A_j) x + b u          prm = [A (n²), b (n), A_1 .. A_p (n² each)]
    E1      x v P_m d_a d_b x_n, input x_c, θ = (θ_K, θ_β)       (the position loop is modelled)
    E2      x v P_m d_a d_b,     input i_cm, θ = (θ_K, θ_β)      (valve driven by the current)
    E3      x v,                 input P_mm, θ = (θ_K,)          (mechanics driven by the pressure)

Parameters are normalised: K_SD = K_nom·(1 + θ_K) (relative) and β = β_nom·exp(θ_β) (logarithmic, so
β̂ > 0 whatever the data — feasibility-dmatrix.md: F3 otherwise drives β̂ through zero).

The E1/E2 models smooth the plant's non-smooth parts so that the EKF's Jacobians exist: the spool
dead zone becomes a softplus dead zone of width ``eps_dz``, ``sgn`` becomes ``tanh(s/eps_sgn)`` and the
orifice root is ``√max(P_s − P_m·sgn, floor)``. No saturation is modelled (never reached on nominal data,
eha-model.md §5.1). K_SD sits in E1's seal term (Eq. 1 as printed drops it; eha-model.md §1).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ehafdi.estimators.dekf.lanes import bcv, lv, sel, st, sv, vmap, vmax, vsqrt
from ehafdi.estimators.dekf.model import DekfModel, Param
from ehafdi.scenario import PlantParams

__all__ = [
    "E1",
    "E2",
    "E3",
    "LINEAR",
    "MODEL_SIZES",
    "equilibrium",
    "model_f",
    "model_jac",
    "plant_vector",
]

# indices into the packed plant vector ``prm`` of the EHA models
_M, _LT, _B, _A, _V, _C2G, _CO, _PS, _WV, _RKS, _KV, _KP, _KI, _KPFB = range(14)
_DZ, _EPSDZ, _EPSSGN, _FLOOR, _KNOM, _BNOM = range(14, 20)
N_PRM = 20

G_KGF = 981.0  # kgf on m kg → cm/s² (the paper's 981; eha-model.md §1)
SEAL = 5730.0  # kgf·m/deg → kgf·cm/rad (57.3 deg/rad × 100 cm/m; eha-model.md §1)


def plant_vector(
    p: PlantParams, *, eps_dz: float = 0.02, eps_sgn: float = 0.01, floor: float = 1.0
) -> np.ndarray:
    """Pack the nominal plant parameters and the model's smoothing widths into ``prm``.

    Parameters
    ----------
    p
        Nominal plant parameters (the estimator's model; faults are unknown to it).
    eps_dz
        Softplus width of the smoothed spool dead zone [mA].
    eps_sgn
        Width of ``tanh(s/eps_sgn)`` standing in for ``sgn(s)`` [mA].
    floor
        Lower bound under the orifice root, ``√max(P_s − P_m·sgn, floor)`` [ksc].

    Returns
    -------
    numpy.ndarray
        Shape ``(20,)``, float64.
    """
    v = np.zeros(N_PRM)
    v[_M], v[_LT], v[_B], v[_A], v[_V] = p.m, p.l_T, p.b_eq, p.a, p.V_o
    v[_C2G], v[_CO], v[_PS], v[_WV], v[_RKS] = p.C_2g, p.Co, p.P_s, p.omega_v, p.rks
    v[_KV], v[_KP], v[_KI], v[_KPFB] = p.K_v, p.K_p, p.K_i, p.K_pfb
    v[_DZ], v[_EPSDZ], v[_EPSSGN], v[_FLOOR] = p.dead_zone, eps_dz, eps_sgn, floor
    v[_KNOM], v[_BNOM] = p.K_SD, p.beta
    return v


def _softplus(z: float) -> float:
    # stable log(1 + e^z)
    return max(z, 0.0) + math.log1p(math.exp(-abs(z)))


def _sdz_py(d: float, dz: float, eps: float) -> float:
    return eps * (_softplus((d - dz) / eps) - _softplus((-d - dz) / eps))


def equilibrium(model: DekfModel | str, p: PlantParams, x0: float, prm: np.ndarray) -> np.ndarray:
    """The model's steady state at position ``x0`` with nominal parameters (the filters' start).

    Parameters
    ----------
    model
        ``E1``, ``E2`` or ``E3`` (or its name).
    p
        Nominal plant parameters.
    x0
        Equilibrium position [cm] (the scenario's reference start).
    prm
        The packed vector of :func:`plant_vector` (its smoothing widths define the model's dead zone).

    Returns
    -------
    numpy.ndarray
        Shape ``(n_states,)``: x v P_m d_a d_b [x_n] (E1/E2) or x v (E3).
    """
    name = model if isinstance(model, str) else model.name
    k_seal = SEAL * p.K_SD / p.l_T**2
    P0 = k_seal * x0 / p.a  # force balance, v = 0
    if name == "E3":
        return np.array([x0, 0.0])
    Q0 = p.C_2g * P0  # the valve supplies the leakage flow
    eps_sgn, floor = prm[_EPSSGN], prm[_FLOOR]

    # solve Co·s·√(P_s − P0·tanh(s/eps)) = Q0 for the smoothed spool stroke s, then invert the
    # smoothed dead zone for d_a (both monotone: bisection, 200 halvings)
    def q_of_s(s: float) -> float:
        return p.Co * s * math.sqrt(max(p.P_s - P0 * math.tanh(s / eps_sgn), floor))

    lo, hi = -10.0, 10.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if q_of_s(mid) < Q0 else (lo, mid)
    s0 = 0.5 * (lo + hi)
    lo, hi = -20.0, 20.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _sdz_py(mid, prm[_DZ], prm[_EPSDZ]) < s0 else (lo, mid)
    d_a0 = 0.5 * (lo + hi)
    if name == "E2":
        return np.array([x0, 0.0, P0, d_a0, 0.0])
    i_c0 = d_a0 / p.rks  # dd_b/dt = 0 → i_c = d_a/(r·k_s)
    x_n0 = i_c0 / p.K_v - p.K_p * p.K_pfb * x0  # i_c = K_v (x_n + K_p K_pfb x_c), x_c = x0
    return np.array([x0, 0.0, P0, d_a0, 0.0, x_n0])


# --- the model equations: one fj per model, for both kernels --------------------------------------


@njit(cache=True)
def sdz(d: float, dz: float, eps: float) -> float:
    """Softplus-smoothed dead zone: ≈ d − dz above dz, ≈ d + dz below −dz, 0 between."""
    z1 = (d - dz) / eps
    z2 = (-d - dz) / eps
    return eps * (
        (max(z1, 0.0) + math.log1p(math.exp(-abs(z1))))
        - (max(z2, 0.0) + math.log1p(math.exp(-abs(z2))))
    )


@njit(cache=True)
def sdz_d(d: float, dz: float, eps: float) -> float:
    """Derivative of :func:`sdz`: σ((d − dz)/ε) + σ((−d − dz)/ε)."""
    z1 = (d - dz) / eps
    z2 = (-d - dz) / eps
    return 0.5 * (1.0 + math.tanh(0.5 * z1)) + 0.5 * (1.0 + math.tanh(0.5 * z2))


@njit(cache=True)
def _exp(z):
    return math.exp(z)


@njit(cache=True)
def _tail(z):
    # the softplus tail e^{-|z|}; beyond |z| = 40 it is < 5e-18, below any term it is added to:
    # skip the exponential there (most of the time; the exponentials dominate the model's cost)
    return math.exp(-abs(z)) if abs(z) < 40.0 else 0.0


@njit(cache=True)
def _log1p0(e):
    # log1p(+0.0) is exactly +0.0 (C99 F.9.3.9): skip the call where the tail vanished
    return math.log1p(e) if e != 0.0 else 0.0


@njit(cache=True)
def _tanh_sat(z):
    # tanh(z) rounds to ±1 in float64 for |z| > 19.1
    return math.tanh(z) if abs(z) < 20.0 else math.copysign(1.0, z)


@njit(cache=True)
def beta_aux(th, prm, aux):
    """The E1/E2 models' θ-only term: β = β_nom e^θ_β (log-parameterised: β̂ > 0)."""
    sv(aux, 0, prm[_BNOM] * vmap(_exp, lv(th, 1)))


@njit(cache=True)
def _mech(x, th, prm, f, A, Fth):
    """The mechanics rows shared by E1-E3: f_x = v and the structural entries of f_v."""
    g_m = G_KGF / prm[_M]
    ks_nom = SEAL * prm[_KNOM] / (prm[_LT] * prm[_LT])
    ks = ks_nom * (1.0 + lv(th, 0))  # K_SD = K_nom (1 + θ_K)
    sv(f, 0, lv(x, 1))
    st(A, 0, 1, 1.0)
    st(A, 1, 0, -g_m * ks)
    st(A, 1, 1, -g_m * prm[_B])
    st(Fth, 1, 0, -g_m * ks_nom * lv(x, 0))
    return g_m, ks


@njit(cache=True)
def e3_fj(x, u, th, aux, prm, f, A, Fth, Fu):
    """E3: mechanics driven by the pressure ``u`` = P_mm."""
    g_m, ks = _mech(x, th, prm, f, A, Fth)
    sv(f, 1, g_m * (-ks * lv(x, 0) - prm[_B] * lv(x, 1) + prm[_A] * u))
    sv(Fu, 1, g_m * prm[_A])


@njit(cache=True)
def _hydraulics(x, aux, prm, f, A, Fth, g_m, ks):
    """Rows x, v, P_m, d_a and the valve's common terms of E1/E2 (smoothed dead zone, root)."""
    x0 = lv(x, 0)
    x1 = lv(x, 1)
    x2 = lv(x, 2)
    x3 = lv(x, 3)
    sv(f, 1, g_m * (-ks * x0 - prm[_B] * x1 + prm[_A] * x2))
    st(A, 1, 2, g_m * prm[_A])
    c = 4.0 * lv(aux, 0) / prm[_V]
    # smoothed dead zone s(d_a) and its slope, sharing the exponentials
    dz = prm[_DZ]
    eps_dz = prm[_EPSDZ]
    z1 = (x3 - dz) / eps_dz
    z2 = (-x3 - dz) / eps_dz
    e1 = vmap(_tail, z1)
    e2 = vmap(_tail, z2)
    s = eps_dz * ((vmax(z1, 0.0) + vmap(_log1p0, e1)) - (vmax(z2, 0.0) + vmap(_log1p0, e2)))
    # σ(z) = 1/(1 + e) if z ≥ 0 else e/(1 + e): the same division on the selected numerator
    ds = sel(z1 >= 0.0, 1.0, e1) / (1.0 + e1) + sel(z2 >= 0.0, 1.0, e2) / (1.0 + e2)
    eps = prm[_EPSSGN]
    sg = vmap(_tanh_sat, s / eps)
    arg = prm[_PS] - x2 * sg
    on = arg > prm[_FLOOR]  # else the floor is active: the root is constant
    r = vsqrt(sel(on, arg, prm[_FLOOR]))
    dr_ds = sel(on, -x2 * (1.0 - sg * sg) / eps / (2.0 * r), 0.0)
    dr_dP = sel(on, -sg / (2.0 * r), 0.0)
    Q = prm[_CO] * s * r
    fP = c * (Q - prm[_A] * x1 - prm[_C2G] * x2)
    sv(f, 2, fP)
    st(A, 2, 1, -c * prm[_A])
    st(A, 2, 2, c * (prm[_CO] * s * dr_dP - prm[_C2G]))
    st(A, 2, 3, c * prm[_CO] * ds * (r + s * dr_ds))
    st(Fth, 2, 1, fP)  # ∂f_P/∂θ_β = f_P (f_P is linear in β = β_nom e^θ_β)
    sv(f, 3, lv(x, 4))
    st(A, 3, 4, 1.0)
    wv = prm[_WV]
    st(A, 4, 3, -wv * wv)
    st(A, 4, 4, -1.4 * wv)


@njit(cache=True)
def e2_fj(x, u, th, aux, prm, f, A, Fth, Fu):
    """E2: valve, hydraulics and mechanics driven by the current ``u`` = i_cm."""
    g_m, ks = _mech(x, th, prm, f, A, Fth)
    _hydraulics(x, aux, prm, f, A, Fth, g_m, ks)
    wv = prm[_WV]
    sv(f, 4, -wv * wv * lv(x, 3) - 1.4 * wv * lv(x, 4) + prm[_RKS] * wv * wv * u)
    sv(Fu, 4, prm[_RKS] * wv * wv)


@njit(cache=True)
def e1_fj(x, u, th, aux, prm, f, A, Fth, Fu):
    """E1: the closed position loop (PI controller x_n) driven by the command ``u`` = x_c."""
    g_m, ks = _mech(x, th, prm, f, A, Fth)
    _hydraulics(x, aux, prm, f, A, Fth, g_m, ks)
    wv = prm[_WV]
    i_c = prm[_KV] * (lv(x, 5) + prm[_KP] * prm[_KPFB] * u)
    sv(f, 4, -wv * wv * lv(x, 3) - 1.4 * wv * lv(x, 4) + prm[_RKS] * wv * wv * i_c)
    sv(f, 5, prm[_KPFB] * (-prm[_KI] * lv(x, 0) - prm[_KP] * lv(x, 1) + prm[_KI] * u))
    st(A, 4, 5, prm[_RKS] * wv * wv * prm[_KV])
    st(A, 5, 0, -prm[_KPFB] * prm[_KI])
    st(A, 5, 1, -prm[_KPFB] * prm[_KP])
    sv(Fu, 4, prm[_RKS] * wv * wv * prm[_KV] * prm[_KP] * prm[_KPFB])
    sv(Fu, 5, prm[_KPFB] * prm[_KI])


@njit(cache=True)
def linear_fj(x, u, th, aux, prm, f, A, Fth, Fu):
    """LINEAR: dx/dt = (A + Σ_j θ_j A_j) x + b u, ``prm`` = [A (n²), b (n), A_1 .. A_p]."""
    n = x.shape[0]
    p = th.shape[0]
    for i in range(n):
        sv(Fu, i, prm[n * n + i])
        acc = prm[n * n + i] * u
        for j in range(n):
            a = bcv(x, prm[i * n + j])
            for q in range(p):
                a = a + lv(th, q) * prm[n * n + n + q * n * n + i * n + j]
            st(A, i, j, a)
            acc = acc + a * lv(x, j)
        sv(f, i, acc)
        for q in range(p):
            acc2 = bcv(x, 0.0)
            for j in range(n):
                acc2 = acc2 + prm[n * n + n + q * n * n + i * n + j] * lv(x, j)
            st(Fth, i, q, acc2)


from ehafdi.estimators.dekf.declarations import E1, E2, E3  # noqa: E402 (the declarations)


def linear_model(n: int, p: int = 0) -> DekfModel:
    """The LINEAR test model with ``n`` states and ``p`` parameters (input ``u``)."""
    return DekfModel(
        "LINEAR", tuple(f"x{i}" for i in range(n)), "u",
        tuple(Param(f"T{j}", "K_SD") for j in range(p)), linear_fj,
    )  # fmt: skip


LINEAR = linear_model(3)
# (n_states, n_params) of each EHA model
MODEL_SIZES = {m: (m.n_states, m.n_params) for m in (E1, E2, E3)}


def model_jac(model: DekfModel, x, u, th, prm, A, Fth, Fu) -> None:
    """Analytic Jacobians at ``(x, u, θ)`` into ``A`` (n, n), ``Fth`` (n, p), ``Fu`` (n,)."""
    _, A[...], Fth[...], Fu[...] = model.jacobians(x, u, th, prm)


def model_f(model: DekfModel, x, u, th, prm, out) -> None:
    """``out = f(x, u, θ)``, shape (n,)."""
    out[...] = model.jacobians(x, u, th, prm)[0]
