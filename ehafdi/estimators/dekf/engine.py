"""Validating wrappers around the dual EKF kernels.

:func:`run_filter` checks shapes, dtypes and values, allocates the outputs and calls
:func:`ehafdi.estimators.dekf._filter.dekf` one run at a time or, for a batch, on groups of runs
in SIMD lanes (one call per thread; the same bits: one source compiled for both kinds).
:func:`discrete_step` and :func:`van_loan`
expose one discrete step of a model and its van Loan noise (used by the tests and the benchmark).
numba is imported only when one of these runs.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from ehafdi.errors import ConfigError
from ehafdi.estimators.dekf.model import DekfModel

__all__ = [
    "FilterResult",
    "balance_scale",
    "discrete_step",
    "run_filter",
    "state_size",
    "van_loan",
]

MODES = {"dual": 0, "static": 1, "joint": 2}
# batches of at least this many runs go to the lane kernel: from 3 runs on it beats the scalar
# kernel on 2 threads in wall and CPU time, at 2 runs only in CPU (docs/performance.md, Estimators)
LANES_MIN_RUNS = 3


@dataclass(frozen=True)
class FilterResult:
    """What one batched filter run produced.

    Attributes
    ----------
    innov
        Prior innovations ``y_k − H x̂⁻_k``, shape ``(runs, N, m)``.
    nis
        Normalised innovation squared ``νᵀS⁻¹ν``, shape ``(runs, N)``.
    theta, sigma_theta
        Posterior normalised parameters and their standard deviations, shape ``(runs, N, p)``.
    x, x_sigma
        Posterior states and their σ (dual: from ``P + Ψ P^w Ψᵀ``), shape ``(runs, N, n)``, or
        ``None`` unless requested.
    nees, nees_par
        State NEES (dual: with ``Ψ P^w Ψᵀ`` added to ``P``) and parameter NEES against the truth,
        shape ``(runs, N)``, or ``None`` without a truth.
    state
        The filter after the last sample, packed, shape ``(runs, S)``, when ``save_state`` was
        asked: what ``run_filter(resume=...)`` continues from.
    """

    innov: np.ndarray
    nis: np.ndarray
    theta: np.ndarray
    sigma_theta: np.ndarray
    x: np.ndarray | None
    x_sigma: np.ndarray | None
    nees: np.ndarray | None
    nees_par: np.ndarray | None
    state: np.ndarray | None = None


def _f64(a, name: str, shape: tuple[int | None, ...]) -> np.ndarray:
    arr = np.ascontiguousarray(np.asarray(a, dtype=np.float64))
    if arr.ndim != len(shape) or any(
        s is not None and s != d for s, d in zip(shape, arr.shape, strict=False)
    ):
        want = "(" + ", ".join("·" if s is None else str(s) for s in shape) + ")"
        raise ConfigError(f"dual EKF: {name} must have shape {want}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"dual EKF: {name} contains NaN or infinite values")
    return arr


def balance_scale(A: np.ndarray) -> np.ndarray:
    """Diagonal scaling ``s`` that balances ``A`` (``S⁻¹AS`` with rows and columns of similar norm).

    Parameters
    ----------
    A
        Square matrix, shape ``(n, n)``.

    Returns
    -------
    numpy.ndarray
        Positive scale factors (powers of 2), shape ``(n,)``.
    """
    from scipy.linalg import matrix_balance

    _, (scale, _) = matrix_balance(np.asarray(A, dtype=np.float64), permute=False, separate=True)
    return np.asarray(scale, dtype=np.float64)


def van_loan(
    A: np.ndarray, Qc: np.ndarray, T: float, scale: np.ndarray | None = None
) -> np.ndarray:
    """``Q_d = ∫₀ᵀ e^{As} Q_c e^{Aᵀs} ds`` by the engine's van Loan kernel.

    Parameters
    ----------
    A, Qc
        Continuous dynamics and noise density, shape ``(n, n)``.
    T
        Period [s].
    scale
        Diagonal balancing (see :func:`balance_scale`); computed from ``A`` if ``None``.

    Returns
    -------
    numpy.ndarray
        ``Q_d``, shape ``(n, n)``.
    """
    from ehafdi.estimators.dekf import _filter

    A = _f64(A, "A", (None, None))
    n = A.shape[0]
    Qc = _f64(Qc, "Qc", (n, n))
    scale = balance_scale(A) if scale is None else _f64(scale, "scale", (n,))
    Qd = np.zeros((n, n))
    _filter.vanloan(A, Qc, float(T), scale, Qd, np.zeros((9 * n, n)))
    return Qd


def discrete_step(
    model: DekfModel,
    prm: np.ndarray,
    x: np.ndarray,
    u0: float,
    u1: float,
    theta: np.ndarray,
    T: float,
    substeps: int,
    linear_input: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """One filter period of the discrete map and its derivative.

    Returns
    -------
    x_next : numpy.ndarray
        Shape ``(n,)``.
    Z : numpy.ndarray
        ``[Φ | G | Γ₀ | Γ₁] = ∂x_next/∂[x, θ, u0, u1]``, shape ``(n, n + p + 2)``.
    """
    from ehafdi.estimators.dekf import _filter
    from ehafdi.estimators.dekf._simd import L

    _check_model(model)
    x = _f64(x, "x", (model.n_states,))
    theta = _f64(theta, "theta", (model.n_params,))
    n, p = x.shape[0], theta.shape[0]
    prm = _f64(prm, "prm", (None,))
    xo = np.zeros(n)
    c = n + p + 2
    Z = np.zeros((n, -(-c // L), L))  # rows of lane vectors (padded)
    w = _filter.rk4_work(x, n, p, c)
    aux = np.zeros(max(model.n_aux, 1))
    _filter.eval_fj(model, x, float(u0), theta, prm, aux, np.zeros(n), np.zeros((n, n)),
                    np.zeros((n, p)), np.zeros(n))  # fmt: skip
    _filter.rk4_tl(
        model, x, float(u0), float(u1), bool(linear_input), theta, aux, prm, float(T),
        int(substeps), c, xo, Z, w,
    )  # fmt: skip
    return xo, Z.reshape((n, -1))[:, :c].copy()


def state_size(n: int, p: int) -> int:
    """Length of a packed filter state (x, θ, P, P^w, Ψ, P_z, Q_d) for n states, p parameters."""
    return n + p + n * n + p * p + n * p + (n + p) ** 2 + n * n


def _check_model(model: object) -> None:
    if not isinstance(model, DekfModel):
        raise ConfigError(f"dual EKF: model must be a DekfModel, got {model!r}")


def run_filter(
    *,
    model: DekfModel,
    prm: np.ndarray,
    H: np.ndarray,
    R: np.ndarray,
    Qc: np.ndarray,
    Ru: float,
    x0: np.ndarray,
    P0: np.ndarray,
    theta0: np.ndarray,
    Pw0: np.ndarray,
    Qw: np.ndarray,
    y: np.ndarray,
    u: np.ndarray,
    T: float,
    substeps: int,
    linear_input: bool,
    mode: str = "dual",
    qd_every: int = 1,
    scale: np.ndarray | None = None,
    truth_x: np.ndarray | None = None,
    truth_theta: np.ndarray | None = None,
    store_x: bool = False,
    threads: int | None = None,
    save_state: bool = False,
    resume: FilterResult | None = None,
    kernel: str = "auto",
) -> FilterResult:
    """Run the dual (or joint) EKF on a batch of runs.

    Parameters
    ----------
    model
        The model declaration (:mod:`ehafdi.estimators.dekf.models`, or a plugin's).
    prm
        Packed model parameters, shape ``(n_prm,)``.
    H, R
        Measurement matrix ``(m, n)`` and noise covariance ``(m, m)``.
    Qc
        Continuous process-noise density of the states, ``(n, n)`` [units²/s].
    Ru
        Variance of the measured input's noise (0 for a noise-free input), carried into Q through
        the discrete map's input derivative Γ.
    x0, P0
        Initial state ``(n,)`` and covariance ``(n, n)``.
    theta0, Pw0, Qw
        Initial normalised parameters ``(p,)``, their covariance and per-step random-walk
        covariance ``(p, p)``.
    y
        Measurements, ``(runs, N, m)``; sample k is at ``k·T``.
    u
        Input samples, ``(runs, N)``.
    T
        Filter period [s]; ``substeps`` RK4 substeps per period.
    linear_input
        Interpolate the input linearly over a period (noise-free inputs); else zero-order hold.
    mode
        ``"dual"`` (recurrent sensitivity, default), ``"static"`` or ``"joint"`` (augmented EKF).
    qd_every
        Recompute van Loan's Q_d every this many steps (1: every step).
    scale
        Diagonal balancing for van Loan, ``(n,)``; from the Jacobian at ``x0`` if ``None``.
    truth_x, truth_theta
        True states ``(runs, N, n)`` and normalised parameters ``(runs, N, p)`` for NEES.
    store_x
        Keep the posterior states.
    threads
        Threads for the run loop (default: numba's setting, ``numba.get_num_threads()``).
    save_state
        Keep the filter's state after the last sample (``FilterResult.state``).
    resume
        The result of a run of the same filter (same arguments, ``save_state=True``) on the first
        ``K`` samples of ``y`` and ``u``: its outputs are copied and the filter continues from its
        state at sample ``K``, giving the bits of a run over all of ``y`` (cases of one simulation
        that agree up to a fault's onset share their prefix this way).
    kernel
        ``"lanes"``: :func:`~ehafdi.estimators.dekf._filter.dekf` on groups of ``L`` runs in
        SIMD lanes (no truth, no stored states); ``"scalar"``: the same function one run at a
        time; ``"auto"`` (default): the lanes for at least :data:`LANES_MIN_RUNS` runs where
        they apply. Both give the same bits.

    Returns
    -------
    FilterResult
    """
    from ehafdi.estimators.dekf import _filter
    from ehafdi.estimators.dekf._simd import L, check_toolchain

    check_toolchain()
    _check_model(model)
    if mode not in MODES:
        raise ConfigError(f"dual EKF: mode must be one of {sorted(MODES)}, got {mode!r}")
    prm = _f64(prm, "prm", (None,))
    x0 = _f64(x0, "x0", (model.n_states,))
    n = x0.shape[0]
    theta0 = _f64(theta0, "theta0", (model.n_params,))
    p = theta0.shape[0]
    y = _f64(y, "y", (None, None, None))
    n_runs, N, m = y.shape
    H = _f64(H, "H", (m, n))
    if m > n:
        raise ConfigError(f"dual EKF: {m} measurements of {n} states; need m ≤ n")
    R = _f64(R, "R", (m, m))
    Qc = _f64(Qc, "Qc", (n, n))
    P0 = _f64(P0, "P0", (n, n))
    Pw0 = _f64(Pw0, "Pw0", (p, p))
    Qw = _f64(Qw, "Qw", (p, p))
    u = _f64(u, "u", (n_runs, N))
    if not (T > 0 and substeps >= 1 and qd_every >= 1):
        raise ConfigError(
            f"dual EKF: need T > 0, substeps ≥ 1, qd_every ≥ 1; got {T}, {substeps}, {qd_every}"
        )
    if Ru < 0:
        raise ConfigError(f"dual EKF: input-noise variance must be ≥ 0, got {Ru}")
    if scale is None:
        A = model.jacobians(x0, float(u[0, 0]) if N else 0.0, theta0, prm)[1]
        scale = balance_scale(A) if np.any(A) else np.ones(n)
    scale = _f64(scale, "scale", (n,))
    use_truth = truth_x is not None
    if use_truth:
        truth_x = _f64(truth_x, "truth_x", (n_runs, N, n))
        truth_theta = _f64(
            np.zeros((n_runs, N, p)) if truth_theta is None else truth_theta,
            "truth_theta",
            (n_runs, N, p),
        )
    else:
        truth_x = np.zeros((1, 1, n))
        truth_theta = np.zeros((1, 1, p))
    innov = np.zeros((n_runs, N, m))
    nis = np.zeros((n_runs, N))
    theta = np.zeros((n_runs, N, p))
    sig = np.zeros((n_runs, N, p))
    xpost = np.zeros((n_runs, N if store_x else 1, n))
    xsd = np.zeros((n_runs, N if store_x else 1, n))
    nees = np.full((n_runs, N if use_truth else 1), np.nan)
    nees_par = np.full((n_runs, N if use_truth else 1), np.nan)
    S = state_size(n, p)
    k0 = 0
    state_in = np.zeros((1, S))
    if resume is not None:
        k0 = resume.innov.shape[1]
        if resume.state is None or resume.state.shape != (n_runs, S) or k0 > N:
            raise ConfigError(
                f"dual EKF: resume needs a saved state of shape {(n_runs, S)} from at most {N} "
                f"samples, got {None if resume.state is None else resume.state.shape} after {k0}"
            )
        state_in = resume.state
        pairs = [(innov, resume.innov), (nis, resume.nis), (theta, resume.theta),
                 (sig, resume.sigma_theta)]  # fmt: skip
        if store_x:
            if resume.x is None:
                raise ConfigError("dual EKF: store_x with a resume that did not store states")
            pairs += [(xpost, resume.x), (xsd, resume.x_sigma)]
        if use_truth:
            if resume.nees is None:
                raise ConfigError("dual EKF: a truth with a resume that had none")
            pairs += [(nees, resume.nees), (nees_par, resume.nees_par)]
        for dst, src in pairs:
            dst[:, :k0] = src
    state_out = np.zeros((n_runs if save_state else 1, S))
    import numba

    if kernel not in ("auto", "lanes", "scalar"):
        raise ConfigError(f"dual EKF: kernel must be 'auto', 'lanes' or 'scalar', got {kernel!r}")
    # the lanes have no truth (NEES) or stored-state outputs (test and tuning paths only)
    lanes_ok = not use_truth and not store_x
    if kernel == "lanes" and not lanes_ok:
        raise ConfigError("dual EKF: the lane kernel runs without truth or stored states")
    use_lanes = kernel == "lanes" or (kernel == "auto" and lanes_ok and n_runs >= LANES_MIN_RUNS)
    kind = np.zeros((0, L)) if use_lanes else np.zeros(0)
    units = -(-n_runs // L) if use_lanes else n_runs  # groups of L runs (the last one padded)
    args = (
        kind, model, prm, H, R, Qc, float(Ru), x0, P0, theta0, Pw0, Qw, y, u, float(T),
        int(substeps), bool(linear_input), MODES[mode], int(qd_every), scale,
        truth_x, truth_theta, use_truth, bool(store_x), innov, nis, theta, sig,
        xpost, xsd, nees, nees_par, k0, state_in, N if save_state else -1, state_out,
    )  # fmt: skip
    kern = _filter.dekf
    # threads: numba's setting by default, at most one per run (group); each thread calls the
    # nogil kernel on runs (groups) i, i + t, i + 2t, … (independent: the split changes no bit)
    t = numba.get_num_threads() if threads is None else int(threads)
    t = max(1, min(t, numba.config.NUMBA_NUM_THREADS, units))
    with warnings.catch_warnings():
        # numba's pedantic SSA check flags a loop variable of an inlined accessor on the first
        # (compiling) call; it is an internal assumption check, not a problem of the code
        warnings.simplefilter("ignore", numba.core.errors.NumbaIRAssumptionWarning)
        if t == 1:
            kern(0, 1, *args)
        else:
            from concurrent.futures import ThreadPoolExecutor

            with ThreadPoolExecutor(t) as pool:
                for f in [pool.submit(kern, i, t, *args) for i in range(t)]:
                    f.result()
    return FilterResult(
        innov=innov,
        nis=nis,
        theta=theta,
        sigma_theta=sig,
        x=xpost if store_x else None,
        x_sigma=xsd if store_x else None,
        nees=nees if use_truth else None,
        nees_par=nees_par if use_truth else None,
        state=state_out if save_state else None,
    )
