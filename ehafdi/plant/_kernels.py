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

import math

import numpy as np
from numba import njit, prange

N_PARAMS = 22
# Fault codes of the kernel (0 = no fault); biases 1-3 act on the FDI channels, 4-5 on the plant.
FAULT_NONE, FAULT_F1, FAULT_F2, FAULT_F3, FAULT_F4, FAULT_F5 = 0, 1, 2, 3, 4, 5


def _in_scalar_run(expr, caller_ir, callee_ir) -> bool:
    """numba inline cost model of the small helpers: inline them at numba IR level into
    :func:`_scalar_run` only. There LLVM then keeps the dead-zone and flow-sign tests as
    (predicted) branches off the run's latency chain; everywhere else LLVM inlines them after
    optimising each on its own (selects, which the vector lanes need anyway), and numba's IR
    inlining -- deep copies of the callee's IR, most of the compile time -- is left out."""
    return caller_ir.func_id.func_name == "_scalar_run"


@njit(cache=True, inline=_in_scalar_run)
def dead_zone(d, dz):
    """Spool overlap dead zone: zero inside ±dz, shifted by dz outside."""
    if d > dz:
        return d - dz
    if d < -dz:
        return d + dz
    return 0.0


@njit(cache=True, inline=_in_scalar_run)
def servo_current(xn, xc, K_v, K_pK_pfb, i_max):
    """Unsaturated and saturated servo current i_c = K_v (x_n + K_p K_pfb x_c) [mA]."""
    ic_raw = K_v * (xn + K_pK_pfb * xc)
    return ic_raw, min(max(ic_raw, -i_max), i_max)


@njit(cache=True, inline=_in_scalar_run)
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
def rhs(
    x, v, P, da, db, xn, xc, k_seal, c_beta, c, w1, w2, w3, w4, w5, w6, noisy
):  # pragma: no cover
    """Eq. 1 with K_SD in the seal term: derivatives of (x, v, P_m, d_a, d_b, x_n), then the
    unsaturated i_c and Q_d (for the saturation counters).

    ``k_seal`` = 5730 K_SD / l_T² [kgf/cm] and ``c_beta`` = 4 β / V_o carry the F4/F5 faults;
    ``c`` is :func:`constants`; ``w1..w6`` are the process-noise inputs (held over the output
    period), added only when ``noisy`` (a literal after inlining, so the quiet copy has no adds).
    Leaving out ``+ 0.0`` can only turn a derivative's +0.0 into -0.0; every derivative enters
    the state as ``y + c k`` with c > 0, and that sum is the same whatever the zero's sign unless
    y is -0.0 -- which no state ever is when the initial state has no -0.0 (round-to-nearest
    never produces -0.0 from a sum with a +0.0 or nonzero operand). So quiet runs keep the bits.
    """
    ic_raw, ic = servo_current(xn, xc, c[11], c[12], c[14])
    q_raw, q = valve_flow(da, P, c[4], c[5], c[7], c[6])
    dx = v
    dv = c[0] * (-k_seal * x - c[1] * v + c[2] * P)
    dP = c_beta * (q - c[2] * v - c[3] * P)
    dda = db
    # 2nd-order servo valve with gain r k_s
    ddb = -c[8] * da - c[9] * db + c[10] * ic
    # PI on the true position, written so x_c is never differentiated
    dxn = c[13] * (xc - x) - c[12] * v
    if noisy:
        dx = dx + w1
        dv = dv + w2
        dP = dP + w3
        dda = dda + w4
        ddb = ddb + w5
        dxn = dxn + w6
    return dx, dv, dP, dda, ddb, dxn, ic_raw, q_raw


@njit(cache=True, inline=_in_scalar_run)
def ramp(t, onset, full):
    """Fault profile: 0 before onset, linear to 1 at full, 1 after."""
    if t <= onset:
        return 0.0
    if t >= full:
        return 1.0
    return (t - onset) / (full - onset)


