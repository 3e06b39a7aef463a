"""The paper's Estimators 1, 2 and 3 as dual EKFs (Section 3; notes/estimation-and-semantics.md §A).

======  =================  ================  =======================  ======================
name    input              measurements      states                   residuals
======  =================  ================  =======================  ======================
E1      x_c (exact)        x_m, P_mm         x v P_m d_a d_b x_n      Rx1 Rp1 K1 B1
E2      i_cm (noisy)       x_m, P_mm         x v P_m d_a d_b          Rx2 Rp2 K2 B2
E3      P_mm (noisy)       x_m               x v                      Rx3 K3
======  =================  ================  =======================  ======================

Measurement residuals are prior innovations (``Rx = x_m − K_pfb·x̂⁻``, ``Rp = P_mm − P̂_m⁻``);
parameter residuals are nominal − estimate (``K = K_nom − K̂_SD``, ``B = β_nom − β̂``), the paper's
sign. Every tunable lives in the frozen ``Config``; ``Config.preset("fast")`` (or ``Config.fast()``)
gives the fast-tracking tuning, the default serves detection (docs/estimators.md explains both).
numba is imported only when a filter runs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ehafdi.errors import ConfigError
from ehafdi.estimators.base import Estimator, EstimatorConfig
from ehafdi.estimators.dekf import declarations
from ehafdi.estimators.dekf.model import DekfModel
from ehafdi.scenario import Scenario
from ehafdi.signals import SignalSet

__all__ = ["E1", "E2", "E3", "DekfConfig", "DualEKFEstimator"]


def q_from_tau(tau: float, T: float) -> float:
    """Per-step random-walk variance of a normalised parameter with time constant ``tau`` [s].

    ``q = (T/τ)²``: the steady gain of a random-walk (local-level) filter with unit information per
    step is ``√q = T/τ``, i.e. it forgets with time constant ``τ``. With information ``J`` per step
    the real tracking time constant is ``τ/√J``; docs/estimators.md gives the measured ones.
    """
    return math.inf if tau == 0 else (T / tau) ** 2


@dataclass(frozen=True)
class DekfConfig(EstimatorConfig):
    """Tunables shared by the three dual EKFs (each estimator class sets its own defaults).

    Attributes
    ----------
    rate
        Filter rate [Hz]; ``None``: the measurement rate (must divide it).
    mode
        ``"dual"`` (Wan & Nelson, recurrent parameter sensitivity), ``"static"`` (one-step
        sensitivity) or ``"joint"`` (augmented-state EKF).
    substeps
        RK4 substeps per filter period (mean and tangent-linear covariance transition).
    qd_every
        Recompute van Loan's Q_d every this many steps.
    q_c
        Continuous process-noise density per state [units²/s] (tuned on NEES).
    p0
        Initial state variances.
    tau_K, tau_beta
        Random-walk time constants [s] of θ_K = K_SD/K_nom − 1 and θ_β = ln(β/β_nom):
        per-step variance ``(T/τ)²`` (see :func:`q_from_tau`).
    sigma0_K, sigma0_beta
        Initial σ of θ_K and θ_β (relative).
    eps_dz, eps_sgn, floor
        Model smoothing: softplus dead-zone width [mA], ``tanh(s/eps_sgn)`` for sgn [mA], floor under
        the orifice root [ksc] (E1, E2).
    input_noise_gain
        Multiplies the measured input's noise variance (E2, E3). With a first-order hold each input
        sample's noise enters two consecutive steps; the filter treats the steps' noises as
        independent, and this gain (tuned on NEES) covers the neglected positive correlation.
    """

    rate: float | None = None
    mode: str = "dual"
    substeps: int = 2
    qd_every: int = 10  # van Loan every 10 ms: NEES/NIS equal to 3 decimals vs every step (docs)
    q_c: tuple[float, ...] = ()
    p0: tuple[float, ...] = ()
    tau_K: float = 200.0
    tau_beta: float = 3.162
    sigma0_K: float = 0.01
    sigma0_beta: float = 0.01
    eps_dz: float = 0.005
    eps_sgn: float = 0.01
    floor: float = 1.0
    input_noise_gain: float = 1.0

    PRESETS: ClassVar[dict[str, dict[str, Any]]] = {
        "default": {},
        # fast tracking of K_SD and β (q_θK = 1e-8, q_θβ = 1e-6 per 1 ms step): K/B follow F4/F5
        # within about a second, but the innovations lose most of F1, F2, F4 (feasibility-dmatrix §4)
        "fast": {"tau_K": 10.0, "tau_beta": 1.0},
    }

    @classmethod
    def preset(cls, name: str) -> DekfConfig:
        """The named tuning (``"default"`` or ``"fast"``)."""
        try:
            return cls(**cls.PRESETS[name])
        except KeyError:
            raise ConfigError(
                f"unknown estimator preset {name!r}; known presets: {sorted(cls.PRESETS)}"
            ) from None

    @classmethod
    def fast(cls) -> DekfConfig:
        """The fast-tracking preset."""
        return cls.preset("fast")

    def __post_init__(self) -> None:
        if self.mode not in ("dual", "static", "joint"):
            raise ConfigError(f"mode must be 'dual', 'static' or 'joint', got {self.mode!r}")
        if not (isinstance(self.substeps, int) and self.substeps >= 1):
            raise ConfigError(f"substeps must be an integer ≥ 1, got {self.substeps!r}")
        if not (isinstance(self.qd_every, int) and self.qd_every >= 1):
            raise ConfigError(f"qd_every must be an integer ≥ 1, got {self.qd_every!r}")
        for name in ("tau_K", "tau_beta"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be > 0 seconds, got {getattr(self, name)!r}")
        for name in ("sigma0_K", "sigma0_beta", "eps_dz", "eps_sgn", "floor", "input_noise_gain"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if any(not q >= 0 for q in self.q_c) or any(not v > 0 for v in self.p0):
            raise ConfigError(f"q_c must be ≥ 0 and p0 > 0, got q_c={self.q_c}, p0={self.p0}")
        if self.rate is not None and not self.rate > 0:
            raise ConfigError(f"rate must be > 0 Hz, got {self.rate!r}")


# per-sample noise σ of each sensor channel (the Scenario's SensorSpec field); x_c is exact
SENSOR_SIGMA = {"x_m": "sigma_x_m", "P_mm": "sigma_P_mm", "i_cm": "sigma_i_cm", "x_c": None}


class DualEKFEstimator(Estimator):
    """A dual EKF on a declared :class:`~ehafdi.estimators.dekf.model.DekfModel`: build the model
    arrays, decimate, run the engine, name the outputs.

    A subclass sets ``model`` and the :class:`~ehafdi.estimators.base.Estimator` attributes
    (``name``, ``consumes``, ``residuals``: one per measured output, then one per parameter) and
    a :class:`DekfConfig` subclass with ``q_c`` and ``p0`` for its states. Parameter residuals
    are nominal − estimate: ``−nom·θ`` (relative) and ``nom·(−expm1 θ)`` (log).
    """

    model: ClassVar[DekfModel]
    Config: ClassVar[type[DekfConfig]] = DekfConfig

    def __init_subclass__(cls, **kw: Any) -> None:
        super().__init_subclass__(**kw)
        m = cls.__dict__.get("model")
        if m is None:
            return
        if not isinstance(m, DekfModel):
            raise ConfigError(f"{cls.__name__}.model must be a DekfModel, got {m!r}")
        cls.n_states, cls.n_params = m.n_states, m.n_params
        cls.input_signal = m.input
        cls.meas_signals = tuple(o.signal for o in m.outputs)
        cls.linear_input = m.linear_input
        want = len(m.outputs) + m.n_params
        if "residuals" in cls.__dict__ and len(cls.residuals) != want:
            raise ConfigError(
                f"{cls.__name__}: {len(cls.residuals)} residual names for model {m.name}'s "
                f"{len(m.outputs)} outputs and {m.n_params} parameters"
            )

    def __init__(self, scenario: Scenario, config: DekfConfig | None = None) -> None:
        super().__init__(scenario, config)
        c = self.config
        if not isinstance(c, DekfConfig):
            raise ConfigError(f"{self.name}: config must be a {self.Config.__name__}, got {c!r}")
        if len(c.q_c) != self.n_states or len(c.p0) != self.n_states:
            raise ConfigError(
                f"{self.name}: q_c and p0 need {self.n_states} entries (one per state), got "
                f"{len(c.q_c)} and {len(c.p0)}"
            )

    # --- model arrays -------------------------------------------------------------------------
    def _sigma(self, sig: float) -> float:
        """Per-output-sample noise σ of a sensor channel (SensorSpec.noise_at)."""
        sc = self.scenario
        if sc.sensors.noise_at == "plant":
            # noise at every plant step averaged over an output period: σ/√decimation
            dec = round(1.0 / (sc.timing.output_rate * sc.timing.dt))
            return sig / math.sqrt(max(dec, 1))
        return sig

    def _noise(self, signal: str) -> float:
        field_ = SENSOR_SIGMA.get(signal)
        if signal not in SENSOR_SIGMA:
            raise ConfigError(f"{self.name}: no sensor noise known for signal {signal!r}")
        return 0.0 if field_ is None else float(getattr(self.scenario.sensors, field_))

    def _arrays(self, T: float) -> dict[str, Any]:
        sc, c, mdl = self.scenario, self.config, self.model
        prm = np.asarray(mdl.get("pack")(sc.plant, c), dtype=np.float64)
        p = self.n_params
        H = mdl.H(sc.plant)
        R = np.diag([self._sigma(self._noise(s)) ** 2 for s in self.meas_signals])
        # Table 1 noise is per sample: R directly (estimation-and-semantics.md §A.7 rule 4)
        Ru = c.input_noise_gain * self._sigma(self._noise(self.input_signal)) ** 2
        taus = tuple(getattr(c, q.tau) for q in mdl.params)
        sig0 = tuple(getattr(c, q.sigma0) for q in mdl.params)
        x0 = np.asarray(mdl.get("equilibrium")(sc.plant, sc.reference.x0, prm), dtype=np.float64)
        return dict(
            model=mdl, prm=prm, H=H, R=R, Qc=np.diag(np.asarray(c.q_c, float)), Ru=Ru,
            x0=x0, P0=np.diag(np.asarray(c.p0, float)), theta0=np.zeros(p),
            Pw0=np.diag(np.square(sig0)), Qw=np.diag([q_from_tau(t, T) for t in taus]),
            T=T, substeps=c.substeps, linear_input=self.linear_input, mode=c.mode,
            qd_every=c.qd_every,
        )  # fmt: skip

    def _decimation(self, measurements: SignalSet) -> int:
        rate = self.config.rate or measurements.rate
        ratio = measurements.rate / rate
        dec = round(ratio)
        if dec < 1 or abs(ratio - dec) > 1e-9 * max(ratio, 1.0):
            raise ConfigError(
                f"{self.name}: rate {rate:g} Hz must divide the measurement rate "
                f"{measurements.rate:g} Hz"
            )
        return dec

    def _inputs(self, measurements: SignalSet) -> tuple[np.ndarray, np.ndarray, int]:
        missing = [s for s in self.consumes if s not in measurements]
        if missing:
            raise ConfigError(
                f"{self.name}: measurements lack {missing}; it consumes {list(self.consumes)}, "
                f"got {list(measurements.names)}"
            )
        dec = self._decimation(measurements)
        vals = measurements.values if measurements.batched else measurements.values[None]
        idx = [measurements.names.index(s) for s in self.meas_signals]
        y = np.ascontiguousarray(np.moveaxis(vals[:, idx, ::dec], 1, 2), dtype=np.float64)
        u = np.ascontiguousarray(vals[:, measurements.names.index(self.input_signal), ::dec])
        return y, u.astype(np.float64), dec

    # --- running ------------------------------------------------------------------------------
    def filter(
        self,
        measurements: SignalSet,
        states: SignalSet | None = None,
        theta_true: np.ndarray | None = None,
        *,
        store_x: bool = False,
        threads: int | None = None,
    ):
        """Run the filter and return the engine's full :class:`~.engine.FilterResult`.

        Parameters
        ----------
        measurements
            Batched (or single-run) measurements holding :attr:`consumes`.
        states
            The true plant states (``Simulation.states``) for NEES, or ``None``.
        theta_true
            True normalised parameters ``(runs, N, p)`` on the filter's time base (default 0, the
            no-fault truth).
        """
        from ehafdi.estimators.dekf import engine

        y, u, dec = self._inputs(measurements)
        T = measurements.dt * dec
        truth = None
        if states is not None:
            sv = states.values if states.batched else states.values[None]
            truth = np.moveaxis(sv[:, : self.n_states, ::dec], 1, 2)
        return engine.run_filter(
            **self._arrays(T), y=y, u=u, truth_x=truth, truth_theta=theta_true,
            store_x=store_x, threads=threads,
        )  # fmt: skip

    def run(self, measurements: SignalSet) -> SignalSet:
        """Residuals ``(runs, len(residuals), N)`` on the filter's time base (see the module doc)."""
        return self._residuals(self.filter(measurements), measurements)

    def run_many(self, measurements: Sequence[SignalSet]) -> list[SignalSet]:
        """:meth:`run` on each batch, filtering the samples they all share only once.

        The filter's inputs (measurements and input signal, at the filter rate) are compared bit
        for bit; up to the first sample where any batch differs from the first, one filter run
        serves all of them, and each batch continues from its saved state
        (``engine.run_filter(resume=...)``), so every result has the bits of :meth:`run`.
        """
        from ehafdi.estimators.dekf import engine

        ms = list(measurements)
        if len(ms) < 2 or not all(m.batched for m in ms):
            return [self.run(m) for m in ms]
        ins = [self._inputs(m) for m in ms]
        y0, u0, dec = ins[0]
        if any(y.shape != y0.shape for y, _, _ in ins):
            return [self.run(m) for m in ms]
        K = y0.shape[1]
        for y, u, _ in ins[1:]:
            # bit patterns, not values: −0.0 and 0.0 (or two NaNs) must not count as equal
            diff = np.any(y.view(np.uint64) != y0.view(np.uint64), axis=(0, 2))
            diff |= np.any(u.view(np.uint64) != u0.view(np.uint64), axis=0)
            hit = np.flatnonzero(diff[:K])
            if hit.size:
                K = int(hit[0])
        if K < 1:
            return [self.run(m) for m in ms]
        arrays = self._arrays(ms[0].dt * dec)
        pre = engine.run_filter(**arrays, y=y0[:, :K], u=u0[:, :K], save_state=True)
        out = []
        for (y, u, _), m in zip(ins, ms, strict=True):
            res = pre if K == y.shape[1] else engine.run_filter(**arrays, y=y, u=u, resume=pre)
            out.append(self._residuals(res, m))
        return out

    def _residuals(self, res, measurements: SignalSet) -> SignalSet:
        """The residual SignalSet of a :class:`~.engine.FilterResult` (innovations, K, B)."""
        from ehafdi.estimators.dekf._filter import neg_expm1_scaled

        dec = self._decimation(measurements)
        p = self.scenario.plant
        rows = [res.innov[:, :, i] for i in range(res.innov.shape[2])]
        for j, q in enumerate(self.model.params):
            nom = getattr(p, q.nominal)
            if q.norm == "relative":
                rows.append(-nom * res.theta[:, :, j])  # K = K_nom − K_nom(1 + θ_K)
            else:
                # B = β_nom − β_nom·e^θ_β, through libm: the same bits on every CPU
                th = np.ascontiguousarray(res.theta[:, :, j])
                b = np.empty_like(th)
                neg_expm1_scaled(th, float(nom), b)
                rows.append(b)
        out = np.stack(rows, axis=1)
        if not measurements.batched:
            out = out[0]
        return SignalSet(self.residuals, out, measurements.dt * dec, measurements.t0)

    def fingerprint(self) -> dict[str, Any]:
        fp = super().fingerprint()
        fp["engine"] = "dekf-1"
        return fp


