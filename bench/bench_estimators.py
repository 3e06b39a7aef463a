"""Benchmark: one EKF step of Estimator 1's model with filterpy vs ehafdi, and E1-E3 over a 12 s run.

Side by side in one process, on the same simulated measurements (default scenario, no fault):

* filterpy ``ExtendedKalmanFilter`` on E1's model as a joint (augmented, 8-state) EKF — filterpy
  has no dual EKF: mean by RK4 (2 × 0.5 ms) on plain Python floats, Φ = expm(A·T) with scipy, Q_d
  by ``filterpy.common.van_loan_discretization`` every step. Its Jacobian comes from ehafdi's numba
  ``model_jac`` (one call, cheaper than any Python Jacobian: this favours filterpy).
* ehafdi single run (``threads=1``, the scalar kernel) in ``joint`` mode (the same algorithm) and
  ``dual`` mode (the default), and ehafdi batched per run: the scalar kernel (``_filter.dekf``, one
  run at a time on each thread) and the lane kernel (the same source, 8 runs in SIMD lanes; what
  the estimators use for a batch) on all numba threads, and the lane kernel on one thread.
* the three estimators with their default tunings over one 12 s run, single and batched (both
  kernels).

Every figure is given as wall time and as process CPU time (all threads; robust to other load on
the machine), per run-step for the batches.

    python bench/bench_estimators.py               # best of 3 × 300 filterpy steps, batch of 32
    python bench/bench_estimators.py --batch 64 --threads 2
    python bench/bench_estimators.py --tradeoff --runs 20      # the tuning trade-off table
    python bench/bench_estimators.py --consistency --runs 50   # NIS / NEES summary
    python bench/bench_estimators.py --compile      # cold numba compile time per estimator
    python bench/bench_estimators.py --cpu          # CPU µs per run-step, one line (A/B)
    python bench/bench_estimators.py --cpu --rows E1-dual-single,E3-dual-lanes32
    python bench/bench_estimators.py --compile --rows E3+E2+E1    # one fresh process: E3, E2, E1

``--compile`` runs each estimator's first call (a 20-sample, 3-run batch: the lane kernel; ``E1:1``
a single run: the scalar kernel) in a fresh process with an empty ``NUMBA_CACHE_DIR``, then again
in a second fresh process on the cache the first wrote, and prints the child's CPU time of that
call (compilation included).

``--tradeoff`` and ``--consistency`` print the figures of docs/estimators.md (not timings).
"""

from __future__ import annotations

import os

# small matrices: BLAS threads only add overhead (and spin on a shared box) — give filterpy's
# scipy calls one thread, set before numpy loads
for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from ehafdi.estimators.dekf import E1, E2, E3, models  # noqa: E402
from ehafdi.plant import simulate  # noqa: E402
from ehafdi.scenario import NF, Scenario  # noqa: E402


def e1_rhs(sc: Scenario, eps_dz: float, eps_sgn: float, floor: float):
    """E1's model (models.py) on plain floats, state (x v P d_a d_b x_n θK θβ)."""
    p = sc.plant
    g = 981.0 / p.m
    ks_nom = 5730.0 * p.K_SD / p.l_T**2
    w2, w14 = p.omega_v**2, 1.4 * p.omega_v

    def sp(z):
        return max(z, 0.0) + math.log1p(math.exp(-abs(z)))

    def f(z, u):
        x, v, P, da, db, xn, tk, tb = z
        beta = p.beta * math.exp(tb)
        s = eps_dz * (sp((da - p.dead_zone) / eps_dz) - sp((-da - p.dead_zone) / eps_dz))
        q = p.Co * s * math.sqrt(max(p.P_s - P * math.tanh(s / eps_sgn), floor))
        ic = p.K_v * (xn + p.K_p * p.K_pfb * u)
        return [
            v,
            g * (-ks_nom * (1 + tk) * x - p.b_eq * v + p.a * P),
            4 * beta / p.V_o * (q - p.a * v - p.C_2g * P),
            db,
            -w2 * da - w14 * db + p.rks * w2 * ic,
            p.K_pfb * (-p.K_i * x - p.K_p * v + p.K_i * u),
            0.0,
            0.0,
        ]

    return f