@njit(cache=True, inline=_in_scalar_run)
def _rhs_t(y, z, ks, cb, c, w, noisy):  # pragma: no cover
    """:func:`rhs` on a state tuple ``y`` and a process-noise tuple ``w``."""
    return rhs(
        y[0], y[1], y[2], y[3], y[4], y[5], z, ks, cb, c, w[0], w[1], w[2], w[3], w[4], w[5], noisy
    )


@njit(cache=True, inline=_in_scalar_run)
def _shift(y, hs, k):  # pragma: no cover
    """The RK4 stage argument y + hs k (state tuples)."""
    return (
        y[0] + hs * k[0],
        y[1] + hs * k[1],
        y[2] + hs * k[2],
        y[3] + hs * k[3],
        y[4] + hs * k[4],
        y[5] + hs * k[5],
    )


@njit(cache=True, inline=_in_scalar_run)
def _combine(y, h6, k1, k2, k3, k4):  # pragma: no cover
    """The RK4 update y + h/6 (k1 + 2 k2 + 2 k3 + k4), then k1's unsaturated i_c and Q_d."""
    return (
        y[0] + h6 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0]),
        y[1] + h6 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1]),
        y[2] + h6 * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2]),
        y[3] + h6 * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3]),
        y[4] + h6 * (k1[4] + 2.0 * k2[4] + 2.0 * k3[4] + k4[4]),
        y[5] + h6 * (k1[5] + 2.0 * k2[5] + 2.0 * k3[5] + k4[5]),
        k1[6],
        k1[7],
    )


@njit(cache=True, inline="always")
def rk4_step(
    y, w, z0, zm, z1, ks0, ksm, ks1, cb0, cbm, cb1, c, h, hh, h6, noisy
):  # pragma: no cover
    """One classical RK4 step of the plant from t to t + h for the state tuple ``y`` (x, v, P_m,
    d_a, d_b, x_n) under process noise ``w``; the stage-time fault parameters (``ks*``, ``cb*``)
    and reference values (``z0``, ``zm``, ``z1``) come precomputed. Returns the new state and the
    step start's unsaturated i_c and Q_d (for the counters)."""
    k1 = _rhs_t(y, z0, ks0, cb0, c, w, noisy)
    k2 = _rhs_t(_shift(y, hh, k1), zm, ksm, cbm, c, w, noisy)
    k3 = _rhs_t(_shift(y, hh, k2), zm, ksm, cbm, c, w, noisy)
    k4 = _rhs_t(_shift(y, h, k3), z1, ks1, cb1, c, w, noisy)
    return _combine(y, h6, k1, k2, k3, k4)


@njit(cache=True, inline="always")
def euler_step(y, w, z0, ks0, cb0, c, h, noisy):  # pragma: no cover
    """One forward-Euler step; same returns as :func:`rk4_step`."""
    k1 = _rhs_t(y, z0, ks0, cb0, c, w, noisy)
    return (
        y[0] + h * k1[0],
        y[1] + h * k1[1],
        y[2] + h * k1[2],
        y[3] + h * k1[3],
        y[4] + h * k1[4],
        y[5] + h * k1[5],
        k1[6],
        k1[7],
    )


# Rows of a block's lane array (row * LANES + lane): the state, the held input, the process noise
# of the output period, and the three step counters (float64 counts, exact below 2**53).
_X, _V, _P, _DA, _DB, _XN, _Z, _U, _W, _CI, _CQ, _CD = 0, 1, 2, 3, 4, 5, 6, 7, 8, 14, 15, 16
N_ROWS = 17
LANES = 16  # runs per vector block: the literal row stride 16 of _vector_block (two groups of 8)


