"""The estimator (residual generator) contract.

An estimator declares its ``name``, the measurement signals it ``consumes``, the ``residuals`` it
produces and its tunables as one frozen ``Config`` dataclass. It is built from a scenario (whose
nominal plant parameters and sensor noise its model uses) and a config, and turns a batch of
measurement runs into a batch of residual runs::

    est = SomeEstimator(scenario, SomeEstimator.Config(...))
    residuals = est.run(measurements)      # SignalSet (runs, len(est.residuals), samples)

Measurement residuals are measured − predicted; parameter residuals are nominal − estimated.
Estimators run at their own :attr:`Estimator.rate` (default: the scenario's output rate, 1 kHz),
decimating the measurements when the measurement rate is an integer multiple of it. The helpers
:meth:`Estimator.inputs` (validate, batch, select, decimate) and :meth:`Estimator.output` (wrap the
residual array on the estimator's time base) do the bookkeeping so that ``run`` is only numerics::

    def run(self, measurements):
        u = self.inputs(measurements)              # (runs, len(consumes), n) at self.rate
        r = my_filter(u["x_m"], u["P_mm"], ...)    # (runs, len(residuals), n)
        return self.output(r, u)

:func:`ehafdi.estimators.checks.check_estimator` checks the contract mechanically.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib
import importlib.util
import math
import sys
from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any, ClassVar

import numpy as np

from ehafdi.errors import ConfigError
from ehafdi.scenario import Scenario
from ehafdi.signals import SignalSet

__all__ = ["Estimator", "EstimatorConfig", "decimation_factor"]


@dataclass(frozen=True)
class EstimatorConfig:
    """Base of every estimator's frozen tunables. ``rate`` of ``None`` means the scenario's
    output (measurement) rate.

    ``PRESETS`` maps a tuning name to field overrides of the defaults (``"default"`` is always
    ``{}``); :meth:`preset` builds one, and ``ehafdi residuals --preset`` picks one by name.
    Presets live here, on the Config class (the registry refuses ``PRESETS`` on the Estimator
    class, where nothing would read them, and builds every preset once at registration).

    Every config is checked on construction by :meth:`validate` (so ``--set``, presets and
    ``dataclasses.replace`` are all checked): override it to state a field's range.
    """

    rate: float | None = None  # estimator rate [Hz]

    PRESETS: ClassVar[dict[str, dict[str, Any]]] = {"default": {}}

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Check the values; raise :class:`~ehafdi.errors.ConfigError` naming the field.

        The default: every number (and every number in a tuple) is finite, and ``rate``, when
        given, is positive. Override it (calling ``super().validate()``) to add a plugin's
        ranges, e.g. a time constant ``tau > 0``::

            def validate(self):
                super().validate()
                if not self.tau > 0:
                    raise ConfigError(f"tau = {self.tau!r}: expected a time constant > 0 s")
        """
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            items = value if isinstance(value, tuple | list) else (value,)
            for v in items:
                if isinstance(v, float) and not math.isfinite(v):
                    raise ConfigError(f"{f.name} = {value!r}: expected a finite number")
        if self.rate is not None and not (
            isinstance(self.rate, int | float) and math.isfinite(self.rate) and self.rate > 0
        ):
            raise ConfigError(f"rate = {self.rate!r}: expected a positive number of Hz or None")

    @classmethod
    def preset(cls, name: str) -> EstimatorConfig:
        """The named tuning: the defaults with ``PRESETS[name]`` applied."""
        if name not in cls.PRESETS:
            raise ConfigError(
                f"unknown estimator preset {name!r}; known presets: {sorted(cls.PRESETS)}"
            )
        return cls(**cls.PRESETS[name])


def decimation_factor(measurement_rate: float, rate: float, *, who: str = "estimator") -> int:
    """The integer ``q`` with ``measurement_rate == q * rate``.

    Parameters
    ----------
    measurement_rate
        Rate of the measurements [Hz].
    rate
        Rate the estimator runs at [Hz].
    who
        Named in the error message.

    Raises
    ------
    ConfigError
        When ``rate`` is not positive or does not divide ``measurement_rate``.
    """
    if not (math.isfinite(rate) and rate > 0):
        raise ConfigError(f"{who}: rate must be a positive number of Hz, got {rate!r}")
    ratio = measurement_rate / rate
    q = round(ratio)
    # 1e-9 relative: rates are given in decimal Hz, so 1000/333.3333 must not pass as 3.
    if q < 1 or abs(ratio - q) > 1e-9 * max(q, 1):
        raise ConfigError(
            f"{who}: rate {rate:g} Hz must divide the measurement rate {measurement_rate:g} Hz "
            f"by a whole number (got a ratio of {ratio:.6g})"
        )
    return int(q)


