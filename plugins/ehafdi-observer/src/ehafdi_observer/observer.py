"""A fixed-gain (steady-state Kalman) observer on Estimator 3's model.

Model (the paper's Estimator 3, K_SD in the seal term, parameters at their nominal values)::

    dx/dt = v
    dv/dt = -(981·5730·K_SD/(m·l_T²))·x - (981·b_eq/m)·v + (981·a/m)·P_mm      input  P_mm [ksc]
    x_m   = K_pfb·x + v1                                                        output x_m  [V]

Unlike the dual EKFs it estimates no parameter and its gain is fixed: it is one linear
time-invariant filter, so a fault shows only as a shift of its innovation ``Rx3o`` (measured −
predicted x_m). It uses nothing of ehafdi but the public estimator contract (``Estimator``,
``EstimatorConfig``, ``SignalSet``, ``Scenario``, ``ConfigError``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ehafdi.errors import ConfigError
from ehafdi.estimators import Estimator, EstimatorConfig
from ehafdi.scenario import Scenario
from ehafdi.signals import SignalSet

__all__ = ["FixedGainObserver", "ObserverConfig", "ObserverDesign", "observer_design"]


@dataclass(frozen=True)
class ObserverConfig(EstimatorConfig):
    """Tunables of the fixed-gain observer.

    Attributes
    ----------
    rate
        Observer rate [Hz]; ``None``: the measurement rate.
    q_scale
        Multiplies the P_mm sensor noise variance carried into the process noise (1 = Table 1).
    q_accel
        Extra white acceleration noise density for model error [(cm/s²)²/s]; 0 = none.
    r_scale
        Multiplies the x_m sensor noise variance (1 = Table 1).
    """

    q_scale: float = 1.0
    q_accel: float = 0.0
    r_scale: float = 1.0


@dataclass(frozen=True)
class ObserverDesign:
    """The discrete observer: ``x̂⁻[k+1] = A x̂⁻[k] + B u[k] + L (y[k] − C x̂⁻[k])``.

    Attributes
    ----------
    A, B, C
        Discrete model, shapes (2, 2), (2,), (2,).
    Q, R
        Process noise covariance (2, 2) and measurement noise variance per step.
    P
        Steady-state a-priori covariance (2, 2), the DARE solution.
    L
        Predictor gain (2,) = A·P·Cᵀ / S.
    S
        Steady-state innovation variance [V²].
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    Q: np.ndarray
    R: float
    P: np.ndarray
    L: np.ndarray
    S: float


def observer_design(scenario: Scenario, config: ObserverConfig, rate: float) -> ObserverDesign:
    """Discretise Estimator 3's model at ``rate`` and solve for the steady-state Kalman gain."""
    p, s = scenario.plant, scenario.sensors
    T = 1.0 / rate
    c1 = 981.0 * 5730.0 * p.K_SD / (p.m * p.l_T**2)
    c2 = 981.0 * p.b_eq / p.m
    c3 = 981.0 * p.a / p.m
    Ac = np.array([[0.0, 1.0], [-c1, -c2]])
    Bc = np.array([[0.0], [c3]])
    # Exact zero-order-hold discretisation (P_mm held over each period): one expm of the
    # augmented matrix [[A, B], [0, 0]]·T gives A_d and B_d together.
    import scipy.linalg  # here, not at import: loading the registry stays fast

    M = np.zeros((3, 3))
    M[:2, :2], M[:2, 2:] = Ac, Bc
    E = scipy.linalg.expm(M * T)
    A, B = E[:2, :2], E[:2, 2]
    # The measured input's noise enters like process noise through B_d (it is held over the step).
    Q = config.q_scale * s.sigma_P_mm**2 * np.outer(B, B)
    if config.q_accel > 0:
        # Van Loan: Q_d = ∫₀ᵀ e^{As} G q Gᵀ e^{Aᵀs} ds from one expm of [[-A, GqGᵀ], [0, Aᵀ]]·T.
        G = np.array([[0.0], [1.0]])
        V = np.zeros((4, 4))
        V[:2, :2], V[:2, 2:], V[2:, 2:] = -Ac, config.q_accel * (G @ G.T), Ac.T
        F = scipy.linalg.expm(V * T)
        Qa = F[2:, 2:].T @ F[:2, 2:]
        Q = Q + 0.5 * (Qa + Qa.T)  # symmetrise away rounding
    R = config.r_scale * s.sigma_x_m**2
    C = np.array([p.K_pfb, 0.0])
    # Steady-state a-priori covariance: the DARE of the filter, in scipy's dual (control) form.
    P = scipy.linalg.solve_discrete_are(A.T, C[:, None], Q, np.array([[R]]))
    S = float(C @ P @ C + R)
    L = A @ P @ C / S
    return ObserverDesign(A, B, C, Q, R, P, L, S)


class FixedGainObserver(Estimator):
    """Estimator 3's model with a fixed steady-state Kalman gain; residual ``Rx3o`` [V]."""

    name = "O3"
    consumes = ("x_m", "P_mm")
    residuals = ("Rx3o",)
    Config = ObserverConfig

    def __init__(self, scenario: Scenario, config: ObserverConfig | None = None) -> None:
        super().__init__(scenario, config)
        c = self.config
        for key in ("q_scale", "r_scale"):
            if not getattr(c, key) > 0:
                raise ConfigError(f"estimator O3: {key} must be > 0, got {getattr(c, key)!r}")
        if not c.q_accel >= 0:
            raise ConfigError(f"estimator O3: q_accel must be >= 0, got {c.q_accel!r}")
        self.design = observer_design(scenario, c, self.rate)

    def run(self, measurements: SignalSet) -> SignalSet:
        """Innovations of the fixed-gain observer for every run.

        Parameters
        ----------
        measurements
            Batched SignalSet with ``x_m`` and ``P_mm``, ``(n_runs, n_signals, n)``.

        Returns
        -------
        SignalSet
            ``Rx3o`` = x_m[k] − C·x̂⁻[k], shape ``(n_runs, 1, ceil(n / q))``.
        """
        u_set = self.inputs(measurements)
        y, u = u_set["x_m"], u_set["P_mm"]
        rx = innovations(self.design, y, u)
        return self.output(rx[:, None, :], u_set)


def innovations(d: ObserverDesign, y: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Innovation sequence of the observer for runs ``y``, ``u`` of shape ``(n_runs, n)``.

    The observer starts at the equilibrium through the first measurement, x̂⁻[0] = (y[0]/K_pfb, 0)
    with v = 0, so the recursion is linear in deviations from that equilibrium with zero initial
    state: each deviation signal goes through one second-order IIR filter along the time axis
    (scipy.signal.lfilter), vectorised over runs.
    """
    import scipy.signal  # here, not at import (half a second): loading the registry stays fast

    Abar = d.A - np.outer(d.L, d.C)  # closed-loop observer matrix
    x_eq = y[:, :1] / d.C[0]
    # Equilibrium input for that position: (I − A)·x_eq = B·u_eq with v = 0.
    k = (np.eye(2) - d.A)[:, 0]
    u_eq = x_eq * (k @ d.B) / (d.B @ d.B)
    dy = y - d.C[0] * x_eq
    du = u - u_eq
    G = np.column_stack([d.B, d.L])
    out = dy.copy()
    for j, w in enumerate((du, dy)):
        num, den = scipy.signal.ss2tf(Abar, G, d.C[None, :], np.zeros((1, 2)), input=j)
        # ss2tf gives a leading 0 in num (strictly proper): the one-step delay of the predictor.
        out -= scipy.signal.lfilter(num[0], den, w, axis=-1)
    return out
