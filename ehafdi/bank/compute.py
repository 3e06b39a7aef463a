"""The bank's worker side: the plant simulations of a chunk of runs and the residuals on them.

:func:`compute_chunks` is what an executor runs for one bank task; :func:`plant_group` decides
which fault cases of a chunk share one task (every case: the plant is simulated once up to the
faults' onset and branches there, :func:`~ehafdi.plant.simulate_branches`, and NF's
measurements serve every sensor bias, :func:`~ehafdi.plant.sensors.sensor_biased`);
:func:`warm_up` compiles a part in one worker before the chunks start.
"""

from __future__ import annotations

import inspect
import threading
from dataclasses import replace

import numpy as np

from ehafdi.errors import EhafdiError, PluginError
from ehafdi.estimators.base import Estimator
from ehafdi.estimators.checks import validate_output
from ehafdi.plant.sensors import plant_case, sensor_biased
from ehafdi.scenario import NF, FaultCase, Scenario
from ehafdi.signals import SignalSet

__all__ = ["compute_chunks", "compute_stored", "plant_group", "warm_up"]


def plant_group(case: FaultCase) -> str:
    """The label of the bank task ``case`` is computed in; cases with the same label share one
    task (and one :func:`compute_chunks` call) per chunk.

    One label for every case: all of them share NF's plant up to the onset
    (:func:`~ehafdi.plant.simulate_branches` simulates that prefix once) and the estimators'
    filters up to there (:meth:`~ehafdi.estimators.base.Estimator.run_many`), so a chunk's cases
    cost least together. (Fewer, larger tasks: a request of a single chunk runs on one worker.)
    """
    del case  # every case branches from NF's prefix
    return NF.label


_WORKER_LOCK = (
    threading.Lock()
)  # one chunk at a time per process (numba's workqueue is not reentrant)


def compute_chunks(
    scenario: Scenario,
    runs: tuple[int, ...],
    parts: tuple[tuple[FaultCase, tuple[Estimator, ...]], ...],
) -> list[list[tuple[tuple[str, ...], np.ndarray, float, float]]]:
    """Simulate ``runs`` for every case of ``parts`` and compute their residuals.

    The plant runs once per distinct :func:`plant_case` (NF for the sensor biases, each F4/F5
    case on its own), all of them from one simulation of the pre-onset prefix
    (:func:`~ehafdi.plant.simulate_branches`, bit for bit each case's own :func:`simulate`); a
    sensor-bias case gets NF's measurements with its bias added (:func:`sensor_biased`). A pure
    function of its arguments (the plant's random streams are keyed by scenario seed and run
    index), so any executor, any worker, any order and any grouping of cases give the same bits.

    Returns
    -------
    list (one per part) of lists (one per estimator) of (names, values, dt, t0)
    """
    from ehafdi.plant import simulate_branches

    plants = list(dict.fromkeys(plant_case(case) for case, _ in parts))
    with _WORKER_LOCK:
        sims = dict(zip(plants, simulate_branches(scenario, plants, runs=list(runs)), strict=True))
        meas = [
            sims[case].measurements if plant_case(case) == case  # else a sensor bias on NF's
            else sensor_biased(scenario, case, sims[NF].measurements)
            for case, _ in parts
        ]  # fmt: skip
        del sims  # the states and the F4/F5 measurements live on in meas only
        # each estimator once over all the cases that need it (Estimator.run_many: the cases
        # agree up to the fault's onset, and an estimator may filter that prefix only once)
        res: dict[tuple[int, int], SignalSet] = {}
        for est in {id(e): e for _, ests in parts for e in ests}.values():
            need = [i for i, (_, ests) in enumerate(parts) if any(e is est for e in ests)]
            for i, r in zip(need, _run_many(est, [meas[i] for i in need]), strict=True):
                res[i, id(est)] = validate_output(est, meas[i], r, origin=_origin(est))
        return [
            [
                (tuple(r.names), np.ascontiguousarray(r.values, dtype=np.float64), r.dt, r.t0)
                for r in (res[i, id(e)] for e in ests)
            ]
            for i, (_, ests) in enumerate(parts)
        ]


def compute_stored(
    scenario: Scenario,
    runs: tuple[int, ...],
    parts: tuple[tuple[FaultCase, tuple[Estimator, ...]], ...],
    storage: str,
) -> list[list[tuple[tuple[str, ...], np.ndarray, float, float]]]:
    """:func:`compute_chunks`, each result validated (:func:`~ehafdi.bank.validate.check_residuals`)
    and cast to the bank's ``storage`` dtype where it was computed.

    What a worker sends back is then what the bank stores and memoises: at float32, half the
    bytes of the float64 results through the pipe, and the checks and the cast run on the
    workers, not in the one main process that writes every chunk (the same values, and a
    plugin's bad output is the same one-line error, raised by the future).
    """
    from ehafdi.bank.validate import check_residuals

    out = compute_chunks(scenario, runs, parts)
    for (_, ests), res in zip(parts, out, strict=True):
        for j, (est, (names, values, dt, t0)) in enumerate(zip(ests, res, strict=True)):
            check_residuals(est, names, values, dt, t0, runs, scenario)
            res[j] = (names, np.ascontiguousarray(values, dtype=storage), dt, t0)
    return out


def _origin(est: Estimator) -> str:
    """Where an estimator's class comes from, for a message: its source file or its module."""
    src = inspect.getsourcefile(type(est))
    return src or f"module {type(est).__module__}"


def _run_many(est: Estimator, measurements: list[SignalSet]) -> list[SignalSet]:
    """``est.run_many``; anything but an ehafdi error becomes a PluginError naming the plugin."""
    try:
        out = est.run_many(measurements)
    except EhafdiError:
        raise
    except Exception as exc:
        raise PluginError(
            f"estimator {est.name} (plugin {_origin(est)}): run() raised "
            f"{type(exc).__name__}: {exc}"
        ) from None
    if not isinstance(out, list | tuple) or len(out) != len(measurements):
        raise PluginError(
            f"estimator {est.name} (plugin {_origin(est)}): run_many() must return one "
            f"SignalSet per measurement set ({len(measurements)})"
        )
    return list(out)


def warm_up(scenario: Scenario, estimators: tuple[Estimator, ...], part: str, n_runs: int) -> None:
    """Compile ``part`` ("plant" or "estimators") in this worker, or load it from numba's cache.

    A few samples of ``n_runs`` runs (a chunk's: the batch size picks the kernel, e.g. the dual
    EKF's SIMD lanes from 3 runs on) on short copies of the real inputs, so the kernels compiled
    are the ones the real chunks use. :meth:`ResidualBank._run` sends the workers one call for
    the plant and one per estimator before the chunks: on a cold numba cache each is compiled
    once, in one worker (the plant about 14 s of CPU, an estimator 25-40 s), the workers
    sharing the calls, and every worker loads the others' kernels from the cache, instead of
    every worker compiling all of them at the same time. Best effort: a failure here is left
    for the real chunk to report.
    """
    from ehafdi.plant import MEASUREMENTS, simulate

    with _WORKER_LOCK:
        try:
            if part == "plant":
                short = replace(scenario.timing, t_end=0.02, steady_start=0.01)
                simulate(replace(scenario, timing=short), NF, runs=n_runs)
            else:
                dt = 1.0 / scenario.timing.output_rate
                shape = (n_runs, len(MEASUREMENTS), 20)
                meas = SignalSet(MEASUREMENTS, np.zeros(shape), dt, 0.0)
                for est in estimators:
                    est.run_many([meas, meas])
        except Exception:  # the real computation reports it
            pass