# Tunings (docs/estimators.md): q_c tuned on the state NEES (feasibility-dmatrix.md §2), P0 covers
# the smoothed-model equilibrium's distance to the plant's, RK4 substeps from eha-model.md §7.
@dataclass(frozen=True)
class E1Config(DekfConfig):
    """Tunables of E1 (states x v P_m d_a d_b x_n); see :class:`DekfConfig`."""

    # 1/50 of feasibility-dmatrix.md's joint-EKF q_c: with the sharper dead zone the model error is
    # smaller, and this brings the ensemble NEES to n (docs/estimators.md)
    q_c: tuple[float, ...] = (2e-10, 2e-6, 2e-3, 2e-8, 2e-4, 2e-10)
    p0: tuple[float, ...] = (1e-4, 1e-2, 1.0, 1e-4, 1.0, 1e-4)
    substeps: int = 2  # 2 × 0.5 ms RK4: margin around the smoothed dead zone (eha-model.md §7)
    eps_dz: float = 0.002  # sharp smoothed dead zone: NEES bursts at flow reversals shrink


@dataclass(frozen=True)
class E2Config(DekfConfig):
    """Tunables of E2 (states x v P_m d_a d_b); see :class:`DekfConfig`."""

    q_c: tuple[float, ...] = (1e-7, 1e-3, 1.0, 1e-5, 0.1)
    p0: tuple[float, ...] = (1e-4, 1e-2, 1.0, 1e-4, 1.0)
    substeps: int = 2
    input_noise_gain: float = 1.7  # first-order hold of i_cm: NEES-tuned (docs/estimators.md)