def filterpy_steps(sc, meas, n_steps, repeat=3):
    """Seconds per step of a filterpy joint EKF on E1's model (see the module docstring): the
    fastest of ``repeat`` stretches of ``n_steps`` steps, wall and CPU."""
    from filterpy.common import van_loan_discretization
    from filterpy.kalman import ExtendedKalmanFilter
    from scipy.linalg import expm

    from ehafdi.estimators.dekf import declarations

    cfg = E1.Config()
    prm = models.plant_vector(sc.plant, eps_dz=cfg.eps_dz, eps_sgn=cfg.eps_sgn, floor=cfg.floor)
    f = e1_rhs(sc, cfg.eps_dz, cfg.eps_sgn, cfg.floor)
    T, h = 1e-3, 0.5e-3
    H = np.zeros((2, 8))
    H[0, 0], H[1, 2] = sc.plant.K_pfb, 1.0
    qw = [(T / cfg.tau_K) ** 2, (T / cfg.tau_beta) ** 2]
    G = np.diag(np.sqrt(np.r_[cfg.q_c, np.array(qw) / T]))
    ekf = ExtendedKalmanFilter(dim_x=8, dim_z=2)
    ekf.x = np.r_[models.equilibrium(declarations.E1, sc.plant, 2.0, prm), 0.0, 0.0]
    ekf.P = np.diag(np.r_[cfg.p0, cfg.sigma0_K**2, cfg.sigma0_beta**2])
    ekf.R = np.diag([sc.sensors.sigma_x_m**2, sc.sensors.sigma_P_mm**2])
    xc = meas["x_c"][0]
    y = np.stack([meas["x_m"][0], meas["P_mm"][0]], axis=1)
    A6, Fth, Fu = np.zeros((6, 6)), np.zeros((6, 2)), np.zeros(6)

    def rk4(z, u0, u1):
        z = list(z)
        for sub in range(2):
            t0 = sub * h
            ua, um, ub = (u0 + (u1 - u0) * (t / T) for t in (t0, t0 + h / 2, t0 + h))
            k1 = f(z, ua)
            k2 = f([a + h / 2 * b for a, b in zip(z, k1, strict=True)], um)
            k3 = f([a + h / 2 * b for a, b in zip(z, k2, strict=True)], um)
            k4 = f([a + h * b for a, b in zip(z, k3, strict=True)], ub)
            z = [
                a + h / 6 * (b1 + 2 * b2 + 2 * b3 + b4)
                for a, b1, b2, b3, b4 in zip(z, k1, k2, k3, k4, strict=True)
            ]
        return np.array(z)

    def step(k):
        z = ekf.x
        models.model_jac(declarations.E1, z[:6], xc[k - 1], z[6:], prm, A6, Fth, Fu)
        A = np.zeros((8, 8))
        A[:6, :6], A[:6, 6:] = A6, Fth
        ekf.F = expm(A * T)
        _, ekf.Q = van_loan_discretization(A, G, T)
        ekf.x = rk4(z, xc[k - 1], xc[k])
        ekf.P = ekf.F @ ekf.P @ ekf.F.T + ekf.Q
        ekf.update(y[k], HJacobian=lambda _x: H, Hx=lambda x: H @ x)

    step(1)  # warms up (numba dispatch of model_jac, scipy imports)
    wall, cpu = [], []
    for r in range(repeat):  # consecutive stretches of n_steps steps; the fastest one counts
        t, c = time.perf_counter(), time.process_time()
        for k in range(1 + r * n_steps, 1 + (r + 1) * n_steps):
            step(k)
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return min(wall) / n_steps, min(cpu) / n_steps


