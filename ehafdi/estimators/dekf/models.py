"""Model equations of the paper's Estimators 1-3 (and a linear test model), with analytic Jacobians.

Each model is a continuous-time ODE ``dx/dt = f(x, u, θ)`` with one scalar input ``u`` and the
normalised parameters ``θ``; its measurements are linear, ``y = H x``. The functions here are numba
kernels of arrays and scalars only (``model`` selects the equations), compiled on first use (numba is imported only when an estimator runs);
:func:`plant_vector` packs the scenario's nominal parameters into the ``prm`` array they take.

Models (notes/estimation-and-semantics.md §A.1, eha-model.md §1)::

    LINEAR (0)  dx/dt = (A + Σ_j θ_j A_j) x + b u          prm = [A (n²), b (n), A_1 .. A_p (n² each)]
    E1     (1)  x v P_m d_a d_b x_n, input x_c, θ = (θ_K, θ_β)       (the position loop is modelled)
    E2     (2)  x v P_m d_a d_b,     input i_cm, θ = (θ_K, θ_β)      (valve driven by the current)
    E3     (3)  x v,                 input P_mm, θ = (θ_K,)          (mechanics driven by the pressure)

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

from ehafdi.scenario import PlantParams

__all__ = [
    "E1",
    "E2",
    "E3",
    "LINEAR",
    "MODEL_SIZES",
    "equilibrium",
    "model_beta",
    "model_f",
    "model_fj",
    "model_fjb",
    "model_fjs",
    "model_jac",
    "plant_vector",
]

LINEAR, E1, E2, E3 = 0, 1, 2, 3
# (n_states, n_params) of each EHA model
MODEL_SIZES = {E1: (6, 2), E2: (5, 2), E3: (2, 1)}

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


def equilibrium(model: int, p: PlantParams, x0: float, prm: np.ndarray) -> np.ndarray:
    """The model's steady state at position ``x0`` with nominal parameters (the filters' start).

    Parameters
    ----------
    model
        ``E1``, ``E2`` or ``E3``.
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
    k_seal = SEAL * p.K_SD / p.l_T**2
    P0 = k_seal * x0 / p.a  # force balance, v = 0
    if model == E3:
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
    if model == E2:
        return np.array([x0, 0.0, P0, d_a0, 0.0])
    i_c0 = d_a0 / p.rks  # dd_b/dt = 0 → i_c = d_a/(r·k_s)
    x_n0 = i_c0 / p.K_v - p.K_p * p.K_pfb * x0  # i_c = K_v (x_n + K_p K_pfb x_c), x_c = x0
    return np.array([x0, 0.0, P0, d_a0, 0.0, x_n0])


# --- numba kernels ------------------------------------------------------------------------------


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
def model_f(model, x, u, th, prm, out):
    """Right-hand side ``out = f(x, u, θ)``; ``x`` (n,), ``th`` (p,), ``out`` (n,)."""
    n = x.shape[0]
    if model == 0:
        p = th.shape[0]
        for i in range(n):
            acc = prm[n * n + i] * u
            for j in range(n):
                a = prm[i * n + j]
                for q in range(p):
                    a += th[q] * prm[n * n + n + q * n * n + i * n + j]
                acc += a * x[j]
            out[i] = acc
        return
    g_m = G_KGF / prm[_M]
    K = prm[_KNOM] * (1.0 + th[0])
    ks = SEAL * K / (prm[_LT] * prm[_LT])
    if model == 3:
        out[0] = x[1]
        out[1] = g_m * (-ks * x[0] - prm[_B] * x[1] + prm[_A] * u)
        return
    beta = prm[_BNOM] * math.exp(th[1])
    s = sdz(x[3], prm[_DZ], prm[_EPSDZ])
    sg = math.tanh(s / prm[_EPSSGN])
    r = math.sqrt(max(prm[_PS] - x[2] * sg, prm[_FLOOR]))
    Q = prm[_CO] * s * r
    out[0] = x[1]
    out[1] = g_m * (-ks * x[0] - prm[_B] * x[1] + prm[_A] * x[2])
    out[2] = (4.0 * beta / prm[_V]) * (Q - prm[_A] * x[1] - prm[_C2G] * x[2])
    out[3] = x[4]
    wv = prm[_WV]
    if model == 1:
        i_c = prm[_KV] * (x[5] + prm[_KP] * prm[_KPFB] * u)
        out[4] = -wv * wv * x[3] - 1.4 * wv * x[4] + prm[_RKS] * wv * wv * i_c
        out[5] = prm[_KPFB] * (-prm[_KI] * x[0] - prm[_KP] * x[1] + prm[_KI] * u)
    else:
        out[4] = -wv * wv * x[3] - 1.4 * wv * x[4] + prm[_RKS] * wv * wv * u