@njit(cache=True)
def _vector_block(
    p,
    y0,
    ref_u,
    sens_z,
    sens_sig,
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
    k0,
    k1,
    init,
    r0,
    nl,
    meas,
    states,
    counts,
    final,
):  # pragma: no cover - compiled
    """Runs r0 .. r0 + nl - 1 (nl <= 16) in the SIMD lanes of one block, stepped as G = 1 or 2
    groups of 8 lanes. Lanes nl .. 8 G - 1 repeat run r0 + nl - 1's inputs and their outputs
    are dropped, so the stepping loops always have the literal trip count 8: all lanes live in
    one array at constant offsets (no runtime alias checks, no scalar remainder) and a
    part-filled group costs what a full one does."""
    # The lane loops are written with literal 8 / 16: LLVM only sees a constant trip count and
    # stride (and vectorises without checks) when it is a literal.
    S = np.zeros(N_ROWS * 16)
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
    # only F4 / F5 change the plant; otherwise the stage parameters are the constants (the ramp
    # terms would be exact zeros: k + 0.0 * f == k)
    plant_fault = fault_code == 4 or fault_code == 5
    ks0 = ksm = ks1 = k_seal0
    cb0 = cbm = cb1 = c_beta0
    has_proc = proc_noise.shape[1] == n_out
    quiet = _quiet(has_proc, y0)
    s0 = sens_sig[0]
    s1 = sens_sig[1]
    s2 = sens_sig[2]
    G = (nl + 7) // 8  # 8-lane groups to step: 1 or 2
    # the run's state at output sample k0 (y0 and zero counts at k0 = 0; else a saved state)
    seg, hold_left = _hold_at(k0 * decim, steps_per_hold)
    for j in range(16):
        rj = r0 + min(j, nl - 1)
        S[_X * 16 + j] = init[rj, 0]
        S[_V * 16 + j] = init[rj, 1]
        S[_P * 16 + j] = init[rj, 2]
        S[_DA * 16 + j] = init[rj, 3]
        S[_DB * 16 + j] = init[rj, 4]
        S[_XN * 16 + j] = init[rj, 5]
        S[_Z * 16 + j] = init[rj, 6]
        S[_CI * 16 + j] = init[rj, 7]
        S[_CQ * 16 + j] = init[rj, 8]
        S[_CD * 16 + j] = init[rj, 9]
        if seg > 0:
            S[_U * 16 + j] = ref_u[rj, seg - 1]
    for k in range(k0, k1):
        t_k = k * decim * h
        fr = ramp(t_k, onset, full)
        b1 = fault_mag * fr if fault_code == 1 else 0.0
        b2 = fault_mag * fr if fault_code == 2 else 0.0
        b3 = fault_mag * fr if fault_code == 3 else 0.0
        for j in range(nl):
            r = r0 + j
            _ic_raw, ic = servo_current(S[_XN * 16 + j], S[_Z * 16 + j], c[11], c[12], i_max)
            meas[r, 0, k] = S[_Z * 16 + j]
            meas[r, 1, k] = K_pfb * S[_X * 16 + j] + s0 * sens_z[r, k, 0] + b1
            meas[r, 2, k] = S[_P * 16 + j] + s1 * sens_z[r, k, 1] + b2
            meas[r, 3, k] = ic + s2 * sens_z[r, k, 2] + b3
            states[r, 0, k] = S[_X * 16 + j]
            states[r, 1, k] = S[_V * 16 + j]
            states[r, 2, k] = S[_P * 16 + j]
            states[r, 3, k] = S[_DA * 16 + j]
            states[r, 4, k] = S[_DB * 16 + j]
            states[r, 5, k] = S[_XN * 16 + j]
            states[r, 6, k] = ic
        if has_proc:
            for j in range(16):
                r = r0 + min(j, nl - 1)
                # process noise is held over the output period (band-limited white noise)
                for i in range(6):
                    S[(_W + i) * 16 + j] = proc_amp[i] * proc_noise[r, k, i]
        for i in range(decim):
            step = k * decim + i
            if hold_left == 0:
                hold_left = steps_per_hold
                for j in range(16):
                    S[_U * 16 + j] = ref_u[r0 + min(j, nl - 1), seg]
                seg += 1
            hold_left -= 1
            if plant_fault:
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
            # four copies of the lane loop, so none carries a branch on the integrator or the noise
            if use_euler:
                if quiet:
                    _euler_lanes(S, G, ks0, cb0, c, h, e_full, i_max, Q_max, dz, False)
                else:
                    _euler_lanes(S, G, ks0, cb0, c, h, e_full, i_max, Q_max, dz, True)
            elif quiet:
                _rk4_lanes(
                    S,
                    G,
                    ks0,
                    ksm,
                    ks1,
                    cb0,
                    cbm,
                    cb1,
                    c,
                    h,
                    hh,
                    h6,
                    e_half,
                    e_full,
                    i_max,
                    Q_max,
                    dz,
                    False,
                )
            else:
                _rk4_lanes(
                    S,
                    G,
                    ks0,
                    ksm,
                    ks1,
                    cb0,
                    cbm,
                    cb1,
                    c,
                    h,
                    hh,
                    h6,
                    e_half,
                    e_full,
                    i_max,
                    Q_max,
                    dz,
                    True,
                )
    for j in range(nl):
        counts[r0 + j, 0] = np.int64(S[_CI * 16 + j])
        counts[r0 + j, 1] = np.int64(S[_CQ * 16 + j])
        counts[r0 + j, 2] = np.int64(S[_CD * 16 + j])
        for i in range(7):
            final[r0 + j, i] = S[i * 16 + j]  # rows _X .. _Z are 0 .. 6
        final[r0 + j, 7] = S[_CI * 16 + j]
        final[r0 + j, 8] = S[_CQ * 16 + j]
        final[r0 + j, 9] = S[_CD * 16 + j]