def cpu_steps(rows: list[str] | None = None) -> None:
    """Process CPU µs per run-step of E1-E3 (dual, joint): one run (best of 5 × 12 000 steps)
    and a lane batch of 32 on 1 thread (best of 3), on one line: a figure that survives a loaded
    machine, for before/after runs alternated on the same load (``PYTHONPATH=<other checkout>``:
    this function uses only what the engine of main d409b93 had too). ``rows``: names like
    ``E1-dual-single`` to time only those."""
    import dataclasses

    from ehafdi.estimators.dekf import engine

    sc = Scenario()
    sim = simulate(sc, runs=32)
    out = []
    for cls in (E1, E2, E3):
        for mode in ("dual", "joint"):
            est = cls(sc, dataclasses.replace(cls.Config(), mode=mode))
            y, u, dec = est._inputs(sim.measurements)
            kw = est._arrays(sim.measurements.dt * dec)
            for label, yy, uu, kern in (
                ("single", y[:1], u[:1], "scalar"),
                ("lanes32", y, u, "lanes"),
            ):
                row = f"{cls.name}-{mode}-{label}"
                if rows and row not in rows:
                    continue
                engine.run_filter(**kw, y=yy[:, :50], u=uu[:, :50], threads=1, kernel=kern)
                best = math.inf
                for _ in range(5 if label == "single" else 3):
                    c = time.process_time()
                    engine.run_filter(**kw, y=yy, u=uu, threads=1, kernel=kern)
                    best = min(best, time.process_time() - c)
                out.append(f"{row}={best / (yy.shape[0] * yy.shape[1]) * 1e6:.3f}")
    print(" ".join(out))


def _filter(est, meas, kernel: str, threads: int):
    """The engine on an estimator's arrays with the named kernel (``est.filter`` picks it)."""
    from ehafdi.estimators.dekf import engine

    y, u, dec = est._inputs(meas)
    kw = est._arrays(meas.dt * dec)
    return engine.run_filter(**kw, y=y, u=u, threads=threads, kernel=kernel)


def best_of(fn, repeat=3, clock=time.perf_counter):
    out = []
    for _ in range(repeat):
        t = clock()
        fn()
        out.append(clock() - t)
    return min(out)


def tradeoff(runs: int) -> None:
    """Steady-window residual shifts (fault − NF, CRN) and K/B tracking times, both presets."""
    from ehafdi.scenario import FaultCase

    sc = Scenario()
    cases = [FaultCase("F1", 0.11), FaultCase("F2", 5.0), FaultCase("F3", 1.0)]
    cases += [FaultCase("F4", 100.0), FaultCase("F5", -2000.0)]
    sims = {c.label: simulate(sc, c, runs=runs) for c in [NF, *cases]}
    w = slice(8000, 12000)
    for preset in ("default", "fast"):
        print(f"\npreset {preset!r}: Δ steady-window mean (fault − NF) [units] (Δ/σ_NF per sample)")
        res = {}
        for cls in (E1, E2, E3):
            est = cls(sc, cls.Config.preset(preset))
            for lab, sim in sims.items():
                r = est.run(sim.measurements)
                for nme in r.names:
                    res[(lab, nme)] = r[nme]
        names = [n for cls in (E1, E2, E3) for n in cls.residuals]
        print("  case    " + "".join(f"{n:>16s}" for n in names))
        for c in cases:
            cells = []
            for nme in names:
                nf, fa = res[("NF", nme)], res[(c.label, nme)]
                d = float((fa[:, w] - nf[:, w]).mean())
                sd = float(nf[:, 1000:].std())
                cells.append(f"{d:+9.3g} ({d / sd:+4.1f})")
            print(f"  {c.label:<8s}" + "".join(f"{x:>16s}" for x in cells))
        print("  NF means: " + ", ".join(f"{n} {float(res[('NF', n)][:, w].mean()):+.3g}"
                                       for n in names))  # fmt: skip
        for lab, nme, true in (("F4=+100", "K1", -100), ("F4=+100", "K2", -100),
                               ("F4=+100", "K3", -100), ("F5=-2000", "B1", 2000),
                               ("F5=-2000", "B2", 2000)):  # fmt: skip
            d = (res[(lab, nme)] - res[("NF", nme)]).mean(axis=0)
            final = d[w].mean()
            t50 = np.argmax(np.abs(d) >= 0.5 * abs(final)) / 1000.0
            t90 = np.argmax(np.abs(d) >= 0.9 * abs(final)) / 1000.0
            print(f"  {nme} under {lab}: {final:+.1f} of {true:+d} ({final / true:.0%}), "
                  f"t50 {t50:.2f} s, t90 {t90:.2f} s (ramp 6 → 8 s)")  # fmt: skip


