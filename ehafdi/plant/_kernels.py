"""numba kernels of the EHA plant: right-hand side, RK4 / Euler steps, the whole batched run.

Private: arrays and scalars only (no globals, no function arguments), ``cache=True``, no
``fastmath``. :mod:`ehafdi.plant.simulate` validates and packs the inputs.

Bit reproducibility: every run is computed lane by lane with the same IEEE operations (``+ - * /``,
``sqrt``, ``min``/``max``), whatever the lane, block or thread it lands in. No transcendental
function is evaluated in the lanes (the reference filter's ``exp`` factors are precomputed
scalars), so SIMD math libraries cannot change a run's bits across batch splits.

Layout of the parameter vector ``p`` (built by ``simulate._pack_params``)::

    0 K_SD   1 beta  2 P_s   3 l_T   4 a     5 m      6 b_eq   7 V_o    8 C_2g   9 Co
    10 omega_v 11 rks 12 K_v 13 K_p  14 K_i  15 K_pfb 16 i_max 17 Q_max 18 dead_zone
    19 h (plant step [s])  20 exp(-h/(2 tau))  21 exp(-h/tau)  (tau: reference LPF time constant)
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

N_PARAMS = 22
# Fault codes of the kernel (0 = no fault); biases 1-3 act on the FDI channels, 4-5 on the plant.
FAULT_NONE, FAULT_F1, FAULT_F2, FAULT_F3, FAULT_F4, FAULT_F5 = 0, 1, 2, 3, 4, 5


@njit(cache=True, inline="always")
def dead_zone(d, dz):
    """Spool overlap dead zone: zero inside ±dz, shifted by dz outside."""
    if d > dz:
        return d - dz
    if d < -dz:
        return d + dz
    return 0.0


@njit(cache=True, inline="always")
def servo_current(xn, xc, K_v, K_pK_pfb, i_max):
    """Unsaturated and saturated servo current i_c = K_v (x_n + K_p K_pfb x_c) [mA]."""
    ic_raw = K_v * (xn + K_pK_pfb * xc)
    return ic_raw, min(max(ic_raw, -i_max), i_max)


@njit(cache=True, inline="always")
def valve_flow(da, P, Co, P_s, dz, Q_max):
    """Unsaturated and saturated load flow Q_d of the critically centred 4-way spool [cm³/s]."""
    s = dead_zone(da, dz)
    # sgn(s): the supply drives the chamber the spool opens; the other returns to 0 pressure.
    if s >= 0.0:
        drop = P_s - P
    else:
        drop = P_s + P
    q_raw = Co * s * np.sqrt(max(drop, 0.0))
    return q_raw, min(max(q_raw, -Q_max), Q_max)


@njit(cache=True)
def constants(p):
    """Loop-invariant coefficients of :func:`rhs` as a tuple (SSA values the compiler keeps in
    registers; loads from ``p`` could not be hoisted past the lanes' stores)."""
    wv = p[10]
    return (
        981.0 / p[5],  # 0: kgf on m kg -> cm/s² (the paper's 981)
        p[6],  # 1: b_eq
        p[4],  # 2: a
        p[8],  # 3: C_2g
        p[9],  # 4: Co
        p[2],  # 5: P_s
        p[17],  # 6: Q_max
        p[18],  # 7: dead zone
        wv * wv,  # 8: omega_v²
        1.4 * wv,  # 9: 2 zeta_v omega_v with zeta_v = 0.7 (the paper's 1.4 omega_v)
        p[11] * wv * wv,  # 10: r k_s omega_v²
        p[12],  # 11: K_v
        p[13] * p[15],  # 12: K_p K_pfb
        p[14] * p[15],  # 13: K_i K_pfb
        p[16],  # 14: i_max
    )


@njit(cache=True, inline="always")
def rhs(x, v, P, da, db, xn, xc, k_seal, c_beta, c, w1, w2, w3, w4, w5, w6):  # pragma: no cover
    """Eq. 1 with K_SD in the seal term: derivatives of (x, v, P_m, d_a, d_b, x_n), then the
    unsaturated i_c and Q_d (for the saturation counters).

    ``k_seal`` = 5730 K_SD / l_T² [kgf/cm] and ``c_beta`` = 4 β / V_o carry the F4/F5 faults;
    ``c`` is :func:`constants`; ``w1..w6`` are the process-noise inputs (held over the output
    period).
    """
    ic_raw, ic = servo_current(xn, xc, c[11], c[12], c[14])
    q_raw, q = valve_flow(da, P, c[4], c[5], c[7], c[6])
    dx = v + w1
    dv = c[0] * (-k_seal * x - c[1] * v + c[2] * P) + w2
    dP = c_beta * (q - c[2] * v - c[3] * P) + w3
    dda = db + w4
    # 2nd-order servo valve with gain r k_s
    ddb = -c[8] * da - c[9] * db + c[10] * ic + w5
    # PI on the true position, written so x_c is never differentiated
    dxn = c[13] * (xc - x) - c[12] * v + w6
    return dx, dv, dP, dda, ddb, dxn, ic_raw, q_raw


@njit(cache=True, inline="always")
def ramp(t, onset, full):
    """Fault profile: 0 before onset, linear to 1 at full, 1 after."""
    if t <= onset:
        return 0.0
    if t >= full:
        return 1.0
    return (t - onset) / (full - onset)


@njit(cache=True, parallel=True)
def simulate_batch(
    p,
    y0,
    ref_u,
    sens_noise,
    proc_amp,
    proc_noise,
    n_out,
    decim,
    steps_per_hold,
    use_euler,
    fault_code,
    fault_mag,
    onset,
    full,
    width,
    meas,
    states,
    counts,
):  # pragma: no cover - compiled
    """Simulate ``R`` runs of the EHA, ``width`` runs per SIMD block, blocks in parallel.

    Parameters
    ----------
    p : (22,) float64
        Packed parameters (module docstring).
    y0 : (7,) float64
        Initial (x, v, P_m, d_a, d_b, x_n, z) with z the reference-filter state.
    ref_u : (R, n_hold) float64
        Held reference values N(mean, variance), one per hold interval.
    sens_noise : (R, 3, n_out) float64
        Sensor noise already scaled to σ for x_m, P_mm, i_cm at each output sample.
    proc_amp : (6,) float64
        Process-noise amplitudes sqrt(q_i / T_out); all zero switches it off.
    proc_noise : (R, 6, n_proc) float64
        Standard normals, one per output period (n_proc = n_out, or 1 when off).
    n_out, decim, steps_per_hold : int
        Output samples, plant steps per output period, plant steps per reference hold.
    use_euler : bool
        Forward Euler instead of classical RK4.
    fault_code, fault_mag, onset, full
        Fault (0 none, 1..5 = F1..F5), its full magnitude, ramp start and end [s].
    width : int
        Runs per block (SIMD lanes).
    meas : (R, 4, n_out) float64, out
        x_c, x_m, P_mm, i_cm at t = k T_out.
    states : (R, 7, n_out) float64, out
        x, v, P_m, d_a, d_b, x_n, i_c at the same instants.
    counts : (R, 3) int64, out
        Plant steps with i_c saturated, Q_d saturated, spool inside the dead zone.
    """
    R = meas.shape[0]
    h = p[19]
    e_half = p[20]
    e_full = p[21]
    l_T = p[3]
    c = constants(p)
    hh = 0.5 * h
    h6 = h / 6.0
    i_max = p[16]
    Q_max = p[17]
    dz = p[18]
    K_pfb = p[15]
    k_seal0 = 5730.0 * p[0] / (l_T * l_T)  # seal spring [kgf/cm], eha-model.md §1
    dk_seal = 5730.0 * fault_mag / (l_T * l_T) if fault_code == 4 else 0.0
    c_beta0 = 4.0 * p[1] / p[7]
    dc_beta = 4.0 * fault_mag / p[7] if fault_code == 5 else 0.0
    has_proc = proc_noise.shape[2] == n_out
    n_blocks = (R + width - 1) // width
    for b in prange(n_blocks):
        r0 = b * width
        nl = min(width, R - r0)
        x = np.empty(width)
        v = np.empty(width)
        P = np.empty(width)
        da = np.empty(width)
        db = np.empty(width)
        xn = np.empty(width)
        z = np.empty(width)
        u = np.empty(width)
        w = np.zeros((6, width))
        c_isat = np.zeros(width, dtype=np.int64)
        c_qsat = np.zeros(width, dtype=np.int64)
        c_dz = np.zeros(width, dtype=np.int64)
        for j in range(nl):
            x[j] = y0[0]
            v[j] = y0[1]
            P[j] = y0[2]
            da[j] = y0[3]
            db[j] = y0[4]
            xn[j] = y0[5]
            z[j] = y0[6]
        for k in range(n_out):
            t_k = k * decim * h
            fr = ramp(t_k, onset, full)
            b1 = fault_mag * fr if fault_code == 1 else 0.0
            b2 = fault_mag * fr if fault_code == 2 else 0.0
            b3 = fault_mag * fr if fault_code == 3 else 0.0
            for j in range(nl):
                r = r0 + j
                _ic_raw, ic = servo_current(xn[j], z[j], c[11], c[12], i_max)
                meas[r, 0, k] = z[j]
                meas[r, 1, k] = K_pfb * x[j] + sens_noise[r, 0, k] + b1
                meas[r, 2, k] = P[j] + sens_noise[r, 1, k] + b2
                meas[r, 3, k] = ic + sens_noise[r, 2, k] + b3
                states[r, 0, k] = x[j]
                states[r, 1, k] = v[j]
                states[r, 2, k] = P[j]
                states[r, 3, k] = da[j]
                states[r, 4, k] = db[j]
                states[r, 5, k] = xn[j]
                states[r, 6, k] = ic
                if has_proc:
                    # process noise is held over the output period (band-limited white noise)
                    for i in range(6):
                        w[i, j] = proc_amp[i] * proc_noise[r, i, k]
            for i in range(decim):
                step = k * decim + i
                if step % steps_per_hold == 0:
                    seg = step // steps_per_hold
                    for j in range(nl):
                        u[j] = ref_u[r0 + j, seg]
                t = step * h
                # fault parameters at the RK4 stage times t, t + h/2, t + h (shared by all lanes)
                f0 = ramp(t, onset, full)
                fm = ramp(t + 0.5 * h, onset, full)
                f1 = ramp(t + h, onset, full)
                ks0 = k_seal0 + dk_seal * f0
                ksm = k_seal0 + dk_seal * fm
                ks1 = k_seal0 + dk_seal * f1
                cb0 = c_beta0 + dc_beta * f0
                cbm = c_beta0 + dc_beta * fm
                cb1 = c_beta0 + dc_beta * f1
                for j in range(nl):
                    xj = x[j]
                    vj = v[j]
                    Pj = P[j]
                    daj = da[j]
                    dbj = db[j]
                    xnj = xn[j]
                    uj = u[j]
                    zj = z[j]
                    # exact solution of the 1st-order reference LPF over a held input
                    zm = uj + (zj - uj) * e_half
                    z1 = uj + (zj - uj) * e_full
                    w1 = w[0, j]
                    w2 = w[1, j]
                    w3 = w[2, j]
                    w4 = w[3, j]
                    w5 = w[4, j]
                    w6 = w[5, j]
                    k1 = rhs(xj, vj, Pj, daj, dbj, xnj, zj, ks0, cb0, c, w1, w2, w3, w4, w5, w6)
                    # saturation / dead-zone counters, sampled at the start of each plant step
                    if k1[6] > i_max or k1[6] < -i_max:
                        c_isat[j] += 1
                    if k1[7] > Q_max or k1[7] < -Q_max:
                        c_qsat[j] += 1
                    if daj <= dz and daj >= -dz:
                        c_dz[j] += 1
                    if use_euler:
                        x[j] = xj + h * k1[0]
                        v[j] = vj + h * k1[1]
                        P[j] = Pj + h * k1[2]
                        da[j] = daj + h * k1[3]
                        db[j] = dbj + h * k1[4]
                        xn[j] = xnj + h * k1[5]
                    else:
                        k2 = rhs(
                            xj + hh * k1[0],
                            vj + hh * k1[1],
                            Pj + hh * k1[2],
                            daj + hh * k1[3],
                            dbj + hh * k1[4],
                            xnj + hh * k1[5],
                            zm,
                            ksm,
                            cbm,
                            c,
                            w1,
                            w2,
                            w3,
                            w4,
                            w5,
                            w6,
                        )
                        k3 = rhs(
                            xj + hh * k2[0],
                            vj + hh * k2[1],
                            Pj + hh * k2[2],
                            daj + hh * k2[3],
                            dbj + hh * k2[4],
                            xnj + hh * k2[5],
                            zm,
                            ksm,
                            cbm,
                            c,
                            w1,
                            w2,
                            w3,
                            w4,
                            w5,
                            w6,
                        )
                        k4 = rhs(
                            xj + h * k3[0],
                            vj + h * k3[1],
                            Pj + h * k3[2],
                            daj + h * k3[3],
                            dbj + h * k3[4],
                            xnj + h * k3[5],
                            z1,
                            ks1,
                            cb1,
                            c,
                            w1,
                            w2,
                            w3,
                            w4,
                            w5,
                            w6,
                        )
                        x[j] = xj + h6 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
                        v[j] = vj + h6 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
                        P[j] = Pj + h6 * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2])
                        da[j] = daj + h6 * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3])
                        db[j] = dbj + h6 * (k1[4] + 2.0 * k2[4] + 2.0 * k3[4] + k4[4])
                        xn[j] = xnj + h6 * (k1[5] + 2.0 * k2[5] + 2.0 * k3[5] + k4[5])
                    z[j] = z1
        for j in range(nl):
            counts[r0 + j, 0] = c_isat[j]
            counts[r0 + j, 1] = c_qsat[j]
            counts[r0 + j, 2] = c_dz[j]
