"""Benchmark: the same EHA simulation with scipy ``solve_ivp`` (LSODA, default tolerances) and with
ehafdi's numba RK4 at 10 µs, side by side in one process; one run and a batch.

Prints µs of wall time per simulated ms and the ratios, plus both sides' error against a tight
reference (Radau, rtol = atol = 1e-10) on the same equations.

    python bench/bench_plant.py                  # 12 s runs, batch of 64, reference over 12 s
    python bench/bench_plant.py --ref-t-end 2    # cheaper reference (errors over the first 2 s)

    python bench/bench_plant.py --compile        # only: the first call's compile time, empty cache

The paper's setting also gets a small batch (``--small``, default 5 runs: the residual bank's
chunks are 5..16 runs), which fills a third of a 16-lane vector block.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from dataclasses import replace

import numpy as np
from scipy.integrate import solve_ivp

from ehafdi.plant import equilibrium, reference_draws, simulate
from ehafdi.scenario import Scenario
from ehafdi.scenario.spec import SensorSpec, TimingSpec


def make_rhs(sc: Scenario):
    """Eq. 1 (K_SD in the seal term) on plain floats, the fastest a Python RHS gets."""
    p = sc.plant
    k_seal = 5730.0 * p.K_SD / p.l_T**2
    g = 981.0 / p.m
    c_beta = 4.0 * p.beta / p.V_o
    w2 = p.omega_v**2
    w14 = 1.4 * p.omega_v
    kpp = p.K_p * p.K_pfb
    kip = p.K_i * p.K_pfb
    dz = p.dead_zone

    def rhs(t, y, u, z0, t0, tau):
        x, v, P, da, db, xn = y
        xc = u + (z0 - u) * math.exp(-(t - t0) / tau)  # exact LPF of the held input
        ic = min(max(p.K_v * (xn + kpp * xc), -p.i_max), p.i_max)
        s = da - dz if da > dz else (da + dz if da < -dz else 0.0)
        drop = p.P_s - P if s >= 0.0 else p.P_s + P
        q = min(max(p.Co * s * math.sqrt(max(drop, 0.0)), -p.Q_max), p.Q_max)
        return [
            v,
            g * (-k_seal * x - p.b_eq * v + p.a * P),
            c_beta * (q - p.a * v - p.C_2g * P),
            db,
            -w2 * da - w14 * db + p.rks * w2 * ic,
            kip * (xc - x) - kpp * v,
        ]

    return rhs


def scipy_run(sc: Scenario, run: int, method: str, **tol) -> np.ndarray:
    """One run with solve_ivp, restarted at every reference hold (the held input jumps there);
    returns (n_out, 6) states at the output samples."""
    ref = sc.reference
    tau = 1.0 / (2.0 * math.pi * ref.cutoff_hz)
    n_out = round(sc.timing.t_end * sc.timing.output_rate)
    t_out = np.arange(n_out) / sc.timing.output_rate
    n_hold = math.ceil(sc.timing.t_end / ref.hold - 1e-9)
    draws = reference_draws(sc, run, n_hold + 1)
    rhs = make_rhs(sc)
    y = list(equilibrium(sc).vector())
    z = ref.x0
    out = np.empty((n_out, 6))
    for k in range(n_hold):
        t0, t1 = k * ref.hold, min((k + 1) * ref.hold, sc.timing.t_end)
        sel = (t_out >= t0 - 1e-12) & (t_out < t1 - 1e-12)
        te = np.append(np.clip(t_out[sel], t0, t1), t1)
        u = draws[k]
        sol = solve_ivp(rhs, (t0, t1), y, method=method, t_eval=te, args=(u, z, t0, tau), **tol)
        out[sel] = sol.y[:, :-1].T
        y = list(sol.y[:, -1])
        z = u + (z - u) * math.exp(-(t1 - t0) / tau)
    return out


def best_of(repeat: int, fn) -> tuple[float, float]:
    """(best wall time, CPU time of that repetition summed over threads) in seconds."""
    best = (math.inf, math.inf)
    for _ in range(repeat):
        t, c = time.perf_counter(), time.process_time()
        fn()
        best = min(best, (time.perf_counter() - t, time.process_time() - c))
    return best


def cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


_FIRST_CALL = """
import time
from dataclasses import replace
from ehafdi.plant import simulate
from ehafdi.scenario import Scenario
from ehafdi.scenario.spec import TimingSpec
sc = replace(Scenario(), timing=TimingSpec(t_end=0.01, steady_start=0.005))
t = time.perf_counter()
simulate(sc, runs=3)
print(time.perf_counter() - t)
"""


def compile_time() -> float:
    """Seconds of the first simulate() call in a fresh interpreter with an empty numba cache
    (numba's compilation of the plant kernel, plus a 10 ms simulation)."""
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        out = subprocess.run(
            [sys.executable, "-c", _FIRST_CALL],
            env=env,
            cwd=cache,  # not the checkout: import ehafdi as this interpreter does
            check=True,
            capture_output=True,
            text=True,
        )
    return float(out.stdout.split()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t-end", type=float, default=12.0, help="simulated seconds per run")
    ap.add_argument("--batch", type=int, default=64, help="runs in the batch")
    ap.add_argument("--small", type=int, default=5, help="runs in the small batch (RK4 10 µs)")
    ap.add_argument("--repeat", type=int, default=3, help="best of N for ehafdi timings")
    ap.add_argument("--ref-t-end", type=float, default=12.0, help="seconds for the error check")
    ap.add_argument("--compile", action="store_true", help="only time the kernel's compilation")
    args = ap.parse_args()
    if args.compile:
        print(f"first simulate() call with an empty numba cache: {compile_time():.1f} s")
        return

    import numba

    sc = replace(
        Scenario(),
        sensors=SensorSpec(sigma_x_m=0.0, sigma_P_mm=0.0, sigma_i_cm=0.0),
        timing=TimingSpec(t_end=args.t_end, steady_start=args.t_end / 2),
    )
    ms = args.t_end * 1e3
    print(
        f"machine: {cpu_name()}, {os.cpu_count()} cores, numba {numba.__version__} "
        f"with {numba.get_num_threads()} threads, {platform.python_implementation()} "
        f"{platform.python_version()}"
    )
    print(f"simulation: {args.t_end:g} s of the default scenario (run 0, sensor noise off)")

    # The paper's default (RK4 at 10 µs) first; then ehafdi settings whose error is still far below
    # LSODA's at its default tolerances (matched accuracy: ehafdi at least as accurate as the peer).
    variants = [
        ("RK4 10 µs", sc),
        ("Euler 10 µs", replace(sc, timing=replace(sc.timing, integrator="euler"))),
        ("RK4 100 µs", replace(sc, timing=replace(sc.timing, dt=1e-4))),
    ]
    for _, v in variants:
        simulate(v, runs=1)  # compile / load the cache outside the timings
    t_lsoda = best_of(args.repeat, lambda: scipy_run(sc, 0, "LSODA"))
    timed = []
    for name, v in variants:
        t_one = best_of(args.repeat, lambda v=v: simulate(v, runs=[0]))
        t_batch = best_of(args.repeat, lambda v=v: simulate(v, runs=args.batch))
        timed.append((name, t_one, t_batch))
    t_small = best_of(args.repeat, lambda: simulate(sc, runs=args.small))

    us = 1e6 / ms
    print()
    print("wall = best of the repeats; cpu = process CPU time of that repeat, all threads")
    print("vs LSODA: wall-time ratio; per core: CPU-time ratio (what one free core would give)")
    head = f"{'':40s}{'wall [s]':>10s}{'cpu [s]':>10s}{'µs / sim ms':>14s}{'vs LSODA':>10s}"
    print(head + f"{'per core':>10s}")
    rows = [("scipy LSODA, 1 run", t_lsoda[0], t_lsoda[1])]
    for i, (name, t_one, t_batch) in enumerate(timed):
        rows.append((f"ehafdi {name}, 1 run", t_one[0], t_one[1]))
        if i == 0:
            rows.append(
                (
                    f"ehafdi {name}, batch {args.small} (per run)",
                    t_small[0] / args.small,
                    t_small[1] / args.small,
                )
            )
        rows.append(
            (
                f"ehafdi {name}, batch {args.batch} (per run)",
                t_batch[0] / args.batch,
                t_batch[1] / args.batch,
            )
        )
    for name, wall, cpu in rows:
        print(
            f"{name:40s}{wall:10.4f}{cpu:10.4f}{wall * us:14.3f}{t_lsoda[0] / wall:10.1f}"
            f"{t_lsoda[1] / cpu:10.1f}"
        )

    timing = TimingSpec(t_end=args.ref_t_end, steady_start=args.ref_t_end / 2)
    ref_sc = replace(sc, timing=timing)
    tight = scipy_run(ref_sc, 0, "Radau", rtol=1e-10, atol=1e-10)
    n = tight.shape[0]
    results = [("scipy LSODA (defaults)", scipy_run(ref_sc, 0, "LSODA"))]
    for name, v in variants:
        v_ref = replace(
            v, timing=replace(v.timing, t_end=timing.t_end, steady_start=timing.steady_start)
        )
        results.append((f"ehafdi {name}", simulate(v_ref, runs=[0]).states.values[0, :6, :].T))
    print()
    print(f"max error against Radau rtol=atol=1e-10 over {args.ref_t_end:g} s ({n} samples):")
    for name, arr in results:
        dx = np.max(np.abs(arr[:, 0] - tight[:, 0]))
        dp = np.max(np.abs(arr[:, 2] - tight[:, 2]))
        print(f"  {name:24s} |Δx| = {dx:.2e} cm   |ΔP_m| = {dp:.2e} ksc")


if __name__ == "__main__":
    main()
