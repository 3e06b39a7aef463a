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


def rk4_linear_map(A, b, h: float, nsub: int):
    """Classical RK4 with ``nsub`` steps of ``h`` on ``dx/dt = A x + b u`` (u held): ``(Φ, Γ)``.

    For a linear ODE one RK4 step is the degree-4 Taylor polynomial of ``e^{hA}``; written out
    term by term here, independent of the engine's tangent-linear recursion.
    """
    import numpy as np

    n = A.shape[0]
    hA = h * A
    eye = np.eye(n)
    phi = eye + hA + hA @ hA / 2 + hA @ hA @ hA / 6 + hA @ hA @ hA @ hA / 24
    gam = h * (eye + hA / 2 + hA @ hA / 6 + hA @ hA @ hA / 24) @ b
    Phi, Gam = eye, np.zeros(n)
    for _ in range(nsub):
        Phi, Gam = phi @ Phi, phi @ Gam + gam
    return Phi, Gam


def van_loan_quadrature(A, Qc, T: float):
    """``∫₀ᵀ e^{As} Qc e^{Aᵀs} ds`` by adaptive quadrature of the matrix integrand (scipy)."""
    from scipy.integrate import quad_vec
    from scipy.linalg import expm

    def integrand(s):
        E = expm(A * s)
        return E @ Qc @ E.T

    val, _ = quad_vec(integrand, 0.0, T, epsabs=0.0, epsrel=1e-12)
    return val


def kalman_filter(Phi, Gam, H, R, Qd, Ru: float, x0, P0, y, u):
    """The exact Kalman filter of ``x_{k+1} = Φ x_k + Γ (u_k + n_u)``, ``y_k = H x_k + n_y``.

    Plain loops over one run; ``y`` (N, m), ``u`` (N,). Prior at k = 0 is ``(x0, P0)``; the
    covariance update is in Joseph form. Returns the innovations (N, m), the NIS (N,), the
    posterior states (N, n) and covariances (N, n, n).
    """
    import numpy as np

    N, m = y.shape
    n = x0.shape[0]
    x, P = x0.astype(float).copy(), P0.astype(float).copy()
    Q = Qd + Ru * np.outer(Gam, Gam)
    innov, nis = np.zeros((N, m)), np.zeros(N)
    xs, Ps = np.zeros((N, n)), np.zeros((N, n, n))
    for k in range(N):
        if k > 0:
            x = Phi @ x + Gam * u[k - 1]
            P = Phi @ P @ Phi.T + Q
        nu = y[k] - H @ x
        S = H @ P @ H.T + R
        K = P @ H.T @ np.linalg.inv(S)
        x = x + K @ nu
        IKH = np.eye(n) - K @ H
        P = IKH @ P @ IKH.T + K @ R @ K.T
        innov[k], nis[k] = nu, nu @ np.linalg.solve(S, nu)
        xs[k], Ps[k] = x, P
    return innov, nis, xs, Ps


# --- hypotheses (a loop interpreter of the expression semantics) --------------------------------


def _hyp_div(a: float, b: float) -> float:
    """IEEE float division (x/0 is ±inf, 0/0 is nan), written out case by case."""
    import math

    if b != 0.0:
        return a / b
    if a != a or a == 0.0:
        return math.nan
    positive = (a > 0) == (math.copysign(1.0, b) > 0)
    return math.inf if positive else -math.inf