class Estimator(ABC):
    """Base class of residual generators. Subclasses set the class attributes and ``run``.

    Class attributes
    ----------------
    name
        Unique estimator name (``"E1"``); what ``--estimators`` takes.
    consumes
        Measurement signal names ``run`` reads (a subset of ``x_c, x_m, P_mm, i_cm``).
    residuals
        Residual names ``run`` produces, in order; unique across all registered estimators.
    Config
        Frozen dataclass of tunables, a subclass of :class:`EstimatorConfig`; ``Config()`` must
        give the default tuning; its ``PRESETS`` are the named tunings.
    units
        Optional: residual name → unit (``{"Rx9": "V"}``), shown in tables and on plot axes
        (a residual without one is shown as dimensionless, ``-``).
    descriptions
        Optional: residual name → a short description (``"x_m minus its prediction"``).
    """

    name: ClassVar[str]
    consumes: ClassVar[tuple[str, ...]]
    residuals: ClassVar[tuple[str, ...]]
    Config: ClassVar[type[EstimatorConfig]] = EstimatorConfig
    units: ClassVar[Mapping[str, str]] = {}
    descriptions: ClassVar[Mapping[str, str]] = {}

    @classmethod
    def unit_of(cls, residual: str) -> str:
        """The unit of ``residual`` (``"-"`` when the estimator gives none)."""
        return cls.units.get(residual, "-")

    def __init__(self, scenario: Scenario, config: EstimatorConfig | None = None) -> None:
        if config is not None and not isinstance(config, self.Config):
            raise ConfigError(
                f"estimator {self.name}: config must be a {self.Config.__qualname__}, "
                f"got {type(config).__qualname__}"
            )
        self.scenario = scenario
        self.config = config if config is not None else self.Config()

    @property
    def rate(self) -> float:
        """The rate the estimator runs at [Hz]: ``config.rate``, else the scenario's output rate."""
        rate = getattr(self.config, "rate", None)
        return float(rate) if rate is not None else float(self.scenario.timing.output_rate)

    @abstractmethod
    def run(self, measurements: SignalSet) -> SignalSet:
        """Residuals for a batch of measurement runs.

        Parameters
        ----------
        measurements
            Batched ``SignalSet`` holding at least :attr:`consumes`, shape
            ``(n_runs, n_signals, n_samples)``, at the measurement rate.

        Returns
        -------
        SignalSet
            Shape ``(n_runs, len(residuals), n_out)`` with names :attr:`residuals`, on the
            estimator's time base (``dt = 1/rate``, the measurements' ``t0``,
            ``n_out = ceil(n_samples / q)`` with ``q`` the decimation factor).
        """

    def run_many(self, measurements: Sequence[SignalSet]) -> list[SignalSet]:
        """Residuals for several batches of measurements, e.g. the fault cases of one simulation.

        Equal to ``[self.run(m) for m in measurements]`` (that is the default); an estimator may
        override it to share work between batches that agree on a prefix (fault cases simulated
        with common random numbers are identical up to the fault's onset). The residual bank
        calls this once per estimator for all the cases of a plant simulation.

        Parameters
        ----------
        measurements
            Batched ``SignalSet`` objects of the same shape ``(n_runs, n_signals, n_samples)``.

        Returns
        -------
        list of SignalSet
            One per input, as :meth:`run` returns it.
        """
        return [self.run(m) for m in measurements]

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        # Pickled as "rebuild from (class, scenario, config fields)" so that a worker process can
        # unpickle an estimator from a directory plugin: its module has a generated name that
        # only exists where the plugin was loaded, and _rebuild imports it from its file first.
        cls, cfg = type(self), type(self.config)
        fields = {f.name: getattr(self.config, f.name) for f in dataclasses.fields(self.config)}
        return _rebuild, (_where(cls), _where(cfg), self.scenario, fields)

    # Helpers for subclasses -----------------------------------------------------------------
    def inputs(self, measurements: SignalSet) -> SignalSet:
        """The consumed signals at the estimator rate, batched.

        Parameters
        ----------
        measurements
            ``SignalSet`` of shape ``(n_signals, n)`` or ``(n_runs, n_signals, n)``.

        Returns
        -------
        SignalSet
            Names :attr:`consumes`, shape ``(n_runs, len(consumes), ceil(n / q))``,
            ``dt = q * measurements.dt``, same ``t0``; a read-only float64 array.

        Raises
        ------
        ConfigError
            A consumed signal is missing, or the rate does not divide the measurement rate.
        """
        missing = [s for s in self.consumes if s not in measurements]
        if missing:
            raise ConfigError(
                f"estimator {self.name} consumes {list(self.consumes)} but the measurements lack "
                f"{missing} (they hold {list(measurements.names)})"
            )
        q = decimation_factor(measurements.rate, self.rate, who=f"estimator {self.name}")
        sel = measurements.select(self.consumes)
        values = sel.values if sel.batched else sel.values[None]
        # Point sampling (every q-th sample, no anti-alias filter): Table 1 noise is stated per
        # sample, so kept samples keep their σ, which the filter's R assumes.
        values = np.ascontiguousarray(values[..., ::q], dtype=np.float64)
        return SignalSet(self.consumes, values, measurements.dt * q, measurements.t0)

    def output(self, values: np.ndarray, like: SignalSet) -> SignalSet:
        """Wrap a residual array on the time base of ``like`` (what :meth:`inputs` returned).

        Parameters
        ----------
        values
            Array ``(n_runs, len(residuals), like.n_samples)``.
        like
            The estimator-rate input set whose ``dt`` and ``t0`` the residuals share.
        """
        return SignalSet(self.residuals, values, like.dt, like.t0)

    def fingerprint(self) -> dict[str, Any]:
        """Everything that determines this estimator's numbers besides the data (for cache keys).

        JSON-serialisable: the name, the class's import path, the config and the rate. The
        scenario is not included: callers key on it separately.
        """
        return {
            "estimator": self.name,
            "class": f"{type(self).__module__}.{type(self).__qualname__}",
            "config": _jsonable(dataclasses.asdict(self.config)),
            "rate": self.rate,
        }


