"""The estimator contract: base-class helpers (rate, decimation, batching) and
``check_estimator`` — each way of breaking the contract is caught, and every registered estimator
(built-ins and the example plugin) passes."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from ehafdi.errors import ConfigError, PluginError
from ehafdi.estimators import (
    Estimator,
    EstimatorConfig,
    check_estimator,
    decimation_factor,
    load_registry,
    validate_output,
)
from ehafdi.scenario import Scenario
from ehafdi.signals import SignalSet

SC = Scenario()
NAMES = ("x_c", "x_m", "P_mm", "i_cm")


def synthetic(runs=3, n=50, dt=1e-3, seed=0):
    """Measurements with independent random values (for helpers that do no physics)."""
    v = np.random.default_rng(seed).normal(size=(runs, 4, n))
    return SignalSet(NAMES, v, dt, 0.0)


@dataclass(frozen=True)
class LagConfig(EstimatorConfig):
    gain: float = 0.5


class Lag(Estimator):
    """A correct toy estimator: a first-order filter of x_m per run, residual x_m − filtered."""

    name = "Lag"
    consumes = ("x_m", "P_mm")
    residuals = ("Rlag", "Plag")
    Config = LagConfig

    def run(self, measurements):
        u = self.inputs(measurements)
        y = u["x_m"]
        est = np.empty_like(y)
        acc = y[:, 0].copy()
        for k in range(y.shape[-1]):
            est[:, k] = acc
            acc = acc + self.config.gain * (y[:, k] - acc)
        r = np.stack([y - est, u["P_mm"] - u["P_mm"][:, :1]], axis=1)
        return self.output(r, u)


# --- base helpers --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("meas", "rate", "q"), [(1000.0, 1000.0, 1), (1000.0, 500.0, 2), (1e5, 1000.0, 100)]
)
def test_decimation_factor(meas, rate, q):
    assert decimation_factor(meas, rate) == q


@pytest.mark.parametrize("rate", [300.0, 2000.0, 0.0, -5.0, float("nan")])
def test_decimation_factor_rejects(rate):
    with pytest.raises(ConfigError, match="rate"):
        decimation_factor(1000.0, rate)


def test_inputs_selects_batches_and_decimates():
    m = synthetic(runs=2, n=11)
    est = Lag(SC, LagConfig(rate=500.0))
    assert est.rate == 500.0 and Lag(SC).rate == SC.timing.output_rate
    u = est.inputs(m)
    assert u.names == ("x_m", "P_mm") and u.values.shape == (2, 2, 6)  # ceil(11 / 2)
    assert u.dt == pytest.approx(2e-3) and u.t0 == 0.0
    np.testing.assert_array_equal(u["x_m"], m["x_m"][:, ::2])  # point sampling
    one = est.inputs(m.run(1))  # an unbatched set becomes a batch of one
    np.testing.assert_array_equal(one.values[0], u.values[1])
    with pytest.raises(ConfigError, match=r"lack \['P_mm'\]"):
        est.inputs(m.select(["x_m"]))
    with pytest.raises(ConfigError, match="must be a LagConfig"):
        Lag(SC, EstimatorConfig())


def test_fingerprint_is_json_and_follows_the_config():
    a, b = Lag(SC), Lag(SC, LagConfig(gain=0.25))
    fa = json.loads(json.dumps(a.fingerprint()))
    assert fa["estimator"] == "Lag" and fa["config"] == {"rate": None, "gain": 0.5}
    assert a.fingerprint() != b.fingerprint()


def test_a_correct_estimator_passes():
    out = check_estimator(Lag, SC, synthetic())
    assert out.names == ("Rlag", "Plag") and out.values.shape == (3, 2, 50)


# --- every way of breaking the contract ----------------------------------------------------------


def broken(name, run):
    cls = type(f"Broken{name}", (Lag,), {"name": name, "run": run})
    return cls


def _wrong_names(self, m):
    out = Lag.run(self, m)
    return SignalSet(("Rlag", "Other"), out.values, out.dt)


def _wrong_shape(self, m):
    out = Lag.run(self, m)
    return SignalSet(out.names, out.values[..., 1:], out.dt)  # one sample short


def _runs_merged(self, m):
    out = Lag.run(self, m)
    return SignalSet(out.names, out.values[0], out.dt)  # unbatched


def _wrong_dt(self, m):
    out = Lag.run(self, m)
    return SignalSet(out.names, out.values, out.dt * 2)


def _wrong_t0(self, m):
    out = Lag.run(self, m)
    return SignalSet(out.names, out.values, out.dt, 0.5)


def _nan(self, m):
    out = Lag.run(self, m)
    v = np.array(out.values)
    v[1, 0, 7] = np.nan
    return SignalSet(out.names, v, out.dt)


def _mutates(self, m):
    m.values.setflags(write=True)
    m.values[0, 1, 0] += 1.0
    return Lag.run(self, m)


_calls = {"n": 0}


def _nondeterministic(self, m):
    _calls["n"] += 1
    out = Lag.run(self, m)
    return SignalSet(out.names, out.values + 1e-12 * _calls["n"], out.dt)


def _batch_dependent(self, m):
    out = Lag.run(self, m)
    return SignalSet(out.names, out.values - out.values.mean(axis=0), out.dt)


def _reads_undeclared(self, m):
    out = Lag.run(self, m)
    return SignalSet(out.names, out.values + 1e-3 * m["i_cm"][:, None, :], out.dt)


def _raises(self, m):
    raise ZeroDivisionError("oops")


def _returns_array(self, m):
    return np.zeros((3, 2, 50))


def _int_dtype(self, m):
    out = Lag.run(self, m)
    return SignalSet(out.names, out.values.astype(np.int64), out.dt)


@pytest.mark.parametrize(
    ("run", "match"),
    [
        (_wrong_names, r"produced residuals \['Rlag', 'Other'\] but declares"),
        (_wrong_shape, r"shape \(3, 2, 49\), expected \(3, 2, 50\)"),
        (_runs_merged, r"shape \(2, 50\), expected \(3, 2, 50\)"),
        (_wrong_dt, "residual dt"),
        (_wrong_t0, "residual t0"),
        (_nan, r"residual Rlag is nan at run 1, sample 7"),
        (_mutates, "modified its input"),
        (_nondeterministic, "not deterministic"),
        (_batch_dependent, "alone differs from run 0 in a batch"),
        (_reads_undeclared, r"does not declare in consumes \(x_c, i_cm\)"),
        (_raises, "run\\(\\) raised ZeroDivisionError: oops"),
        (_returns_array, "must return a SignalSet, got ndarray"),
        (_int_dtype, "floating point"),
    ],
)
def test_contract_violations_name_the_plugin(run, match):
    cls = broken("Bad", run)
    with pytest.raises(PluginError, match=match) as exc:
        check_estimator(cls, SC, synthetic(), origin="'badplug', /x/badplug.py")
    msg = str(exc.value)
    assert msg.startswith("estimator Bad (plugin 'badplug', /x/badplug.py)") and "\n" not in msg


def test_unfrozen_or_failing_config_and_missing_inputs():
    class NeedsICM(Lag):
        name = "NeedsICM"
        consumes = ("i_cm", "q_z")

    with pytest.raises(PluginError, match=r"consumes \['q_z'\]"):
        check_estimator(NeedsICM, SC, synthetic())

    @dataclass(frozen=True)
    class NoDefault(EstimatorConfig):
        gain: float = dataclasses.field(default_factory=lambda: 1 / 0)

    class BadConfig(Lag):
        name = "BadConfig"
        Config = NoDefault

    with pytest.raises(PluginError, match=r"Config\(\) with defaults raised ZeroDivisionError"):
        check_estimator(BadConfig, SC, synthetic())


def test_validate_output_checks_decimated_time_base():
    m = synthetic(runs=2, n=9)
    est = Lag(SC, LagConfig(rate=500.0))
    out = est.run(m)
    assert validate_output(est, m, out) is out and out.n_samples == 5
    bad = SignalSet(out.names, out.values, m.dt)  # claims the measurement rate
    with pytest.raises(PluginError, match="residual dt"):
        validate_output(est, m, bad)


# --- every registered estimator keeps the contract -----------------------------------------------

_REGISTRY = load_registry(env=False)
if "O3" not in _REGISTRY:  # the example plugin not pip-installed (CI installs it): load its source
    _SRC = Path(__file__).resolve().parents[2] / "plugins" / "ehafdi-observer" / "src"
    _REGISTRY = load_registry([_SRC], env=False)


@pytest.fixture(scope="module")
def nominal():
    """2 no-fault runs of 2 s of the paper's scenario (short, so the check stays fast)."""
    from ehafdi.plant import simulate

    t = dataclasses.replace(SC.timing, t_end=2.0, steady_start=1.0)
    sc = dataclasses.replace(SC, timing=t)
    return sc, simulate(sc, runs=2).measurements


def test_registry_loaded_cleanly():
    assert _REGISTRY.errors == []
    assert {"E1", "E2", "E3", "O3"} <= set(_REGISTRY.names())  # built-ins and the example


@pytest.mark.parametrize("name", _REGISTRY.names())
def test_registered_estimator_keeps_the_contract(name, nominal):
    sc, meas = nominal
    info = _REGISTRY.info(name)
    out = check_estimator(info.cls, sc, meas, origin=info.origin)
    assert out.values.shape == (2, len(info.cls.residuals), meas.n_samples)


def test_presets():
    @dataclass(frozen=True)
    class Tuned(EstimatorConfig):
        gain: float = 0.5
        PRESETS = {"default": {}, "fast": {"gain": 0.9}}  # noqa: RUF012

    assert Tuned.preset("fast") == Tuned(gain=0.9) and Tuned.preset("default") == Tuned()
    assert EstimatorConfig.preset("default") == EstimatorConfig()
    with pytest.raises(ConfigError, match=r"unknown estimator preset 'slow'; known presets"):
        Tuned.preset("slow")
