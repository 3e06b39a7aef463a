"""Public plant API: :func:`simulate` N Monte Carlo runs of the EHA at once.

>>> from ehafdi.plant import simulate
>>> from ehafdi.scenario import Scenario, FaultCase
>>> sim = simulate(Scenario(), FaultCase("F4", 100.0), runs=4)  # doctest: +SKIP
>>> sim.measurements["P_mm"].shape                               # doctest: +SKIP
(4, 12000)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ehafdi.errors import ConfigError
from ehafdi.plant.faults import fault_code
from ehafdi.plant.reference import STREAM_REFERENCE, reference_draws
from ehafdi.scenario.equilibrium import Equilibrium, equilibrium
from ehafdi.scenario.spec import FAULTS, NF, FaultCase, Scenario
from ehafdi.scenario.validate import validate_fault, validate_scenario
from ehafdi.signals import SignalSet

__all__ = [
    "MEASUREMENTS",
    "STATES",
    "Equilibrium",
    "Simulation",
    "branch_sample",
    "equilibrium",
    "noise_streams",
    "simulate",
    "simulate_branches",
    "timing_grid",
]

MEASUREMENTS = ("x_c", "x_m", "P_mm", "i_cm")
STATES = ("x", "v", "P_m", "d_a", "d_b", "x_n", "i_c")

# Random streams of run r: SeedSequence([seed, r, stream]) -- never keyed by the fault case.
STREAM_SENSORS, STREAM_PROCESS = 1, 2  # and STREAM_REFERENCE = 0 (reference.py)
STREAMS = (STREAM_REFERENCE, STREAM_SENSORS, STREAM_PROCESS)


def timing_grid(scenario: Scenario) -> tuple[int, int, int]:
    """(n_out, decim, steps_per_hold): output samples, plant steps per output period and per hold."""
    t = scenario.timing
    n_out = round(t.t_end * t.output_rate)
    decim = round(1.0 / (t.output_rate * t.dt))
    steps_per_hold = round(scenario.reference.hold / t.dt)
    return n_out, decim, steps_per_hold


def _pack_params(scenario: Scenario) -> np.ndarray:
    p = scenario.plant
    h = scenario.timing.dt
    tau = 1.0 / (2.0 * math.pi * scenario.reference.cutoff_hz)  # 1st-order LPF time constant
    vec = np.array(
        [
            p.K_SD,
            p.beta,
            p.P_s,
            p.l_T,
            p.a,
            p.m,
            p.b_eq,
            p.V_o,
            p.C_2g,
            p.Co,
            p.omega_v,
            p.rks,
            p.K_v,
            p.K_p,
            p.K_i,
            p.K_pfb,
            p.i_max,
            p.Q_max,
            p.dead_zone,
            h,
            math.exp(-0.5 * h / tau),
            math.exp(-h / tau),
        ],
        dtype=np.float64,
    )
    return vec


def _run_indices(runs: int | Sequence[int] | range) -> tuple[int, ...]:
    if isinstance(runs, bool):
        raise ConfigError(f"runs = {runs!r}: expected a count or a sequence of run indices")
    if isinstance(runs, int | np.integer):
        if runs < 1:
            raise ConfigError(f"runs = {runs!r}: expected a positive number of runs")
        return tuple(range(int(runs)))
    try:
        idx = tuple(int(r) for r in runs)
    except TypeError:
        raise ConfigError(
            f"runs = {runs!r}: expected a count or a sequence of run indices"
        ) from None
    if not idx or min(idx) < 0:
        raise ConfigError(f"runs = {runs!r}: expected non-negative run indices, at least one")
    return idx


def noise_streams(
    scenario: Scenario, run: int, n_out: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """The random inputs of run ``run``: reference draws, sensor noise, process-noise normals.

    Returns
    -------
    ref_u : (n_hold,) held reference values [cm]
    sensor : (3, n_out) sensor noise of x_m, P_mm, i_cm, scaled to its per-sample σ
    process : (6, n_out) standard normals, one per output period, or ``None`` when it is off
    """
    _, decim, steps_per_hold = timing_grid(scenario)
    n_hold = -(-(n_out * decim) // steps_per_hold)
    ref_u = np.empty(n_hold)
    sens_z = np.empty((n_out, 3))
    has_proc = any(q > 0.0 for q in scenario.process_noise.q)
    proc = np.empty((n_out, 6)) if has_proc else None
    _draw_streams(scenario, run, ref_u, sens_z, proc)
    return ref_u, sens_z.T * _sensor_sigma(scenario)[:, None], None if proc is None else proc.T


def _sensor_sigma(scenario: Scenario) -> np.ndarray:
    """(3,) per-sample σ of the x_m, P_mm, i_cm noise."""
    s = scenario.sensors
    sig = np.array([s.sigma_x_m, s.sigma_P_mm, s.sigma_i_cm])
    if s.noise_at == "plant":
        # noise at every plant step averaged over the output period: the mean of `decim` iid
        # N(0, σ²) is exactly N(0, σ²/decim), so it is drawn in that form (same distribution).
        sig = sig / math.sqrt(timing_grid(scenario)[1])
    return sig


def _draw_streams(
    scenario: Scenario,
    run: int,
    ref_u: np.ndarray,
    sens_z: np.ndarray,
    proc: np.ndarray | None,
) -> None:
    """Fill run ``run``'s draws in place: ``ref_u`` (n_hold,) held reference values, ``sens_z``
    (n_out, 3) and ``proc`` (n_out, 6) standard normals, sample-major as drawn (a longer run
    extends, not reshuffles, the same sequence)."""
    seed = scenario.monte_carlo.seed
    ref_u[:] = reference_draws(scenario, run, ref_u.shape[0])
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, run, STREAM_SENSORS])))
    rng.standard_normal(out=sens_z)  # the same numbers as standard_normal((n_out, 3))
    if proc is not None:
        rng = np.random.Generator(
            np.random.PCG64(np.random.SeedSequence([seed, run, STREAM_PROCESS]))
        )
        rng.standard_normal(out=proc)


@dataclass(frozen=True, eq=False)
class Simulation:
    """The result of :func:`simulate`.

    Attributes
    ----------
    measurements
        Batched :class:`SignalSet` ``("x_c", "x_m", "P_mm", "i_cm")``, values (runs, 4, n).
    states
        Batched :class:`SignalSet` ``("x", "v", "P_m", "d_a", "d_b", "x_n", "i_c")``, (runs, 7, n).
    counts
        (runs, 3) int: plant steps with i_c saturated, Q_d saturated, spool in the dead zone.
    runs
        The run indices, in the order of the runs axis.
    scenario, fault
        What was simulated.
    """

    measurements: SignalSet
    states: SignalSet
    counts: np.ndarray
    runs: tuple[int, ...]
    scenario: Scenario
    fault: FaultCase

    @property
    def time_current_saturated(self) -> np.ndarray:
        """Time with |i_c| at its limit, per run, shape (runs,) [s]."""
        return self.counts[:, 0] * self.scenario.timing.dt

    @property
    def time_flow_saturated(self) -> np.ndarray:
        """Time with |Q_d| at its limit, per run, shape (runs,) [s]."""
        return self.counts[:, 1] * self.scenario.timing.dt

    @property
    def time_in_dead_zone(self) -> np.ndarray:
        """Time with the spool inside the overlap dead zone, per run, shape (runs,) [s]."""
        return self.counts[:, 2] * self.scenario.timing.dt


def simulate(
    scenario: Scenario,
    fault: FaultCase = NF,
    runs: int | Sequence[int] | range = 1,
    *,
    threads: int | None = None,
    block: int = 16,
) -> Simulation:
    """Simulate Monte Carlo runs of the EHA under one fault case.

    Parameters
    ----------
    scenario
        The study (plant, sensors, noise, reference, timing, fault timing, seed).
    fault
        The fault case; ``NF`` for none. Validated by :func:`ehafdi.scenario.validate_fault`.
    runs
        A count ``n`` (run indices 0..n-1) or a sequence of run indices.
    threads
        numba threads for this call (default: numba's current setting). Never changes the numbers.
    block
        Runs per block (a performance knob; never changes the numbers). Each block's runs go in
        vector items of up to 16 runs (8-lane SIMD groups, spare lanes repeating a run), a lone
        run through the scalar path; see :func:`work_items`.

    Returns
    -------
    Simulation
        Measurements (runs, 4, n) and true states (runs, 7, n) at the output rate, sample k at
        t = k / output_rate, plus saturation / dead-zone step counts.

    Run r's reference, sensor noise and process noise come from
    ``SeedSequence([seed, r, stream])`` and do not depend on the fault, the batch or the threads.
    """
    idx, (n_out, decim, steps_per_hold) = _checked(scenario, [fault], runs, block)
    R = len(idx)
    need = (
        R
        * n_out
        * 8
        * (len(MEASUREMENTS) + len(STATES) + 3 + (6 if any(scenario.process_noise.q) else 0))
    )
    try:
        return _simulate(scenario, fault, idx, threads, block, n_out, decim, steps_per_hold)
    except MemoryError:
        raise ConfigError(
            f"runs = {R}: {R} runs of {n_out} samples need about {need / 2**30:.1f} GiB; "
            "expected fewer runs per call (simulate them in chunks)"
        ) from None


def _checked(
    scenario: object, faults: Sequence[object], runs: object, block: object
) -> tuple[tuple[int, ...], tuple[int, int, int]]:
    """The checks :func:`simulate` and :func:`simulate_branches` share: the scenario, each
    fault case, the runs and the block size; returns the run indices and the timing grid."""
    if not isinstance(scenario, Scenario):
        raise ConfigError(f"scenario: expected a Scenario, got {type(scenario).__name__}")
    validate_scenario(scenario)
    for fault in faults:
        if not isinstance(fault, FaultCase):
            raise ConfigError(f"fault: expected a FaultCase, got {fault!r}")
        validate_fault(fault, scenario)
    idx = _run_indices(runs)
    if isinstance(block, bool) or not isinstance(block, int) or not 1 <= block <= 256:
        raise ConfigError(f"block = {block!r}: expected an integer in 1..256")
    return idx, timing_grid(scenario)


def _simulate(
    scenario: Scenario,
    fault: FaultCase,
    idx: tuple[int, ...],
    threads: int | None,
    block: int,
    n_out: int,
    decim: int,
    steps_per_hold: int,
) -> Simulation:
    run = _Runs(scenario, idx, threads, block, n_out, decim, steps_per_hold)
    return run.simulation(fault, *run.step(fault, 0, n_out, run.start())[:3])


class _Runs:
    """The inputs of a batch of runs (draws, packed parameters, work items), drawn once, and
    kernel calls over output samples k0 .. k1 - 1 of one fault case on them."""

    def __init__(
        self,
        scenario: Scenario,
        idx: tuple[int, ...],
        threads: int | None,
        block: int,
        n_out: int,
        decim: int,
        steps_per_hold: int,
    ) -> None:
        R = len(idx)
        self.scenario, self.idx, self.threads = scenario, idx, threads
        self.n_out, self.decim, self.steps_per_hold = n_out, decim, steps_per_hold
        eq = equilibrium(scenario)
        self.y0 = np.append(eq.vector(), scenario.reference.x0)  # filter state starts at x0 too
        n_hold = -(-(n_out * decim) // steps_per_hold)
        self.T_out = 1.0 / scenario.timing.output_rate
        q = np.asarray(scenario.process_noise.q, dtype=np.float64)
        has_proc = bool(np.any(q > 0.0))
        # the kernel reads the draws in the layout they are drawn in (no transposes, no stacking)
        self.ref_u = np.empty((R, n_hold))
        self.sens_z = np.empty((R, n_out, 3))
        self.proc = np.empty((R, n_out, 6)) if has_proc else np.zeros((R, 1, 6))
        for j, r in enumerate(idx):
            _draw_streams(
                scenario, r, self.ref_u[j], self.sens_z[j], self.proc[j] if has_proc else None
            )
        # white noise of spectral density q held over T_out has variance q / T_out
        self.proc_amp = np.sqrt(q / self.T_out) if has_proc else np.zeros(6)
        self.params = _pack_params(scenario)
        self.sigma = _sensor_sigma(scenario)
        self.items = work_items(R, block, _threads(threads))

    def start(self) -> np.ndarray:
        """(R, 10) every run's state at output sample 0: y0 and zero step counters."""
        init = np.zeros((len(self.idx), 10))
        init[:, :7] = self.y0
        return init

    def step(
        self,
        fault: FaultCase,
        k0: int,
        k1: int,
        init: np.ndarray,
        out: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Output samples k0 .. k1 - 1 of ``fault`` from the states ``init`` (R, 10), written
        into ``out`` (meas, states, counts; new arrays if ``None``). Returns those three and the
        (R, 10) state after sample k1 - 1."""
        from ehafdi.plant import _kernels  # lazy: numba is imported only when a run is simulated

        R = len(self.idx)
        if out is None:
            out = (
                np.empty((R, len(MEASUREMENTS), self.n_out)),
                np.empty((R, len(STATES), self.n_out)),
                np.zeros((R, 3), dtype=np.int64),
            )
        meas, states, counts = out
        final = np.empty((R, 10))
        ft = self.scenario.faults
        _call_kernel(
            _kernels,
            self.threads,
            self.params,
            self.y0,
            self.ref_u,
            self.sens_z,
            self.sigma,
            self.proc_amp,
            self.proc,
            self.n_out,
            self.decim,
            self.steps_per_hold,
            self.scenario.timing.integrator == "euler",
            fault_code(fault),
            float(fault.magnitude),
            float(ft.onset),
            float(ft.full),
            k0,
            k1,
            init,
            *self.items,
            meas,
            states,
            counts,
            final,
        )
        return meas, states, counts, final

    def simulation(
        self, fault: FaultCase, meas: np.ndarray, states: np.ndarray, counts: np.ndarray
    ) -> Simulation:
        return Simulation(
            measurements=SignalSet(MEASUREMENTS, meas, self.T_out, 0.0),
            states=SignalSet(STATES, states, self.T_out, 0.0),
            counts=counts,
            runs=self.idx,
            scenario=self.scenario,
            fault=fault,
        )


def branch_sample(scenario: Scenario) -> int:
    """The number of output samples every fault case shares with NF, bit for bit, on the plant.

    The largest k such that every plant step before output sample k (steps 0 .. k·decim − 1)
    evaluates the fault ramp only at stage times t, t + h/2, t + h ≤ onset, computed as the
    kernel computes them (``t = step·h``): there the ramp is an exact 0, a plant fault adds
    ±0.0 to K_SD or β (which leaves them as they are) and a sensor bias adds ±0.0 to its channel.
    """
    n_out, decim, _ = timing_grid(scenario)
    h = scenario.timing.dt
    onset = scenario.faults.onset

    def quiet_before(k: int) -> bool:  # steps 0 .. k·decim − 1 all before the ramp starts
        if k == 0:
            return True
        t = (k * decim - 1) * h  # the last step; the stage times grow with the step
        return t <= onset and t + 0.5 * h <= onset and t + h <= onset

    k = min(n_out, max(0, int(onset / (decim * h)) + 2))
    while k > 0 and not quiet_before(k):
        k -= 1
    return k


def simulate_branches(
    scenario: Scenario,
    faults: Sequence[FaultCase],
    runs: int | Sequence[int] | range = 1,
    *,
    threads: int | None = None,
    block: int = 16,
) -> list[Simulation]:
    """:func:`simulate` for several fault cases on the same runs, the pre-onset prefix once.

    Before the fault's onset the plant of a plant fault (F4, F5) is NF's, bit for bit
    (:func:`branch_sample`): the runs are simulated under NF up to that sample, their state is
    saved, and each case continues from it. Every result has the bits of
    ``simulate(scenario, fault, runs)`` (``tests/plant/test_branches.py``). A sensor bias
    (F1–F3) is simulated from sample 0 (its measurement prefix adds ±0.0 to a channel, which can
    differ from NF's ``+ 0.0`` in the sign of an exact zero): for those,
    :func:`~ehafdi.plant.sensors.sensor_biased` on NF's measurements is cheaper.

    Parameters
    ----------
    scenario, runs, threads, block
        As :func:`simulate`.
    faults
        The fault cases, at least one; NF may be among them.

    Returns
    -------
    list of Simulation
        One per case of ``faults``, in that order.
    """
    faults = list(faults)
    if not faults:
        raise ConfigError("faults: expected at least one fault case")
    idx, (n_out, decim, steps_per_hold) = _checked(scenario, faults, runs, block)
    run = _Runs(scenario, idx, threads, block, n_out, decim, steps_per_hold)
    k_b = branch_sample(scenario)
    shared = [f for f in faults if f.fault is None or FAULTS[f.fault].kind != "bias"]
    prefix = None
    if k_b > 0 and len(shared) > 1:
        prefix = run.step(NF, 0, k_b, run.start())
    out: dict[FaultCase, Simulation] = {}
    for fault in faults:
        if fault in out:
            continue
        if prefix is None or fault not in shared:
            res = run.step(fault, 0, n_out, run.start())
        else:
            meas, states, counts, state = prefix
            arrays = (np.empty_like(meas), np.empty_like(states), np.zeros_like(counts))
            arrays[0][:, :, :k_b] = meas[:, :, :k_b]
            arrays[1][:, :, :k_b] = states[:, :, :k_b]
            res = run.step(fault, k_b, n_out, state, arrays)
        out[fault] = run.simulation(fault, *res[:3])
    return [out[f] for f in faults]


# A work item is a vector block of up to 16 runs, stepped in 8-lane groups (one AVX-512 vector
# of float64; a part-filled group repeats a run in its spare lanes), or runs simulated one by one
# in scalars. On one thread of the bench machine (docs/performance.md) a group of 8 lanes costs
# about 1.4 scalar runs: groups of SCALAR_MAX_RUNS runs or fewer go scalar.
LANES = 16
GROUP = 8
SCALAR_MAX_RUNS = 1


def work_items(
    n_runs: int, block: int, threads: int = 1
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split runs 0..n_runs-1 into blocks of ``block`` runs and each block into kernel work items
    of up to 16 runs; while there are fewer items than ``threads``, a 16-run item is split in two
    (the same CPU time, half the wall time).

    Returns
    -------
    start, length : (n_items,) int64
        First run and number of runs of each item.
    vector : (n_items,) bool
        The item is one vector block (else: its runs one by one, scalar).
    """
    items: list[tuple[int, int, bool]] = []

    def add(g0: int, m: int) -> None:
        if m <= SCALAR_MAX_RUNS:
            items.extend((r, 1, False) for r in range(g0, g0 + m))
        else:
            items.append((g0, m, True))

    for b0 in range(0, n_runs, block):
        end = min(b0 + block, n_runs)
        for g0 in range(b0, end, LANES):
            m = min(LANES, end - g0)
            if m > GROUP and m - GROUP <= SCALAR_MAX_RUNS:
                add(g0, GROUP)  # a full group and a scalar run, not two groups
                add(g0 + GROUP, m - GROUP)
            else:
                add(g0, m)
    while len(items) < threads:
        wide = [i for i, it in enumerate(items) if it[1] > GROUP]
        if not wide:
            break
        g0, m, _ = items.pop(wide[0])
        add(g0, GROUP)
        add(g0 + GROUP, m - GROUP)
    items.sort()
    start, length, vector = zip(*items, strict=True)
    return (
        np.array(start, dtype=np.int64),
        np.array(length, dtype=np.int64),
        np.array(vector, dtype=np.bool_),
    )


def _threads(threads: int | None) -> int:
    """The numba thread count a call with ``threads`` runs on."""
    import numba

    if threads is None:
        return numba.get_num_threads()
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise ConfigError(f"threads = {threads!r}: expected a positive integer")
    return min(threads, numba.config.NUMBA_NUM_THREADS)


def _call_kernel(kernels, threads: int | None, *args) -> None:
    import numba

    p, y0, ref_u, sens_z, sig, _amp, proc = args[:7]
    k0, k1, init = args[-10:-7]
    start, length, vector = args[-7:-4]
    meas, states, counts, final = args[-4:]
    R = meas.shape[0]
    n_out = meas.shape[2]
    # the kernel trusts its inputs: check the packing, the shapes it indexes and the work items
    if p.shape != (kernels.N_PARAMS,) or y0.shape != (7,) or sig.shape != (3,):
        raise AssertionError(f"plant kernel: parameter vector {p.shape}, initial state {y0.shape}")
    if kernels.LANES != LANES:
        raise AssertionError(f"plant kernel: {kernels.LANES} lanes, the wrapper packs {LANES}")
    for arr, lead in (
        (ref_u, (R,)),
        (sens_z, (R, n_out, 3)),
        (proc, (R,)),
        (meas, (R, 4)),
        (states, (R, 7, n_out)),
        (counts, (R, 3)),
        (init, (R, 10)),
        (final, (R, 10)),
    ):
        if arr.shape[: len(lead)] != lead or not arr.flags.c_contiguous:
            raise AssertionError(f"plant kernel: array of shape {arr.shape}, expected {lead}+")
    if not 0 <= k0 < k1 <= n_out:
        raise AssertionError(f"plant kernel: output samples {k0}..{k1} of {n_out}")
    if proc.shape[1:] not in ((n_out, 6), (1, 6)):
        raise AssertionError(f"plant kernel: process noise of shape {proc.shape}")
    covered = np.zeros(R, dtype=np.int64)
    for r0, n, vec in zip(start, length, vector, strict=True):
        if n < 1 or r0 < 0 or r0 + n > R or (vec and n > LANES):
            raise AssertionError(f"plant kernel: work item ({r0}, {n}, {vec}) for {R} runs")
        covered[r0 : r0 + n] += 1
    if not np.all(covered == 1):
        raise AssertionError("plant kernel: work items do not cover every run once")

    # no more threads than work items: an idle OpenMP thread only costs (measured: a single run
    # takes 7 % longer on 2 threads than on 1 when the other core is busy)
    n_threads = min(_threads(threads), len(start))
    # all vector blocks (a bank chunk): the kernel without the scalar path, which then is
    # compiled only when a batch needs it (the same bits either way)
    kernel = kernels.simulate_vectors if np.all(vector) else kernels.simulate_batch
    before = numba.get_num_threads()
    if n_threads == before:
        kernel(*args)
        return
    numba.set_num_threads(n_threads)
    try:
        kernel(*args)
    finally:
        numba.set_num_threads(before)