def consistency_report(runs: int) -> None:
    """NIS / NEES on the default scenario, no fault, t ∈ [1, 12) s (the test's statistics)."""
    import importlib.util
    import pathlib

    path = pathlib.Path(__file__).parents[1] / "tests/estimators/test_dekf_estimators.py"
    spec = importlib.util.spec_from_file_location("_t", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    for name, row in mod.consistency(runs).items():
        print(f"  {name}: " + ", ".join(f"{k} {v:.3f}" for k, v in row.items()))


_COMPILE_CHILD = """
import json, sys, time
import numpy as np
from ehafdi.estimators.dekf import E1, E2, E3
from ehafdi.scenario import Scenario
from ehafdi.signals import SignalSet
sc = Scenario()
vals = np.zeros((3, 4, 20))
vals[:, 2] = 10.0  # P_mm near the nominal pressure (values do not matter for compilation)
m = SignalSet(("x_c", "x_m", "P_mm", "i_cm"), vals, 1e-3, 0.0)
out = {}
for name in sys.argv[1:]:
    cls = {"E1": E1, "E2": E2, "E3": E3}[name.split(":")[0]]
    t = time.process_time()
    cls(sc).run(m.run(0) if name.endswith(":1") else m)  # ":1": a single run (scalar kernel)
    out[name] = time.process_time() - t
print(json.dumps(out))
"""


def compile_report(groups: list[list[str]] | None = None) -> None:
    """First-call CPU time of each estimator with an empty numba cache, then with the cache warm
    (``groups``: the estimators of each fresh process, default the six below)."""
    import json
    import subprocess
    import sys
    import tempfile

    def child(cache: str, names: list[str]) -> dict[str, float]:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        cmd = [sys.executable, "-c", _COMPILE_CHILD, *names]
        out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
        return json.loads(out.stdout.strip().splitlines()[-1])

    print("first call of each estimator in a fresh process (CPU s, compilation included)")
    print(f"  {'':<28s} {'empty numba cache':>18s} {'second process':>15s}")
    print("  (3-run batches: the lane kernel; E1:1 = one run: the scalar kernel)")
    default = [["E1"], ["E2"], ["E3"], ["E3", "E2", "E1"], ["E1:1"], ["E1:1", "E1"]]
    for names in groups or default:
        with tempfile.TemporaryDirectory() as cache:
            cold = child(cache, names)
            warm = child(cache, names)
        for n in names:
            label = n if len(names) == 1 else f"{n} (after {', '.join(names[: names.index(n)])})"
            if len(names) > 1 and n == names[0]:
                label = f"{n} (first of {', '.join(names)})"
            print(f"  {label:<28s} {cold[n]:18.1f} {warm[n]:15.2f}")


_CG_TOGGLE = r"""
#include <valgrind/callgrind.h>
void cg_start(void) { CALLGRIND_ZERO_STATS; CALLGRIND_START_INSTRUMENTATION; }
void cg_stop(const char *label) { CALLGRIND_STOP_INSTRUMENTATION; CALLGRIND_DUMP_STATS_AT(label); }
"""


def _count_child(rows: list[str], big: int, small: int, lib: str) -> None:
    """Under callgrind: each row's filter call of ``big`` and of ``small`` steps, counted alone."""
    import ctypes
    import dataclasses

    from ehafdi.estimators.dekf import engine

    cg = ctypes.CDLL(lib)
    cg.cg_stop.argtypes = [ctypes.c_char_p]
    sc = Scenario()
    sim = simulate(sc, runs=8)
    for row in rows:
        name, mode, kind = row.split("-")
        runs, kern = (1, "scalar") if kind == "single" else (int(kind[5:]), "lanes")
        cls = {"E1": E1, "E2": E2, "E3": E3}[name]
        est = cls(sc, dataclasses.replace(cls.Config(), mode=mode))
        y, u, dec = est._inputs(sim.measurements)
        kw = est._arrays(sim.measurements.dt * dec)
        engine.run_filter(**kw, y=y[:runs, :20], u=u[:runs, :20], threads=1, kernel=kern)
        for steps in (big, small):
            yy = np.ascontiguousarray(y[:runs, :steps])
            uu = np.ascontiguousarray(u[:runs, :steps])
            cg.cg_start()
            engine.run_filter(**kw, y=yy, u=uu, threads=1, kernel=kern)
            cg.cg_stop(f"{row}:{steps}:{runs}".encode())


def instructions(rows: list[str], big: int = 1000, small: int = 100) -> None:
    """Instructions per run-step of the filter (valgrind's callgrind; independent of the load).

    A child under ``valgrind --tool=callgrind --instr-atstart=no`` runs each row's filter for
    ``big`` and for ``small`` steps (numba cache warm: a 20-step call first), each call counted
    alone through callgrind's client requests (a 4-line C helper, compiled here with ``cc``);
    (count(big) − count(small)) / ((big − small) · runs) cancels the call's fixed cost. Rows
    ``E1-dual-single`` (one run, the scalar kernel) or ``E1-dual-lanes8`` (8 runs in lanes).
    """
    import re
    import shutil
    import subprocess
    import sys
    import tempfile

    for tool in ("valgrind", "cc"):
        if shutil.which(tool) is None:
            print(f"bench_estimators.py: --instructions needs {tool} on PATH", file=sys.stderr)
            raise SystemExit(2)
    with tempfile.TemporaryDirectory() as tmp:
        src, lib = os.path.join(tmp, "cgt.c"), os.path.join(tmp, "libcgt.so")
        with open(src, "w") as fh:
            fh.write(_CG_TOGGLE)
        subprocess.run(["cc", "-O2", "-shared", "-fPIC", "-o", lib, src], check=True)
        out = os.path.join(tmp, "cg.out")
        cmd = ["valgrind", "--tool=callgrind", "--instr-atstart=no",
               f"--callgrind-out-file={out}", sys.executable, os.path.abspath(__file__),
               "--_count-child", lib, "--rows", ",".join(rows),
               "--steps", f"{big},{small}"]  # fmt: skip
        subprocess.run(cmd, check=True, capture_output=True)
        counts: dict[str, dict[int, tuple[int, int]]] = {}
        for fn in os.listdir(tmp):
            if not fn.startswith("cg.out"):
                continue
            with open(os.path.join(tmp, fn), errors="replace") as fh:
                txt = fh.read()
            m = re.search(r"^desc: Trigger: Client Request: (\S+)", txt, re.M)
            t = re.search(r"^totals: (\d+)", txt, re.M)
            if m and t:
                row, steps, runs = m.group(1).split(":")
                counts.setdefault(row, {})[int(steps)] = (int(t.group(1)), int(runs))
    print(f"instructions per run-step (callgrind, {big} − {small} steps)")
    for row in rows:
        (cb, r), (cs, _) = counts[row][big], counts[row][small]
        print(f"  {row:<18s} {(cb - cs) / ((big - small) * r):10.0f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", default="300", help="filterpy steps to time")
    ap.add_argument("--batch", type=int, default=32, help="runs in the batched timing")
    ap.add_argument("--repeat", type=int, default=9, help="single-run timings (the best counts)")
    ap.add_argument("--fp-repeat", type=int, default=3, help="filterpy stretches (the best counts)")
    ap.add_argument("--threads", type=int, default=None, help="numba threads when batched")
    ap.add_argument("--tradeoff", action="store_true", help="print the tuning trade-off table")
    ap.add_argument("--consistency", action="store_true", help="print the NIS/NEES summary")
    ap.add_argument("--runs", type=int, default=20, help="runs for --tradeoff / --consistency")
    ap.add_argument("--compile", action="store_true", help="cold numba compile time per estimator")
    ap.add_argument("--cpu", action="store_true", help="CPU µs per run-step only (A/B under load)")
    ap.add_argument(
        "--rows",
        default="",
        help="--cpu: rows to time (E1-dual-single,…); --compile: processes (E1,E3+E2+E1)",
    )
    ap.add_argument(
        "--instructions", action="store_true", help="instructions per run-step (valgrind)"
    )
    ap.add_argument("--_count-child", dest="count_child", default="", help=argparse.SUPPRESS)
    args = ap.parse_args()
    rows = [r for r in args.rows.split(",") if r]
    if args.count_child:
        big, small = (int(v) for v in str(args.steps).split(","))
        _count_child(rows, big, small, args.count_child)
        return
    if args.instructions:
        modes = [f"E{i}-{m}-{k}" for i in (1, 2, 3) for m in ("dual", "joint")
                 for k in ("single", "lanes8")]  # fmt: skip
        instructions(rows or modes)
        return
    if args.compile:
        compile_report([r.split("+") for r in args.rows.split(",") if r])
        return
    if args.cpu:
        cpu_steps([r for r in args.rows.split(",") if r])
        return
    if args.tradeoff or args.consistency:
        if args.tradeoff:
            tradeoff(args.runs)
        if args.consistency:
            consistency_report(args.runs)
        return
    import numba

    threads = args.threads or numba.config.NUMBA_NUM_THREADS
    sc = Scenario()
    sim = simulate(sc, NF, runs=args.batch)
    one = sim.measurements.run(0)
    N = one.n_samples
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"numba {numba.__version__}, {threads} numba threads when batched")  # fmt: skip

    fp, fp_cpu = filterpy_steps(sc, sim.measurements, int(args.steps), args.fp_repeat)
    rows = [("filterpy ExtendedKalmanFilter, joint, E1 model", fp, 1.0, fp_cpu, 1.0)]
    for mode in ("joint", "dual"):
        est = E1(sc, E1.Config(mode=mode))
        for kernel in ("scalar", "lanes"):
            _filter(est, sim.measurements, kernel, threads)  # compile / warm up
        s1 = best_of(lambda est=est: est.filter(one, threads=1), args.repeat) / N
        c1 = best_of(lambda est=est: est.filter(one, threads=1), args.repeat, time.process_time) / N
        rows.append((f"ehafdi E1 {mode}, single run", s1, fp / s1, c1, fp_cpu / c1))
        for kernel, t in (("scalar", threads), ("lanes", threads), ("lanes", 1)):

            def fn(est=est, kernel=kernel, t=t):
                return _filter(est, sim.measurements, kernel, t)

            sb = best_of(fn, 3) / (N * args.batch)
            cb = best_of(fn, 3, clock=time.process_time) / (N * args.batch)
            name = f"ehafdi E1 {mode}, {kernel} kernel, batched {args.batch}, {t} thr (per run)"
            rows.append((name, sb, fp / sb, cb, fp_cpu / cb))
    print(f"\none EKF step of E1's model (best of {args.fp_repeat} × {args.steps} filterpy steps; "
          f"ehafdi: best of {args.repeat} single runs, 3 batches, of {N} steps)")  # fmt: skip
    print(f"  {'':<60s} {'wall µs/step':>12s} {'× filterpy':>10s} {'CPU µs/step':>12s} {'×':>7s}")
    for name, sec, ratio, cpu, cratio in rows:
        print(f"  {name:<60s} {sec * 1e6:12.2f} {ratio:10.1f} {cpu * 1e6:12.2f} {cratio:7.1f}")

    print(f"\nall three estimators (default tunings) over one 12 s run, wall ms ({threads} thr)")
    print(
        f"  {'':<10s} {'single run':>11s} {'batched, scalar kernel':>23s} {'batched, lanes':>15s}"
    )
    tot = np.zeros(3)
    for cls in (E1, E2, E3):
        est = cls(sc)
        est.run(one)
        s1 = best_of(lambda est=est: est.run(one))
        ss = best_of(lambda est=est: _filter(est, sim.measurements, "scalar", threads), 2)
        sl = best_of(lambda est=est: est.run(sim.measurements), 2)  # auto: the lane kernel
        row = np.array([s1, ss / args.batch, sl / args.batch]) * 1e3
        tot += row
        print(f"  {cls.name:<10s} {row[0]:11.1f} {row[1]:23.2f} {row[2]:15.2f}")
    print(f"  {'E1+E2+E3':<10s} {tot[0]:11.1f} {tot[1]:23.2f} {tot[2]:15.2f}")


if __name__ == "__main__":
    main()
