"""Slow, plain-loop reference implementations that the fast kernels are tested against.

Each section belongs to one part of ehafdi; keep them readable rather than fast.
"""

from __future__ import annotations

# --- plant (one RK4 step, reference input) ------------------------------------------------------


def plant_rhs(y, xc, pp, K_SD=None, beta=None):
    """Eq. 1 (K_SD in the seal term) for one state y = [x, v, P_m, d_a, d_b, x_n], written from
    eha-model.md §1 with plain Python floats; ``pp`` is a PlantParams. Returns a list of 6."""
    import math

    K_SD = pp.K_SD if K_SD is None else K_SD
    beta = pp.beta if beta is None else beta
    x, v, P, da, db, xn = y
    i_c = pp.K_v * (xn + pp.K_p * pp.K_pfb * xc)
    i_c = max(-pp.i_max, min(pp.i_max, i_c))
    if abs(da) <= pp.dead_zone:
        s = 0.0
    else:
        s = da - math.copysign(pp.dead_zone, da)
    sgn = 1.0 if s > 0 else (-1.0 if s < 0 else 0.0)
    Q = pp.Co * s * math.sqrt(max(pp.P_s - P * sgn, 0.0))
    Q = max(-pp.Q_max, min(pp.Q_max, Q))
    k_seal = 5730.0 * K_SD / pp.l_T**2
    return [
        v,
        981.0 / pp.m * (-k_seal * x - pp.b_eq * v + pp.a * P),
        4.0 * beta / pp.V_o * (Q - pp.a * v - pp.C_2g * P),
        db,
        -(pp.omega_v**2) * da - 1.4 * pp.omega_v * db + pp.rks * pp.omega_v**2 * i_c,
        -pp.K_i * pp.K_pfb * x - pp.K_p * pp.K_pfb * v + pp.K_i * pp.K_pfb * xc,
    ]


def rk4_step(y, t, h, xc_of_t, pp):
    """One classical RK4 step of plant_rhs; ``xc_of_t(t)`` gives the reference at any time."""

    def axpy(c, k):
        return [a + c * b for a, b in zip(y, k, strict=True)]

    k1 = plant_rhs(y, xc_of_t(t), pp)
    k2 = plant_rhs(axpy(0.5 * h, k1), xc_of_t(t + 0.5 * h), pp)
    k3 = plant_rhs(axpy(0.5 * h, k2), xc_of_t(t + 0.5 * h), pp)
    k4 = plant_rhs(axpy(h, k3), xc_of_t(t + h), pp)
    ks = zip(y, k1, k2, k3, k4, strict=True)
    return [a + h / 6.0 * (p + 2 * q + 2 * r + s) for a, p, q, r, s in ks]


def reference_loop(draws, t, hold, cutoff_hz, x0):
    """x_c at one time t: the 1st-order LPF of the held draws, stepped hold by hold in closed form."""
    import math

    tau = 1.0 / (2.0 * math.pi * cutoff_hz)
    z = x0
    k = 0
    while (k + 1) * hold <= t + 1e-12:
        z = draws[k] + (z - draws[k]) * math.exp(-hold / tau)
        k += 1
    return draws[k] + (z - draws[k]) * math.exp(-(t - k * hold) / tau)


# --- estimators (one EKF predict/update, van Loan by quadrature) --------------------------------

# --- hypotheses (a loop interpreter of the expression semantics) --------------------------------