@njit(cache=True)
def _hold_at(s0, steps_per_hold):  # pragma: no cover
    """(holds started, steps left in the current hold) before plant step ``s0``: the kernels'
    ``seg`` and ``hold_left`` after steps 0 .. s0 - 1 (a hold starts at every multiple of
    ``steps_per_hold``)."""
    seg = (s0 + steps_per_hold - 1) // steps_per_hold
    return seg, seg * steps_per_hold - s0


@njit(cache=True)
def _lane_state(S, j):  # pragma: no cover
    """Lane j's (x, v, P_m, d_a, d_b, x_n)."""
    return (
        S[_X * 16 + j],
        S[_V * 16 + j],
        S[_P * 16 + j],
        S[_DA * 16 + j],
        S[_DB * 16 + j],
        S[_XN * 16 + j],
    )


@njit(cache=True)
def _lane_noise(S, j):  # pragma: no cover
    """Lane j's process-noise inputs w1..w6 (held over the output period)."""
    return (
        S[(_W + 0) * 16 + j],
        S[(_W + 1) * 16 + j],
        S[(_W + 2) * 16 + j],
        S[(_W + 3) * 16 + j],
        S[(_W + 4) * 16 + j],
        S[(_W + 5) * 16 + j],
    )


@njit(cache=True)
def _store_lane(S, j, y, z1, i_max, Q_max, dz):  # pragma: no cover
    """Write lane j's new state and count its saturations (sampled at the step's start: the
    lane's d_a is still the old one when this reads it)."""
    S[_CD * 16 + j] += 1.0 if (S[_DA * 16 + j] <= dz and S[_DA * 16 + j] >= -dz) else 0.0
    S[_X * 16 + j] = y[0]
    S[_V * 16 + j] = y[1]
    S[_P * 16 + j] = y[2]
    S[_DA * 16 + j] = y[3]
    S[_DB * 16 + j] = y[4]
    S[_XN * 16 + j] = y[5]
    S[_Z * 16 + j] = z1
    # branch-free counts (the lane loop stays one basic block)
    S[_CI * 16 + j] += 1.0 if (y[6] > i_max or y[6] < -i_max) else 0.0
    S[_CQ * 16 + j] += 1.0 if (y[7] > Q_max or y[7] < -Q_max) else 0.0