@njit(cache=True)
def model_jac(model, x, u, th, prm, A, Fth, Fu):
    """Analytic Jacobians at ``(x, u, θ)``: ``A = ∂f/∂x`` (n, n), ``Fth = ∂f/∂θ`` (n, p), ``Fu = ∂f/∂u`` (n,)."""
    f = np.empty(x.shape[0])
    model_fj(model, x, u, th, prm, f, A, Fth, Fu)


@njit(cache=True)
def model_beta(model, th, prm):
    """β = β_nom·e^θ_β of the E1/E2 models (0 for the others): fixed while θ is, so a caller
    evaluating the model several times at one θ computes it once for :func:`model_fjb`."""
    if model == 1 or model == 2:
        return prm[_BNOM] * math.exp(th[1])  # β = β_nom e^θ_β (log-parameterised: β̂ > 0)
    return 0.0


@njit(cache=True)
def model_fj(model, x, u, th, prm, f, A, Fth, Fu):
    """``f(x, u, θ)`` and its analytic Jacobians in one pass (shared transcendental terms).

    ``f`` (n,), ``A = ∂f/∂x`` (n, n), ``Fth = ∂f/∂θ`` (n, p), ``Fu = ∂f/∂u`` (n,).
    """
    model_fjb(model, x, u, th, model_beta(model, th, prm), prm, f, A, Fth, Fu)


@njit(cache=True)
def model_fjb(model, x, u, th, beta, prm, f, A, Fth, Fu):
    """:func:`model_fj` with β = :func:`model_beta` given (the same numbers)."""
    n = x.shape[0]
    p = th.shape[0]
    for i in range(n):  # element loops: cheaper to compile than slice fills
        Fu[i] = 0.0
        for j in range(n):
            A[i, j] = 0.0
        for j in range(p):
            Fth[i, j] = 0.0
    model_fjs(model, x, u, th, beta, prm, f, A, Fth, Fu)