def _jsonable(obj: Any) -> Any:
    """Tuples → lists, numpy scalars → Python numbers, recursively (for JSON cache keys)."""
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


_PLUGIN_PREFIX = "ehafdi_plugin_"  # import_plugin_file's module names: prefix, 10 hex, "_", stem
_DIR_MODULES: dict[tuple[str, float], ModuleType] = {}


def import_plugin_file(stem: str, path: Path) -> ModuleType:
    """Import a plugin file (or a package's ``__init__.py``) from a plugin directory, once.

    The module is named ``ehafdi_plugin_<10 hex of the path>_<stem>`` and put in
    :data:`sys.modules` before it runs (dataclasses and pickle look classes up by module name);
    a file imported before and not modified since is not run again.
    """
    resolved = path.resolve()
    key = (str(resolved), resolved.stat().st_mtime)
    if key in _DIR_MODULES:
        return _DIR_MODULES[key]
    digest = hashlib.sha1(str(resolved).encode()).hexdigest()[:10]
    modname = f"{_PLUGIN_PREFIX}{digest}_{stem}"
    search = [str(resolved.parent)] if resolved.name == "__init__.py" else None
    spec = importlib.util.spec_from_file_location(
        modname, resolved, submodule_search_locations=search
    )
    if spec is None or spec.loader is None:  # pragma: no cover - only for odd file systems
        raise ImportError(f"cannot import {resolved}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[modname] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[modname]
        raise
    _DIR_MODULES[key] = module
    return module


def _where(cls: type) -> tuple[str, str, str | None]:
    """(module, qualname, file of the top-level module when it is a directory plugin)."""
    top = cls.__module__.split(".")[0]
    path = None
    if top.startswith(_PLUGIN_PREFIX):
        path = getattr(sys.modules.get(top), "__file__", None)
    return cls.__module__, cls.__qualname__, path


def _resolve(where: tuple[str, str, str | None]) -> Any:
    module, qualname, path = where
    top = module.split(".")[0]
    if top not in sys.modules and path is not None:
        import_plugin_file(top[len(_PLUGIN_PREFIX) + 11 :], Path(path))
    obj: Any = importlib.import_module(module)
    for part in qualname.split("."):
        obj = getattr(obj, part)
    return obj


def _rebuild(
    cls_where: tuple[str, str, str | None],
    cfg_where: tuple[str, str, str | None],
    scenario: Scenario,
    fields: dict[str, Any],
) -> Estimator:
    """Unpickle an :class:`Estimator` (see ``Estimator.__reduce__``)."""
    cls = _resolve(cls_where)
    return cls(scenario, _resolve(cfg_where)(**fields))