@njit(cache=True)
def _quiet(has_proc, y0):  # pragma: no cover
    """Whether the noise-free copy of the step keeps the bits: no process noise and no -0.0 in
    the initial state (see :func:`rhs`)."""
    if has_proc:
        return False
    for i in range(y0.shape[0]):
        if y0[i] == 0.0 and math.copysign(1.0, y0[i]) < 0.0:
            return False
    return True


@njit(cache=True, inline="always")
def _euler_lanes(S, G, ks0, cb0, c, h, e_full, i_max, Q_max, dz, noisy):  # pragma: no cover
    """One Euler step of lanes 0 .. 8 G - 1 of a block (as :func:`_rk4_lanes`)."""
    for g in range(G):
        for jj in range(8):
            j = g * 8 + jj
            zj = S[_Z * 16 + j]
            uj = S[_U * 16 + j]
            y = euler_step(_lane_state(S, j), _lane_noise(S, j), zj, ks0, cb0, c, h, noisy)
            _store_lane(S, j, y, uj + (zj - uj) * e_full, i_max, Q_max, dz)


@njit(cache=True, inline="always")
def _rk4_lanes(
    S, G, ks0, ksm, ks1, cb0, cbm, cb1, c, h, hh, h6, e_half, e_full, i_max, Q_max, dz, noisy
):  # pragma: no cover
    """One RK4 step of lanes 0 .. 8 G - 1 of a block: G passes of an 8-lane loop (one AVX-512
    vector of float64; the literal 8 and the row stride 16 let LLVM vectorise it without runtime
    alias checks), so a block of at most 8 runs costs half a full one."""
    for g in range(G):
        for jj in range(8):
            j = g * 8 + jj
            zj = S[_Z * 16 + j]
            uj = S[_U * 16 + j]
            # exact solution of the 1st-order reference LPF over a held input
            zm = uj + (zj - uj) * e_half
            z1 = uj + (zj - uj) * e_full
            y = rk4_step(
                _lane_state(S, j),
                _lane_noise(S, j),
                zj,
                zm,
                z1,
                ks0,
                ksm,
                ks1,
                cb0,
                cbm,
                cb1,
                c,
                h,
                hh,
                h6,
                noisy,
            )
            _store_lane(S, j, y, z1, i_max, Q_max, dz)