@njit(cache=True)
def model_fjs(model, x, u, th, beta, prm, f, A, Fth, Fu):
    """:func:`model_fjb` writing only ``f`` and the model's structural Jacobian entries: ``A``,
    ``Fth``, ``Fu`` must hold zeros elsewhere (the entries written are the same on every call, so
    a caller evaluating the model repeatedly into the same arrays zeroes them once)."""
    n = x.shape[0]
    p = th.shape[0]
    if model == 0:
        for i in range(n):
            Fu[i] = prm[n * n + i]
            acc = Fu[i] * u
            for j in range(n):
                a = prm[i * n + j]
                for q in range(p):
                    a += th[q] * prm[n * n + n + q * n * n + i * n + j]
                A[i, j] = a
                acc += a * x[j]
            f[i] = acc
            for q in range(p):
                acc = 0.0
                for j in range(n):
                    acc += prm[n * n + n + q * n * n + i * n + j] * x[j]
                Fth[i, q] = acc
        return
    g_m = G_KGF / prm[_M]
    ks_nom = SEAL * prm[_KNOM] / (prm[_LT] * prm[_LT])
    ks = ks_nom * (1.0 + th[0])  # K_SD = K_nom (1 + θ_K)
    f[0] = x[1]
    A[0, 1] = 1.0
    A[1, 0] = -g_m * ks
    A[1, 1] = -g_m * prm[_B]
    Fth[1, 0] = -g_m * ks_nom * x[0]
    if model == 3:
        f[1] = g_m * (-ks * x[0] - prm[_B] * x[1] + prm[_A] * u)
        Fu[1] = g_m * prm[_A]
        return
    f[1] = g_m * (-ks * x[0] - prm[_B] * x[1] + prm[_A] * x[2])
    A[1, 2] = g_m * prm[_A]
    c = 4.0 * beta / prm[_V]
    # smoothed dead zone s(d_a) and its slope, sharing the exponentials
    dz = prm[_DZ]
    eps_dz = prm[_EPSDZ]
    z1 = (x[3] - dz) / eps_dz
    z2 = (-x[3] - dz) / eps_dz
    # beyond |z| = 40 the softplus tail e^{-|z|} < 5e-18 is below any term it is added to:
    # skip the exponentials there (most of the time; they dominate the model's cost)
    e1 = math.exp(-abs(z1)) if abs(z1) < 40.0 else 0.0
    e2 = math.exp(-abs(z2)) if abs(z2) < 40.0 else 0.0
    # log1p(+0.0) is exactly +0.0: skip the call where the tail vanished
    l1 = math.log1p(e1) if e1 > 0.0 else 0.0
    l2 = math.log1p(e2) if e2 > 0.0 else 0.0
    s = eps_dz * ((max(z1, 0.0) + l1) - (max(z2, 0.0) + l2))
    ds = (1.0 / (1.0 + e1) if z1 >= 0.0 else e1 / (1.0 + e1)) + (
        1.0 / (1.0 + e2) if z2 >= 0.0 else e2 / (1.0 + e2)
    )
    eps = prm[_EPSSGN]
    zs = s / eps
    # tanh(z) rounds to ±1 in float64 for |z| > 19.1
    sg = math.tanh(zs) if abs(zs) < 20.0 else math.copysign(1.0, zs)
    arg = prm[_PS] - x[2] * sg
    if arg > prm[_FLOOR]:
        r = math.sqrt(arg)
        dr_ds = -x[2] * (1.0 - sg * sg) / eps / (2.0 * r)
        dr_dP = -sg / (2.0 * r)
    else:  # the floor is active: the root is constant
        r = math.sqrt(prm[_FLOOR])
        dr_ds = 0.0
        dr_dP = 0.0
    Q = prm[_CO] * s * r
    fP = c * (Q - prm[_A] * x[1] - prm[_C2G] * x[2])
    f[2] = fP
    A[2, 1] = -c * prm[_A]
    A[2, 2] = c * (prm[_CO] * s * dr_dP - prm[_C2G])
    A[2, 3] = c * prm[_CO] * ds * (r + s * dr_ds)
    Fth[2, 1] = fP  # ∂f_P/∂θ_β = f_P (f_P is linear in β = β_nom e^θ_β)
    f[3] = x[4]
    A[3, 4] = 1.0
    wv = prm[_WV]
    A[4, 3] = -wv * wv
    A[4, 4] = -1.4 * wv
    if model == 1:
        i_c = prm[_KV] * (x[5] + prm[_KP] * prm[_KPFB] * u)
        f[4] = -wv * wv * x[3] - 1.4 * wv * x[4] + prm[_RKS] * wv * wv * i_c
        f[5] = prm[_KPFB] * (-prm[_KI] * x[0] - prm[_KP] * x[1] + prm[_KI] * u)
        A[4, 5] = prm[_RKS] * wv * wv * prm[_KV]
        A[5, 0] = -prm[_KPFB] * prm[_KI]
        A[5, 1] = -prm[_KPFB] * prm[_KP]
        Fu[4] = prm[_RKS] * wv * wv * prm[_KV] * prm[_KP] * prm[_KPFB]
        Fu[5] = prm[_KPFB] * prm[_KI]
    else:
        f[4] = -wv * wv * x[3] - 1.4 * wv * x[4] + prm[_RKS] * wv * wv * u
        Fu[4] = prm[_RKS] * wv * wv