def hyp_naive_values(tree, signals, thresholds, rate=None):
    """Three-valued decision of a checked hypothesis tree at every sample, by plain recursion.

    ``signals``: name → 1-D sequence (one run); returns a list of True / False / None (undefined).
    Windows are trailing: sample k uses k-n+1..k; a window not yet full is undefined; Kleene logic.
    """
    import math

    from ehafdi.hypotheses import ast

    names = [n.name for n in ast.walk(tree) if isinstance(n, ast.Residual)]
    length = len(signals[names[0]])
    memo = {}
    series = {}  # id(node) -> list over all samples, for the recursive functions

    def recursion(node):
        """cusum / ewma / latch over the whole run, one plain loop from sample 0 (the note's
        formulas: g = max(0, g + (x - nu)), z = lam x + (1 - lam) z, both from 0 and skipping
        undefined samples; latch true from the first true b on, else b itself)."""
        if id(node) in series:
            return series[id(node)]
        out = []
        state = False if node.func == "latch" else 0.0
        for j in range(length):
            v = value(node.args[0], j)
            if node.func == "latch":
                if state or v is True:
                    state = True
                    out.append(True)
                else:
                    out.append(v)
                continue
            if v is None:
                out.append(None)
                continue
            p = value(node.args[1], j)
            if node.func == "cusum":
                t = state + (v - p)
                state = 0.0 if t < 0.0 else t  # max(0, t), a NaN kept
            else:
                state = p * v + (1.0 - p) * state
            out.append(state)
        series[id(node)] = out
        return out

    def window(node):
        w = node.args[1]
        return w.samples if w.samples is not None else round(w.seconds * rate)

    def value(node, k):
        key = (id(node), k)
        if key not in memo:
            memo[key] = compute(node, k)
        return memo[key]

    def compute(node, k):
        if isinstance(node, ast.Residual):
            return float(signals[node.name][k])
        if isinstance(node, ast.Number):
            return node.value
        if isinstance(node, ast.Threshold):
            return float(thresholds[node.name])
        if isinstance(node, ast.Let):
            return value(node.body, k)
        if isinstance(node, ast.Neg):
            v = value(node.operand, k)
            return None if v is None else -v
        if isinstance(node, (ast.Arith, ast.Compare)):
            a, b = value(node.left, k), value(node.right, k)
            if a is None or b is None:
                return None
            if node.op == "+":
                return a + b
            if node.op == "-":
                return a - b
            if node.op == "*":
                return a * b
            if node.op == "/":
                return _hyp_div(a, b)
            if node.op == ">":
                return a > b
            if node.op == ">=":
                return a >= b
            if node.op == "<":
                return a < b
            return a <= b
        if isinstance(node, ast.Not):
            v = value(node.operand, k)
            return None if v is None else not v
        if isinstance(node, ast.And):
            a, b = value(node.left, k), value(node.right, k)
            if a is False or b is False:
                return False
            if a is None or b is None:
                return None
            return True
        if isinstance(node, ast.Or):
            a, b = value(node.left, k), value(node.right, k)
            if a is True or b is True:
                return True
            if a is None or b is None:
                return None
            return False
        if node.func == "abs":
            v = value(node.args[0], k)
            return None if v is None else abs(v)
        if node.func in ("cusum", "ewma", "latch"):
            return recursion(node)[k]
        if node.func == "rise":
            if k == 0:
                return None
            now, before = value(node.args[0], k), value(node.args[0], k - 1)
            if now is False or before is True:  # b[k] & ~b[k-1], Kleene
                return False
            if now is None or before is None:
                return None
            return True
        n = window(node)
        if k < n - 1:
            return None
        vals = [value(node.args[0], j) for j in range(k - n + 1, k + 1)]
        if node.func == "consec":
            if any(v is False for v in vals):
                return False
            if any(v is None for v in vals):
                return None
            return True
        if node.func == "once":
            if any(v is True for v in vals):
                return True
            if any(v is None for v in vals):
                return None
            return False
        if any(v is None for v in vals):
            return None
        if node.func == "glr":
            best = None
            for m in range(1, n + 1):  # s_m = x[k] + ... + x[k-m+1], newest first
                s = 0.0
                for j in range(k, k - m, -1):
                    s = s + vals[j - (k - n + 1)]
                g = s * s / (2.0 * m)
                if best is None or g > best:
                    best = g
            return best
        if node.func == "std":
            s = 0.0
            for v in vals:
                s = s + v
            mu = s / n
            q = 0.0
            for v in vals:
                q = q + (v - mu) * (v - mu)
            return math.sqrt(q / n)
        if node.func == "count":
            return float(len([v for v in vals if v is True]))
        if node.func == "mean":
            s = 0.0
            for v in vals:
                s = s + v
            return s / n
        acc = vals[0]
        for v in vals[1:]:
            if (node.func == "min" and v < acc) or (node.func == "max" and v > acc):
                acc = v
        return acc

    return [value(tree, k) for k in range(length)]


def hyp_naive_sweep(tree, signals, grid, fixed, start, stop, rate=None):
    """Per grid point (itertools.product over ``grid`` in order): (alarms, defined, first) in
    samples start..stop-1 of one run, by evaluating :func:`hyp_naive_values` once per point."""
    import itertools

    out = {}
    names = list(grid)
    for idx in itertools.product(*(range(len(grid[t])) for t in names)):
        thresholds = dict(fixed)
        thresholds.update({t: grid[t][i] for t, i in zip(names, idx, strict=True)})
        vals = hyp_naive_values(tree, signals, thresholds, rate)[start:stop]
        alarms = sum(1 for v in vals if v is True)
        defined = sum(1 for v in vals if v is not None)
        first = next((start + i for i, v in enumerate(vals) if v is True), -1)
        out[idx] = (alarms, defined, first)
    return out