@njit(cache=True)
def _scalar_run(
    p,
    y0,
    ref_u,
    sens_z,
    sens_sig,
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
    k0,
    k1,
    init,
    r,
    meas,
    states,
    counts,
    final,
):  # pragma: no cover - compiled
    """Run r alone, its state in scalars (registers): the same operations as a vector lane, so
    the same bits, for runs too few to fill a block."""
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
    plant_fault = fault_code == 4 or fault_code == 5  # as in _vector_block
    ks0 = ksm = ks1 = k_seal0
    cb0 = cbm = cb1 = c_beta0
    has_proc = proc_noise.shape[1] == n_out
    quiet = _quiet(has_proc, y0)
    x, v, P, da, db, xn, z = (
        init[r, 0], init[r, 1], init[r, 2], init[r, 3], init[r, 4], init[r, 5], init[r, 6]
    )  # fmt: skip
    seg, hold_left = _hold_at(k0 * decim, steps_per_hold)
    u = ref_u[r, seg - 1] if seg > 0 else 0.0
    w1 = w2 = w3 = w4 = w5 = w6 = 0.0
    c_isat = np.int64(init[r, 7])
    c_qsat = np.int64(init[r, 8])
    c_dz = np.int64(init[r, 9])
    for k in range(k0, k1):
        t_k = k * decim * h
        fr = ramp(t_k, onset, full)
        b1 = fault_mag * fr if fault_code == 1 else 0.0
        b2 = fault_mag * fr if fault_code == 2 else 0.0
        b3 = fault_mag * fr if fault_code == 3 else 0.0
        _ic_raw, ic = servo_current(xn, z, c[11], c[12], i_max)
        meas[r, 0, k] = z
        meas[r, 1, k] = K_pfb * x + sens_sig[0] * sens_z[r, k, 0] + b1
        meas[r, 2, k] = P + sens_sig[1] * sens_z[r, k, 1] + b2
        meas[r, 3, k] = ic + sens_sig[2] * sens_z[r, k, 2] + b3
        states[r, 0, k] = x
        states[r, 1, k] = v
        states[r, 2, k] = P
        states[r, 3, k] = da
        states[r, 4, k] = db
        states[r, 5, k] = xn
        states[r, 6, k] = ic
        if has_proc:
            w1 = proc_amp[0] * proc_noise[r, k, 0]
            w2 = proc_amp[1] * proc_noise[r, k, 1]
            w3 = proc_amp[2] * proc_noise[r, k, 2]
            w4 = proc_amp[3] * proc_noise[r, k, 3]
            w5 = proc_amp[4] * proc_noise[r, k, 4]
            w6 = proc_amp[5] * proc_noise[r, k, 5]
        for i in range(decim):
            step = k * decim + i
            if hold_left == 0:
                hold_left = steps_per_hold
                u = ref_u[r, seg]
                seg += 1
            hold_left -= 1
            if plant_fault:
                t = step * h
                f0 = ramp(t, onset, full)
                fm = ramp(t + 0.5 * h, onset, full)
                f1 = ramp(t + h, onset, full)
                ks0 = k_seal0 + dk_seal * f0
                ksm = k_seal0 + dk_seal * fm
                ks1 = k_seal0 + dk_seal * f1
                cb0 = c_beta0 + dc_beta * f0
                cbm = c_beta0 + dc_beta * fm
                cb1 = c_beta0 + dc_beta * f1
            z1 = u + (z - u) * e_full
            ys = (x, v, P, da, db, xn)
            w = (w1, w2, w3, w4, w5, w6)
            zm = u + (z - u) * e_half
            if use_euler:
                if quiet:
                    y = euler_step(ys, w, z, ks0, cb0, c, h, False)
                else:
                    y = euler_step(ys, w, z, ks0, cb0, c, h, True)
            elif quiet:
                y = rk4_step(ys, w, z, zm, z1, ks0, ksm, ks1, cb0, cbm, cb1, c, h, hh, h6, False)
            else:
                y = rk4_step(ys, w, z, zm, z1, ks0, ksm, ks1, cb0, cbm, cb1, c, h, hh, h6, True)
            if y[6] > i_max or y[6] < -i_max:
                c_isat += 1
            if y[7] > Q_max or y[7] < -Q_max:
                c_qsat += 1
            if da <= dz and da >= -dz:
                c_dz += 1
            x, v, P, da, db, xn, z = y[0], y[1], y[2], y[3], y[4], y[5], z1
    counts[r, 0] = c_isat
    counts[r, 1] = c_qsat
    counts[r, 2] = c_dz
    final[r, 0] = x
    final[r, 1] = v
    final[r, 2] = P
    final[r, 3] = da
    final[r, 4] = db
    final[r, 5] = xn
    final[r, 6] = z
    final[r, 7] = c_isat
    final[r, 8] = c_qsat
    final[r, 9] = c_dz


@njit(cache=True, parallel=True)
def simulate_vectors(
    p, y0, ref_u, sens_z, sens_sig, proc_amp, proc_noise, n_out, decim, steps_per_hold, use_euler,
    fault_code, fault_mag, onset, full, k0, k1, init, item_start, item_len, item_vector, meas,
    states, counts, final,
):  # pragma: no cover - compiled  # fmt: skip
    """:func:`simulate_batch` for work items that are all vector blocks (``item_vector`` all
    true, e.g. a bank chunk of 8 runs): the same bits, and a cold compile without the scalar
    path, which is compiled only when a batch has a scalar item (the plant's cold compile 9.1 →
    8.1 s of CPU: the helpers both paths share are compiled either way)."""
    for b in prange(item_start.shape[0]):
        _vector_block(
            p, y0, ref_u, sens_z, sens_sig, proc_amp, proc_noise, n_out, decim, steps_per_hold,
            use_euler, fault_code, fault_mag, onset, full, k0, k1, init, item_start[b],
            item_len[b], meas, states, counts, final,
        )  # fmt: skip


