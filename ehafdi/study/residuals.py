"""``ehafdi residuals``: simulate one fault case and the no-fault case with the same seed, run the
estimators on both, and summarise each residual over the steady window.

Common random numbers: run r has the same reference and noise under the fault and under NF, so
the paired per-run difference of the window means isolates the fault's effect with low variance.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ehafdi.errors import ConfigError, PluginError
from ehafdi.estimators.base import Estimator, EstimatorConfig
from ehafdi.estimators.checks import validate_output
from ehafdi.estimators.registry import Registry
from ehafdi.progress import Progress
from ehafdi.scenario import NF, FaultCase, Scenario
from ehafdi.signals import SignalSet

if TYPE_CHECKING:
    from ehafdi.session import Session

__all__ = [
    "ResidualStat",
    "ResidualStudy",
    "check_out_path",
    "check_registered",
    "estimator_configs",
    "residual_stats",
    "residuals_study",
    "resolve_estimators",
    "run_estimators",
    "save_study",
]


@dataclass(frozen=True)
class ResidualStat:
    """One residual over the steady window, fault case vs the same runs without fault.

    Attributes
    ----------
    name, estimator
        The residual and the estimator producing it.
    fault_mean, fault_std
        Mean and standard deviation over all runs' window samples, fault case.
    nominal_mean, nominal_std
        The same without fault (same seed, same runs).
    shift
        Mean over runs of (fault window mean − NF window mean), the paired fault effect.
    shift_se
        Standard error of ``shift`` over runs (NaN with one run).
    effect
        ``shift / nominal_std``: the shift in units of the no-fault σ.
    identical
        True when the fault and no-fault residuals are bit-identical over the whole run.
    """

    name: str
    estimator: str
    fault_mean: float
    fault_std: float
    nominal_mean: float
    nominal_std: float
    shift: float
    shift_se: float
    effect: float
    identical: bool

    def as_dict(self) -> dict[str, Any]:
        return {k: _json_float(v) for k, v in dataclasses.asdict(self).items()}


@dataclass(frozen=True, eq=False)
class ResidualStudy:
    """Residuals of one fault case and of NF on the same runs, with their statistics.

    Attributes
    ----------
    scenario, case
        What was simulated (``scenario.monte_carlo.seed`` is the seed used).
    runs
        Run indices, in the order of the runs axis.
    estimators
        Estimator names, in the order their residuals appear.
    origins
        Estimator name → plugin origin.
    fault, nominal
        Residual sets ``(n_runs, n_residuals, n)`` under the fault and without it.
    window
        The steady window ``[start, end)`` [s] and ``samples``, its slice on the residual base.
    stats
        One :class:`ResidualStat` per residual, in order.
    """

    scenario: Scenario
    case: FaultCase
    runs: tuple[int, ...]
    estimators: tuple[str, ...]
    origins: dict[str, str]
    fault: SignalSet
    nominal: SignalSet
    window: tuple[float, float]
    samples: slice
    stats: tuple[ResidualStat, ...]

    @property
    def seed(self) -> int:
        return self.scenario.monte_carlo.seed

    def stat(self, residual: str) -> ResidualStat:
        """The statistics of one residual."""
        for s in self.stats:
            if s.name == residual:
                return s
        raise KeyError(f"no residual {residual!r}; residuals are {[s.name for s in self.stats]}")

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready summary (what ``ehafdi residuals --json`` prints)."""
        return {
            "fault": self.case.label,
            "seed": self.seed,
            "runs": list(self.runs),
            "estimators": {n: {"origin": self.origins[n]} for n in self.estimators},
            "window": {"start": self.window[0], "end": self.window[1]},
            "rate": self.fault.rate,
            "samples": self.fault.n_samples,
            "residuals": {s.name: s.as_dict() for s in self.stats},
        }


def _shown(value: str) -> str:
    """``value`` as typed, or quoted when it holds a character that would break a one-line error."""
    return value if value.isprintable() else repr(value)