@dataclass(frozen=True)
class E3Config(DekfConfig):
    """Tunables of E3 (states x v); see :class:`DekfConfig`."""

    q_c: tuple[float, ...] = (1e-6, 1e-2)
    p0: tuple[float, ...] = (1e-4, 1e-2)
    substeps: int = 1  # eigenvalues −49 ± 27j: one 1 ms RK4 step is far inside its stability limit


class E1(DualEKFEstimator):
    """Estimator 1: the closed loop driven by the command x_c, measuring x_m and P_mm."""

    name = "E1"
    consumes = ("x_c", "x_m", "P_mm")
    residuals = ("Rx1", "Rp1", "K1", "B1")
    Config = E1Config
    model = declarations.E1


class E2(DualEKFEstimator):
    """Estimator 2: valve, hydraulics and mechanics driven by the measured current i_cm."""

    name = "E2"
    consumes = ("i_cm", "x_m", "P_mm")
    residuals = ("Rx2", "Rp2", "K2", "B2")
    Config = E2Config
    model = declarations.E2


class E3(DualEKFEstimator):
    """Estimator 3: the mechanics driven by the measured pressure P_mm, measuring x_m."""

    name = "E3"
    consumes = ("P_mm", "x_m")
    residuals = ("Rx3", "K3")
    Config = E3Config
    model = declarations.E3