@njit(cache=True, parallel=True)
def simulate_batch(
    p,
    y0,
    ref_u,
    sens_z,
    sens_sig,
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
    k0,
    k1,
    init,
    item_start,
    item_len,
    item_vector,
    meas,
    states,
    counts,
    final,
):  # pragma: no cover - compiled
    """Simulate ``R`` runs of the EHA as work items (vector blocks of up to 16 runs, or runs
    one by one in scalars) in parallel.

    Parameters
    ----------
    p : (22,) float64
        Packed parameters (module docstring).
    y0 : (7,) float64
        Initial (x, v, P_m, d_a, d_b, x_n, z) with z the reference-filter state.
    ref_u : (R, n_hold) float64
        Held reference values N(mean, variance), one per hold interval.
    sens_z : (R, n_out, 3) float64
        Standard normals of the x_m, P_mm, i_cm sensor noise at each output sample.
    sens_sig : (3,) float64
        Their σ (the noise is ``sens_sig[c] * sens_z[r, k, c]``).
    proc_amp : (6,) float64
        Process-noise amplitudes sqrt(q_i / T_out); all zero switches it off.
    proc_noise : (R, n_proc, 6) float64
        Standard normals, one per output period (n_proc = n_out, or 1 when off).
    n_out, decim, steps_per_hold : int
        Output samples, plant steps per output period, plant steps per reference hold.
    use_euler : bool
        Forward Euler instead of classical RK4.
    fault_code, fault_mag, onset, full
        Fault (0 none, 1..5 = F1..F5), its full magnitude, ramp start and end [s].
    k0, k1 : int
        Output samples k0 .. k1 - 1 are simulated (0 and n_out for a whole run): the run starts
        at output sample k0 from ``init`` and ``meas`` / ``states`` are written for those samples.
    init : (R, 10) float64
        Each run's state at output sample k0: (x, v, P_m, d_a, d_b, x_n, z) and the three step
        counters (y0 and zeros at k0 = 0; else a ``final`` of a run stopped at k1 = k0).
    item_start, item_len : (n_items,) int64
        Work item b covers runs item_start[b] .. item_start[b] + item_len[b] - 1.
    item_vector : (n_items,) bool
        True: the item is one vector block (item_len <= 16); False: its runs go one by one
        through the scalar path.
    meas : (R, 4, n_out) float64, out
        x_c, x_m, P_mm, i_cm at t = k T_out.
    states : (R, 7, n_out) float64, out
        x, v, P_m, d_a, d_b, x_n, i_c at the same instants.
    counts : (R, 3) int64, out
        Plant steps with i_c saturated, Q_d saturated, spool inside the dead zone.
    final : (R, 10) float64, out
        Each run's state after output sample k1 - 1 (layout of ``init``): a later call with
        k0 = k1 continues the run, with the bits of one call over both ranges.
    """
    for b in prange(item_start.shape[0]):
        r0 = item_start[b]
        nl = item_len[b]
        if item_vector[b]:
            _vector_block(
                p,
                y0,
                ref_u,
                sens_z,
                sens_sig,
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
                k0,
                k1,
                init,
                r0,
                nl,
                meas,
                states,
                counts,
                final,
            )
        else:
            for r in range(r0, r0 + nl):
                _scalar_run(
                    p,
                    y0,
                    ref_u,
                    sens_z,
                    sens_sig,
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
                    k0,
                    k1,
                    init,
                    r,
                    meas,
                    states,
                    counts,
                    final,
                )
