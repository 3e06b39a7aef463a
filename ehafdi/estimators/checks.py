"""A mechanical check of the estimator contract (in the spirit of scikit-learn's
``check_estimator``).

:func:`check_estimator` builds the estimator with its default config and runs it on nominal
measurements; every failure is a :class:`~ehafdi.errors.PluginError` naming the estimator and the
plugin it came from. :func:`validate_output` is the cheap part (names, shape, time base) that the
study and the bank apply to every estimator output.
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np

from ehafdi.errors import EhafdiError, PluginError
from ehafdi.estimators.base import Estimator, decimation_factor
from ehafdi.scenario import Scenario
from ehafdi.signals import SignalSet

__all__ = ["check_estimator", "check_jacobians", "expected_samples", "validate_output"]


def _label(est: Estimator | type[Estimator], origin: str | None) -> str:
    cls = est if isinstance(est, type) else type(est)
    name = getattr(cls, "name", cls.__qualname__)
    where = origin or f"module {cls.__module__}"
    return f"estimator {name} (plugin {where})"


def expected_samples(n_samples: int, q: int) -> int:
    """Number of estimator-rate samples from ``n_samples`` measurements decimated by ``q``."""
    return -(-n_samples // q)  # ceil: samples 0, q, 2q, ... below n_samples


def validate_output(
    estimator: Estimator,
    measurements: SignalSet,
    out: object,
    *,
    origin: str | None = None,
) -> SignalSet:
    """Check one ``run`` result against the contract; return it.

    Parameters
    ----------
    estimator
        The estimator that produced ``out``.
    measurements
        What it was given, ``(n_runs, n_signals, n)`` (or unbatched, counted as one run).
    out
        What ``estimator.run(measurements)`` returned.
    origin
        The plugin's origin, for the message (default: the class's module).

    Raises
    ------
    PluginError
        ``out`` is not a batched SignalSet with the declared residual names, one run per
        measurement run, ``ceil(n / q)`` samples at ``dt = 1/rate`` from the measurements' ``t0``.
    """
    who = _label(estimator, origin)
    if not isinstance(out, SignalSet):
        raise PluginError(f"{who}: run() must return a SignalSet, got {type(out).__name__}")
    if out.names != tuple(estimator.residuals):
        raise PluginError(
            f"{who}: run() produced residuals {list(out.names)} but declares "
            f"{list(estimator.residuals)}"
        )
    try:
        q = decimation_factor(measurements.rate, estimator.rate, who=who)
    except EhafdiError as exc:
        raise PluginError(str(exc)) from None
    n_expected = expected_samples(measurements.n_samples, q)
    shape = (measurements.n_runs, len(estimator.residuals), n_expected)
    if not out.batched or out.values.shape != shape:
        raise PluginError(
            f"{who}: run() returned residuals of shape {out.values.shape}, expected {shape} "
            f"(runs, residuals, samples at {estimator.rate:g} Hz)"
        )
    # 1e-9 relative on the time base: dt is derived as q·dt_in or 1/rate, equal up to rounding.
    dt_expected = measurements.dt * q
    if not math.isclose(out.dt, dt_expected, rel_tol=1e-9):
        raise PluginError(f"{who}: residual dt {out.dt:g} s, expected {dt_expected:g} s")
    if not math.isclose(out.t0, measurements.t0, rel_tol=0, abs_tol=1e-9 * dt_expected):
        raise PluginError(f"{who}: residual t0 {out.t0:g} s, expected {measurements.t0:g} s")
    if out.values.dtype.kind != "f":
        raise PluginError(f"{who}: residuals must be floating point, got dtype {out.values.dtype}")
    return out


def _run(est: Estimator, measurements: SignalSet, who: str) -> SignalSet:
    try:
        return est.run(measurements)
    except EhafdiError:
        raise
    except Exception as exc:
        raise PluginError(f"{who}: run() raised {type(exc).__name__}: {exc}") from exc


def check_jacobians(
    model,
    x: np.ndarray,
    u: float,
    theta: np.ndarray,
    prm: np.ndarray,
    *,
    who: str = "",
    points: int = 4,
    seed: int = 0,
) -> None:
    """Check a dual-EKF model's analytic Jacobians against central differences of its ``f``.

    At ``x`` and ``points - 1`` points around it (each state moved by 1 % of ``1 + |x_j|``, θ by
    N(0, 0.01²); ``seed`` fixes them), every column of ``∂f/∂x``, ``∂f/∂θ`` and ``∂f/∂u`` must
    match ``(f(z + h e_j) - f(z - h e_j)) / 2h``.

    Parameters
    ----------
    model
        A :class:`~ehafdi.estimators.dekf.model.DekfModel`.
    x, u, theta, prm
        The base point: state ``(n,)``, input, parameters ``(p,)``, the model's ``prm``.

    Raises
    ------
    PluginError
        Naming the model, the Jacobian, the entry and both values.
    """
    rng = np.random.default_rng(seed)
    x = np.asarray(x, dtype=np.float64)
    theta = np.asarray(theta, dtype=np.float64)
    n, p = x.shape[0], theta.shape[0]
    who = who or f"dual-EKF model {model.name}"
    pts = [(x, theta)]
    for _ in range(points - 1):
        pts.append((x + 0.01 * (1 + np.abs(x)) * rng.standard_normal(n),
                    theta + 0.01 * rng.standard_normal(p)))  # fmt: skip

    def f(z, uu, th):
        return model.jacobians(z, uu, th, prm)[0]

    for z, th in pts:
        f0, A, Fth, Fu = model.jacobians(z, u, th, prm)
        # step ∝ the variable's size: truncation O(h²·f‴) and rounding O(ε|f|/h) ≈ 2e-10|f| are
        # both far below the bound, rtol 1e-5 of the entry plus 1e-6 of the row scale 1 + max|f|
        # (the bound tests/estimators/test_dekf_models.py has held E1-E3 to)
        atol = 1e-6 * (1.0 + np.abs(f0).max())
        cols = []
        for j in range(n):
            h = 1e-6 * max(1.0, abs(z[j]))
            e = np.zeros(n)
            e[j] = h
            cols.append((f"df/dx[:, {j}] ({model.states[j]})", A[:, j],
                         (f(z + e, u, th) - f(z - e, u, th)) / (2 * h)))  # fmt: skip
        for j in range(p):
            h = 1e-6
            e = np.zeros(p)
            e[j] = h
            cols.append((f"df/dtheta[:, {j}] ({model.params[j].name})", Fth[:, j],
                         (f(z, u, th + e) - f(z, u, th - e)) / (2 * h)))  # fmt: skip
        h = 1e-6 * max(1.0, abs(u))
        cols.append(("df/du", Fu, (f(z, u + h, th) - f(z, u - h, th)) / (2 * h)))
        for label, ana, num in cols:
            bad = np.abs(ana - num) > 1e-5 * np.abs(ana) + atol
            if bad.any():
                i = int(np.argmax(bad))
                raise PluginError(
                    f"{who}: analytic {label} row {i} ({model.states[i]}) is {ana[i]:.6g}, central "
                    f"differences give {num[i]:.6g} at x = {np.array2string(z, precision=4)}"
                )


def _check_dekf_model(cls, scenario: Scenario, measurements: SignalSet, who: str) -> None:
    """The Jacobian check of a dual-EKF estimator's declared model (at its filter's start)."""
    model = getattr(cls, "model", None)
    if model is None or not hasattr(model, "jacobians"):
        return
    try:
        config = cls.Config()
        prm = np.asarray(model.get("pack")(scenario.plant, config), dtype=np.float64)
        x0 = model.get("equilibrium")(scenario.plant, scenario.reference.x0, prm)
        vals = measurements.values if measurements.batched else measurements.values[None]
        u = float(vals[0, measurements.names.index(model.input), 0])
    except EhafdiError:
        raise
    except Exception as exc:
        raise PluginError(f"{who}: its model's pack/equilibrium raised {exc!r}") from exc
    check_jacobians(model, x0, u, np.zeros(model.n_params), prm, who=f"{who}, model {model.name}")


def check_estimator(
    cls: type[Estimator],
    scenario: Scenario,
    measurements: SignalSet,
    *,
    origin: str | None = None,
) -> SignalSet:
    """Check that ``cls`` keeps the estimator contract on nominal ``measurements``.

    Checks, in order: the declared attributes and a default ``Config()``; construction;
    ``fingerprint()`` is JSON-serialisable and the same for two instances; the output of
    ``run`` (names, shape, time base, float dtype: :func:`validate_output`); no NaN or inf on
    nominal data; the input is not mutated; the result is deterministic (a fresh instance and a
    second call on the same instance give the same bits); the residuals do not depend on signals
    outside ``consumes``; ``run_many`` gives the bits of ``run`` on each batch; and batching does not
    change numbers (each run alone gives the same bits as in the batch).

    Parameters
    ----------
    cls
        The estimator class.
    scenario
        The scenario the measurements come from.
    measurements
        Nominal (no-fault) measurements, batched ``(n_runs, n_signals, n)``, ``n_runs >= 2`` for
        the batching check to mean anything.
    origin
        The plugin's origin, for the messages.

    Returns
    -------
    SignalSet
        The residuals of the batched run (for further, estimator-specific checks).

    Raises
    ------
    PluginError
        Naming the estimator, its plugin and what broke.
    """
    who = _label(cls, origin)
    from ehafdi.estimators.registry import _validate_class

    _validate_class(cls, f"plugin {origin or cls.__module__}")
    try:
        config = cls.Config()
    except Exception as exc:
        raise PluginError(
            f"{who}: Config() with defaults raised {type(exc).__name__}: {exc}"
        ) from exc
    missing = [s for s in cls.consumes if s not in measurements]
    if missing:
        raise PluginError(
            f"{who}: consumes {missing}, which the measurements {list(measurements.names)} lack"
        )
    try:
        est, est2 = cls(scenario), cls(scenario, config)
    except EhafdiError:
        raise
    except Exception as exc:
        raise PluginError(f"{who}: construction raised {type(exc).__name__}: {exc}") from exc
    try:
        fp = json.dumps(est.fingerprint(), sort_keys=True)
    except TypeError as exc:
        raise PluginError(f"{who}: fingerprint() is not JSON-serialisable: {exc}") from None
    if fp != json.dumps(est2.fingerprint(), sort_keys=True):
        raise PluginError(f"{who}: fingerprint() differs between two equal instances")
    if dataclasses.asdict(est.config) != dataclasses.asdict(config):
        raise PluginError(f"{who}: the default config changed between two Config() calls")

    _check_dekf_model(cls, scenario, measurements, who)
    before = np.array(measurements.values, copy=True)
    out = validate_output(est, measurements, _run(est, measurements, who), origin=origin)
    if not np.array_equal(measurements.values, before, equal_nan=True):
        raise PluginError(f"{who}: run() modified its input measurements")
    bad = ~np.isfinite(out.values)
    if bad.any():
        r, s, k = np.argwhere(bad)[0]
        raise PluginError(
            f"{who}: residual {out.names[s]} is {out.values[r, s, k]} at run {r}, sample {k} "
            f"(t = {out.t0 + k * out.dt:g} s) on nominal data ({int(bad.sum())} non-finite values)"
        )
    again = validate_output(est, measurements, _run(est, measurements, who), origin=origin)
    fresh = validate_output(est2, measurements, _run(est2, measurements, who), origin=origin)
    for label, other in (("a second call", again), ("a fresh instance", fresh)):
        if not np.array_equal(out.values, other.values):
            diff = np.nanmax(np.abs(out.values - other.values))
            raise PluginError(
                f"{who}: not deterministic: {label} on the same data differs by up to {diff:g}"
            )
    others = [i for i, n in enumerate(measurements.names) if n not in cls.consumes]
    if others:
        # The bank reuses no-fault residuals for sensor faults on signals an estimator does not
        # consume, so reading an undeclared signal would silently corrupt results.
        shifted = np.array(measurements.values, dtype=np.float64, copy=True)
        shifted[..., others, :] += 1.0
        moved = SignalSet(measurements.names, shifted, measurements.dt, measurements.t0)
        out2 = validate_output(est, moved, _run(est, moved, who), origin=origin)
        if not np.array_equal(out.values, out2.values):
            names = [measurements.names[i] for i in others]
            raise PluginError(
                f"{who}: residuals change when signals it does not declare in consumes "
                f"({', '.join(names)}) change; declare every signal run() reads"
            )
    if measurements.batched:
        # run_many must equal run on each batch; a second batch that departs from the first
        # halfway (as a fault case departs from NF at its onset) exercises any prefix sharing
        late = np.array(measurements.values, dtype=np.float64, copy=True)
        consumed = [measurements.names.index(n) for n in cls.consumes]
        late[..., consumed, late.shape[-1] // 2 :] += 1e-3
        late_set = SignalSet(measurements.names, late, measurements.dt, measurements.t0)
        want = [out, validate_output(est, late_set, _run(est, late_set, who), origin=origin)]
        try:
            many = est.run_many([measurements, late_set])
        except EhafdiError:
            raise
        except Exception as exc:
            raise PluginError(f"{who}: run_many() raised {type(exc).__name__}: {exc}") from exc
        if len(many) != 2:
            raise PluginError(f"{who}: run_many() of 2 batches returned {len(many)} results")
        for label, w, got in zip(("first", "second"), want, many, strict=True):
            got = validate_output(est, measurements, got, origin=origin)
            if not np.array_equal(w.values, got.values):
                raise PluginError(
                    f"{who}: run_many() differs from run() on the {label} of two batches "
                    f"(by up to {np.nanmax(np.abs(w.values - got.values)):g})"
                )
    if measurements.batched and measurements.n_runs > 1:
        for r in (0, measurements.n_runs - 1):
            one = SignalSet(
                measurements.names, measurements.values[r : r + 1], measurements.dt, measurements.t0
            )
            alone = validate_output(est, one, _run(est, one, who), origin=origin)
            if not np.array_equal(alone.values[0], out.values[r]):
                diff = np.nanmax(np.abs(alone.values[0] - out.values[r]))
                raise PluginError(
                    f"{who}: run {r} alone differs from run {r} in a batch by up to {diff:g} "
                    f"(batching must not change numbers)"
                )
    return out