def _json_float(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def residual_stats(
    fault: SignalSet,
    nominal: SignalSet,
    window: slice,
    owners: Mapping[str, str],
) -> tuple[ResidualStat, ...]:
    """Per-residual statistics of ``fault`` vs ``nominal`` over the sample slice ``window``.

    Parameters
    ----------
    fault, nominal
        Batched residual sets with the same names and shape ``(n_runs, n_residuals, n)``.
    window
        Sample slice of the steady window.
    owners
        Residual name → estimator name.
    """
    if fault.names != nominal.names or fault.values.shape != nominal.values.shape:
        raise ConfigError("residual_stats: fault and nominal sets differ in names or shape")
    stats = []
    for name in fault.names:
        f = np.asarray(fault[name], dtype=np.float64)
        n = np.asarray(nominal[name], dtype=np.float64)
        fw, nw = f[..., window], n[..., window]
        # Pooled over runs and samples: the σ a threshold on single samples faces.
        f_mean, f_std = float(np.mean(fw)), float(np.std(fw))
        n_mean, n_std = float(np.mean(nw)), float(np.std(nw))
        # Paired over runs (common random numbers): run-level differences are independent.
        d = np.mean(fw, axis=-1) - np.mean(nw, axis=-1)
        shift = float(np.mean(d))
        se = float(np.std(d, ddof=1) / math.sqrt(d.size)) if d.size > 1 else math.nan
        effect = shift / n_std if n_std > 0 else (0.0 if shift == 0 else math.inf)
        stats.append(
            ResidualStat(
                name=name,
                estimator=owners.get(name, "?"),
                fault_mean=f_mean,
                fault_std=f_std,
                nominal_mean=n_mean,
                nominal_std=n_std,
                shift=shift,
                shift_se=se,
                effect=effect,
                identical=bool(np.array_equal(f, n, equal_nan=True)),
            )
        )
    return tuple(stats)


def run_estimators(
    estimators: Sequence[Estimator],
    measurements: SignalSet,
    *,
    origins: Mapping[str, str] | None = None,
    progress: Progress | None = None,
    label: str = "",
    offset: int = 0,
    total: int | None = None,
) -> SignalSet:
    """Run each estimator on ``measurements``, check each output, merge the residual sets.

    Raises
    ------
    PluginError
        An estimator raised or returned something that breaks the contract (naming its plugin).
    """
    sets = []
    total = total if total is not None else len(estimators)
    for i, est in enumerate(estimators):
        origin = (origins or {}).get(est.name)
        if progress is not None:
            progress(f"{est.name} {label}".strip(), offset + i, total)
        try:
            out = est.run(measurements)
        except (PluginError, ConfigError):
            raise
        except Exception as exc:
            where = origin or f"module {type(est).__module__}"
            raise PluginError(
                f"estimator {est.name} (plugin {where}): run() raised {type(exc).__name__}: {exc}"
            ) from exc
        sets.append(validate_output(est, measurements, out, origin=origin))
    if len(sets) > 1 and len({(s.dt, s.t0, s.n_samples) for s in sets}) > 1:
        rates = ", ".join(f"{e.name} {e.rate:g} Hz" for e in estimators)
        raise ConfigError(f"the estimators run at different rates ({rates}); pick one rate")
    return SignalSet.merge(sets)


def _resolve(
    registry: Registry, names: Sequence[str] | None
) -> tuple[list[type[Estimator]], dict[str, str]]:
    if names is None or len(names) == 0:
        names = registry.names()
        if not names:
            raise PluginError(
                "no estimators are registered"
                + ("; " + "; ".join(str(e) for e in registry.errors) if registry.errors else "")
            )
    seen: list[str] = []
    for n in names:
        if n not in seen:
            seen.append(n)
    classes = [registry.get(n) for n in seen]
    return classes, {n: registry.origin(n) for n in seen}


def _convert(text: str, default: Any, key: str) -> Any:
    """``text`` as the type of the field's default value (what ``--set`` accepts)."""
    t = text.strip()
    try:
        if isinstance(default, bool):
            if t.lower() in ("true", "yes", "1", "on"):
                return True
            if t.lower() in ("false", "no", "0", "off"):
                return False
            raise ValueError("expected true or false")
        if isinstance(default, int):
            return int(t)
        if isinstance(default, str):
            return t
        if isinstance(default, tuple):
            return tuple(float(v) for v in t.split(",") if v.strip())
        if default is None and t.lower() == "none":
            return None
        return float(t)
    except ValueError as exc:
        kind = "None or a number" if default is None else type(default).__name__
        raise ConfigError(f"sets {key}={text}: expected {kind} ({exc})", param="sets") from None


def estimator_configs(
    registry: Registry,
    names: Sequence[str],
    *,
    presets: Sequence[str] = (),
    sets: Sequence[str] = (),
) -> dict[str, EstimatorConfig]:
    """Configs of the estimators ``names`` from preset names and ``NAME.FIELD=VALUE`` overrides.

    Parameters
    ----------
    registry
        Where the estimator classes are looked up.
    names
        The estimators that will run.
    presets
        ``"PRESET"`` (every estimator in ``names`` whose ``Config.PRESETS`` has it; at least one
        must) or ``"NAME=PRESET"``.
    sets
        ``"NAME.FIELD=VALUE"``, applied after the presets; the value is read as the type of the
        field's default (bool, int, float, str, comma-separated floats for a tuple).

    Raises
    ------
    ConfigError
        Unknown estimator, preset or field, or a value the config rejects (naming the option).
    """
    classes = {n: registry.get(n) for n in names}
    chosen: dict[str, str] = {}
    for item in presets:
        if "=" in item:
            est, _, preset = (v.strip() for v in item.partition("="))
            if est not in classes:
                raise ConfigError(
                    f"presets {_shown(item)}: estimator {est!r} is not run; running {list(classes)}",
                    param="presets",
                )
            try:
                classes[est].Config.preset(preset)
            except ConfigError as exc:
                raise ConfigError(f"presets {_shown(item)}: {exc}", param="presets") from None
            chosen[est] = preset
        else:
            preset = item.strip()
            having = [n for n, c in classes.items() if preset in getattr(c.Config, "PRESETS", {})]
            if not having:
                raise ConfigError(
                    f"presets {_shown(item)}: no estimator among {list(classes)} has a preset {preset!r}",
                    param="presets",
                )
            chosen.update(dict.fromkeys(having, preset))
    overrides: dict[str, dict[str, Any]] = {}
    for item in sets:
        key, eq, value = item.partition("=")
        est, dot, field = key.strip().partition(".")
        if not (eq and dot and est and field):
            raise ConfigError(
                f"sets {_shown(item)}: expected NAME.FIELD=VALUE such as E1.tau_K=10", param="sets"
            )
        if est not in classes:
            raise ConfigError(
                f"sets {_shown(item)}: estimator {est!r} is not run; running {list(classes)}",
                param="sets",
            )
        fields = {f.name: f for f in dataclasses.fields(classes[est].Config)}
        if field not in fields:
            raise ConfigError(
                f"sets {_shown(item)}: {est} has no setting {field!r}; settings: {', '.join(fields)}",
                param="sets",
            )
        default = getattr(classes[est].Config(), field)
        overrides.setdefault(est, {})[field] = _convert(value, default, key.strip())
    configs: dict[str, EstimatorConfig] = {}
    for n in set(chosen) | set(overrides):
        cls = classes[n]
        base = cls.Config.preset(chosen[n]) if n in chosen else cls.Config()
        try:
            configs[n] = dataclasses.replace(base, **overrides.get(n, {}))
        except ConfigError as exc:
            raise ConfigError(f"sets for {n}: {exc}", param="sets") from None
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"sets for {n}: {exc}", param="sets") from None
    return configs


def resolve_estimators(
    registry: Registry,
    scenario: Scenario,
    names: Sequence[str] | None = None,
    configs: Mapping[str, EstimatorConfig] | None = None,
) -> list[Estimator]:
    """Instances of the estimators ``names`` (default: every registered one) on ``scenario``.

    Raises
    ------
    PluginError
        An unknown name (listing the known ones), or no estimator registered.
    ConfigError
        ``configs`` names an estimator that is not run.
    """
    classes, origins = _resolve(registry, names)
    configs = dict(configs or {})
    unknown = sorted(set(configs) - set(origins))
    if unknown:
        raise ConfigError(f"configs given for estimators not run: {unknown}", param="configs")
    return [cls(scenario, configs.get(cls.name)) for cls in classes]


def residuals_study(
    session: Session,
    fault: FaultCase | str,
    runs: int | Sequence[int] = 1,
    *,
    estimators: Sequence[str] | None = None,
    configs: Mapping[str, EstimatorConfig] | None = None,
) -> ResidualStudy:
    """The residuals of ``fault`` and of NF on the same runs, through the session's bank.

    Parameters
    ----------
    session
        Scenario (its steady window ``[timing.steady_start, timing.t_end)`` is used), registry,
        bank, executor, progress.
    fault
        The fault case or its text (``NF`` compares no fault with itself).
    runs
        A count or run indices.
    estimators
        Estimator names (default: every registered one), in the order wanted.
    configs
        Estimator name → config (default: each estimator's ``Config()``).

    Returns
    -------
    ResidualStudy
        Residual sets of both cases, ``(n_runs, n_residuals, n)`` at the estimator rate, and
        per-residual window statistics. A repeated study is read from the bank's cache.
    """
    from ehafdi.bank import Request

    if isinstance(runs, bool) or (isinstance(runs, int) and runs < 1):
        raise ConfigError(f"runs {runs!r}: expected a positive number of runs", param="runs")
    scenario = session.scenario
    case = session.fault(fault)
    ests = session.estimators(estimators, configs)
    origins = {e.name: session.registry.origin(e.name) for e in ests}
    cases = [case] if case.is_nominal else [case, NF]
    sets = session.compute([Request(scenario, c, runs, ests) for c in cases])
    session.progress("done", 1, 1)
    fault_set, nominal_set = sets[0], sets[-1]
    t = scenario.timing
    window = fault_set.window(t.steady_start, t.t_end)
    owners = {r: e.name for e in ests for r in e.residuals}
    stats = residual_stats(fault_set, nominal_set, window, owners)
    return ResidualStudy(
        scenario=scenario,
        case=case,
        runs=tuple(int(r) for r in (range(runs) if isinstance(runs, int) else runs)),
        estimators=tuple(e.name for e in ests),
        origins=origins,
        fault=fault_set,
        nominal=nominal_set,
        window=(float(t.steady_start), float(t.t_end)),
        samples=window,
        stats=stats,
    )


def check_out_path(path: str | Path, what: str = "path") -> Path:
    """The output file name as a Path; ConfigError (naming ``what``) unless it ends in ``.npz``."""
    p = Path(path)
    if p.suffix != ".npz":
        raise ConfigError(f"{what} {str(path)!r}: expected a file name ending in .npz", param=what)
    return p


def save_study(study: ResidualStudy, path: str | Path, what: str = "path") -> Path:
    """Write the residuals of both cases and their description to a ``.npz`` file.

    Arrays: ``fault`` and ``nominal`` ``(n_runs, n_residuals, n)``, ``time`` ``(n,)``,
    ``names``, ``estimators``, ``runs``; scalars ``case``, ``seed``, ``dt``, ``t0``,
    ``window_start``, ``window_end``.

    Raises
    ------
    ConfigError
        The file cannot be written (names the path).
    """
    p = check_out_path(path, what)
    try:
        np.savez_compressed(
            p,
            fault=study.fault.values,
            nominal=study.nominal.values,
            time=study.fault.time,
            names=np.array(study.fault.names),
            estimators=np.array([study.stat(n).estimator for n in study.fault.names]),
            runs=np.array(study.runs),
            case=np.array(study.case.label),
            seed=np.array(study.seed),
            dt=np.array(study.fault.dt),
            t0=np.array(study.fault.t0),
            window_start=np.array(study.window[0]),
            window_end=np.array(study.window[1]),
        )
    except OSError as exc:
        raise ConfigError(
            f"{what} {str(path)!r}: cannot write: {exc.strerror or exc}", param=what
        ) from None
    return p


def check_registered(
    registry: Registry,
    scenario: Scenario | None = None,
    *,
    runs: int = 2,
    t_end: float = 2.0,
) -> dict[str, str]:
    """Run :func:`~ehafdi.estimators.checks.check_estimator` on every registered estimator.

    The measurements are ``runs`` no-fault runs of ``t_end`` seconds of ``scenario`` (default:
    the paper's). Returns estimator name → ``"ok"`` or the one-line failure message.
    """
    from ehafdi.estimators.checks import check_estimator
    from ehafdi.plant import simulate

    sc = scenario if scenario is not None else Scenario()
    t = sc.timing
    short = dataclasses.replace(
        sc, timing=dataclasses.replace(t, t_end=t_end, steady_start=min(t.steady_start, t_end / 2))
    )
    meas = simulate(short, NF, runs).measurements
    result = {}
    for info in registry.entries():
        try:
            check_estimator(info.cls, short, meas, origin=f"{info.plugin!r}, {info.origin}")
        except PluginError as exc:
            result[info.name] = str(exc)
        else:
            result[info.name] = "ok"
    return result
