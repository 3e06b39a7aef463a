"""Benchmark of the hypothesis evaluators (issue 4), in one process, as ratios.

1. DH1 (``hypotheses/dh1.hyp``) evaluated on R runs × N samples, against the floor of reading its
   three inputs once (``numpy.sum`` over each input array). Target: ≤ 5× the floor. Evaluation
   runs blocks of runs on ``--threads`` threads (default: the CPU count); the floor is timed with
   the same number of threads (each thread sums its share of the runs of every input), and the
   ratio compares the two at the same thread count. The single-thread pair is printed too.
   The batch evaluator computes the right operand of ``&`` only where the left one is true or
   undefined, so DH1's mean is summed only where ``consec(Rx3 > Tx3, 2)`` holds; the bench also
   times Tx3 = -1e9, where it holds everywhere (no short-cut: the worst case).
2. A DH1 sweep over a 50 × 20 (Tx3, Tp1) grid with ``Hypothesis.sweep`` (alarm counts, defined
   counts, first alarms in the window), against a loop calling ``Hypothesis.evaluate`` once per
   grid point and reducing the same three statistics. The loop is timed on ``--loop-points`` grid
   points spread evenly over the grid and scaled to the whole grid (its cost per point depends on
   Tx3 a little, through the short-cut ``&``).
   Target: ≥ 100×.

Part 1 prints, for every timing, the smallest wall time (``time.perf_counter``) and, separately, the
smallest CPU time of this process (``time.process_time``, summed over its threads) of ``--repeats``
calls, the floor and the evaluations called in turn within each repeat; the ratios use wall time.
Part 2 is single-threaded (the loop calls ``evaluate3(..., threads=1)``) and uses the smallest CPU
time, which other processes on a shared machine disturb less than wall time.
3. ``--cusum`` (issue 13), instead of parts 1-2: the shipped ``hypotheses/cusum_f1.hyp``,
   ``cusum(z1, 0.25) > Tc`` with ``let z1 = Rx1 / 0.05``, on R runs × N samples of N(0, 0.05²)
   against the same read floor (target ≤ 5×), and a 50-point sweep of Tc over the per-run window
   [6 s, 12 s) against a loop over the same 50 points calling ``evaluate3`` and reducing alarm
   counts, defined counts and first alarms (target ≥ 100×; both single-threaded, CPU time; every
   point of the loop is timed, none is scaled).

Synthetic residuals with the nominal noise of the paper's residuals (Rx3 σ 0.05 V, Rp1 σ 2 ksc,
B1 σ 150), seeded. Run: ``python bench/bench_hyp.py`` (defaults: 400 runs × 12 000 samples, the
window [8 s, 12 s) at 1 kHz).
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from ehafdi.hypotheses import compile_hypothesis, load_hyp

ROOT = Path(__file__).resolve().parents[1]


CLOCK = time.process_time  # CPU time of this process: robust on a machine shared with others


def best_of(fn, repeats: int) -> float:
    """Smallest CPU time of ``repeats`` calls (for single-threaded paths)."""
    times = []
    for _ in range(repeats):
        t0 = CLOCK()
        fn()
        times.append(CLOCK() - t0)
    return min(times)


def best_wall_cpu(fns, repeats: int) -> list[tuple[float, float]]:
    """Per function, (smallest wall time, smallest CPU time summed over threads) of ``repeats``
    calls; the functions are called in turn within each repeat, so that load from other processes
    falls alike on the floor and on what is compared with it."""
    wall = [[] for _ in fns]
    cpu = [[] for _ in fns]
    for _ in range(repeats):
        for i, fn in enumerate(fns):
            w0, c0 = time.perf_counter(), time.process_time()
            fn()
            wall[i].append(time.perf_counter() - w0)
            cpu[i].append(time.process_time() - c0)
    return [(min(w), min(c)) for w, c in zip(wall, cpu, strict=True)]


def read_floor(data: dict, threads: int, pool: ThreadPoolExecutor | None):
    """A function reading every input once: ``numpy.sum`` over each, split by runs over threads."""
    arrays = list(data.values())
    if threads == 1:
        return lambda: [v.sum() for v in arrays]
    parts = [p for v in arrays for p in np.array_split(v, threads, axis=0)]

    def read() -> None:
        for f in [pool.submit(np.sum, p) for p in parts]:
            f.result()

    return read


COLD = """
import time, numpy as np
from ehafdi.hypotheses import load_hyp, compile_hypothesis
t0 = time.process_time()
h = load_hyp({dh1!r}).compile()
d = {{k: np.random.default_rng(0).normal(size=(3, 200)) for k in ("Rx3", "Rp1", "B1")}}
h.evaluate(d, {{"Tx3": 0.06, "Tp1": 1.8}})
t1 = time.process_time()
h.sweep(d, {{"Tx3": np.linspace(0, 0.1, 5), "Tp1": np.linspace(0.3, 4, 4)}}, window=slice(100, 200))
compile_hypothesis("count(Rx3 > 0, 3) >= 2 | min(Rp1, 4) > 0 | max(B1, 5) < 0").evaluate(d, {{}})
print(f"  first DH1 evaluate {{t1 - t0:.2f}} s CPU, then a sweep and the other kernels "
      f"{{time.process_time() - t1:.2f}} s CPU")
"""


def cold_compile() -> None:
    """Cold numba compile of the hypothesis kernels, in a fresh process with an empty cache."""
    import subprocess
    import sys
    import tempfile

    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        code = COLD.format(dh1=str(ROOT / "hypotheses" / "dh1.hyp"))
        print("cold numba compile (empty NUMBA_CACHE_DIR):")
        subprocess.run([sys.executable, "-c", code], env=env, check=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=400)
    ap.add_argument("--samples", type=int, default=12_000)
    ap.add_argument("--repeats", type=int, default=11)
    ap.add_argument("--loop-points", type=int, default=10)
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--cold", action="store_true", help="only time a cold numba compile")
    ap.add_argument("--cusum", action="store_true", help="time the CUSUM hypothesis (part 3)")
    args = ap.parse_args()
    if args.cold:
        cold_compile()
        return
    if args.cusum:
        bench_cusum(args)
        return

    rng = np.random.default_rng(2024)
    shape = (args.runs, args.samples)
    data = {
        "Rx3": rng.normal(0.01, 0.05, shape),
        "Rp1": rng.normal(0.0, 2.0, shape),
        "B1": rng.normal(0.0, 150.0, shape),
    }
    hyp = load_hyp(ROOT / "hypotheses" / "dh1.hyp").compile()
    th = {"Tx3": 0.06, "Tp1": 1.8}
    small = {k: v[:2, :100] for k, v in data.items()}
    hyp.evaluate(small, th)  # JIT / cache load outside the timings
    grid = {"Tx3": np.linspace(0.0, 0.15, 50), "Tp1": np.linspace(0.3, 4.0, 20)}
    hyp.sweep(small, grid, window=slice(50, 100))
    win = slice(8000, 12000) if args.samples >= 12_000 else slice(args.samples // 2, None)

    # 1. evaluation vs reading the inputs once, at 1 thread and at --threads threads
    # Tx3 far below the noise: consec holds everywhere, so the mean is needed at every sample
    th_dense = {"Tx3": -1e9, "Tp1": 1.8}
    left = compile_hypothesis("consec(Rx3 > Tx3, 2)").evaluate(data, {"Tx3": th["Tx3"]})
    only_mean = compile_hypothesis("mean(Rp1, 30) > 0")
    only_mean.evaluate(small, {})
    part1 = {}
    pool = ThreadPoolExecutor(max_workers=args.threads) if args.threads > 1 else None
    for nt in sorted({1, args.threads}):
        fns = [
            read_floor(data, nt, pool),
            lambda nt=nt: hyp.evaluate(data, th, threads=nt),
            lambda nt=nt: hyp.evaluate(data, th_dense, threads=nt),
            lambda nt=nt: only_mean.evaluate(data, {}, threads=nt),
        ]
        part1[nt] = best_wall_cpu(fns, args.repeats)
    if pool is not None:
        pool.shutdown()
    # the result does not depend on the thread count
    assert np.array_equal(hyp.evaluate(data, th, threads=1), hyp.evaluate(data, th))

    # 2. sweep vs evaluate per grid point
    t_sweep = best_of(lambda: hyp.sweep(data, grid, window=win), args.repeats)
    points = [(i, j) for i in range(50) for j in range(20)]
    pick = [points[k] for k in np.linspace(0, len(points) - 1, args.loop_points).astype(int)]

    def loop() -> None:
        for i, j in pick:
            holds, defined = hyp.evaluate3(
                data, {"Tx3": grid["Tx3"][i], "Tp1": grid["Tp1"][j]}, threads=1
            )
            h = holds[:, win]
            h.sum(axis=1), defined[:, win].sum(axis=1)
            np.where(h.any(axis=1), h.argmax(axis=1), -1)

    t_loop = best_of(loop, 1) / len(pick) * len(points)

    # the sweep equals the loop at the picked points
    sw = hyp.sweep(data, grid, window=win)
    for i, j in pick[:3]:
        holds = hyp.evaluate(data, {"Tx3": grid["Tx3"][i], "Tp1": grid["Tp1"][j]})
        assert np.array_equal(sw.alarms[:, i, j], holds[:, win].sum(axis=1))

    mb = sum(v.nbytes for v in data.values()) / 1e6
    print(
        f"machine: {platform.machine()} {platform.processor() or ''} "
        f"{os.cpu_count()} cores, Python {platform.python_version()}, numpy {np.__version__}"
    )
    print(f"DH1 on {args.runs} runs x {args.samples} samples ({mb:.0f} MB of inputs)")
    print("                                    wall         CPU   wall / read wall")
    for nt, ((rw, rc), (ew, ec), (dw, dc), (mw, mc)) in part1.items():
        print(f" {nt} thread(s):")
        print(f"  read inputs once (sum)      {rw * 1e3:7.1f} ms {rc * 1e3:8.1f} ms")
        print(
            f"  evaluate                    {ew * 1e3:7.1f} ms {ec * 1e3:8.1f} ms   {ew / rw:5.2f} x"
            f"   (target <= 5; consec holds at {left.mean():.1%} of samples)"
        )
        print(
            f"  evaluate, Tx3 = -1e9        {dw * 1e3:7.1f} ms {dc * 1e3:8.1f} ms   {dw / rw:5.2f} x"
            "   (consec always holds: the mean at every sample)"
        )
        print(
            f"    of which mean(Rp1, 30)    {mw * 1e3:7.1f} ms {mc * 1e3:8.1f} ms   {mw / rw:5.2f} x"
            "   (30 additions per sample, oldest first)"
        )
    print(f"DH1 sweep, 50 x 20 grid (Tx3, Tp1), window {win.start}..{win.stop or args.samples}")
    print(f"  sweep (one pass)            {t_sweep:9.3f} s")
    print(f"  evaluate per grid point     {t_loop:9.1f} s    (timed on {len(pick)} points, scaled)")
    print(f"  speed-up                    {t_loop / t_sweep:9.0f} x   (target >= 100)")


def bench_cusum(args) -> None:
    """Part 3: the CUSUM hypothesis, evaluation against the read floor and its one-pass sweep."""
    rng = np.random.default_rng(2026)
    shape = (args.runs, args.samples)
    data = {"Rx1": rng.normal(0.0, 0.05, shape)}
    hyp = load_hyp(ROOT / "hypotheses" / "cusum_f1.hyp").compile()
    th = {"Tc": 18.0}
    small = {k: v[:2, :200] for k, v in data.items()}
    hyp.evaluate(small, th)  # JIT / cache load outside the timings
    grid = {"Tc": np.linspace(2.0, 100.0, 50)}
    win = slice(6000, 12000) if args.samples >= 12_000 else slice(args.samples // 2, None)
    hyp.sweep(small, grid, window=slice(100, 200))
    pool = ThreadPoolExecutor(max_workers=args.threads) if args.threads > 1 else None
    part = {}
    for nt in sorted({1, args.threads}):
        fns = [read_floor(data, nt, pool), lambda nt=nt: hyp.evaluate(data, th, threads=nt)]
        part[nt] = best_wall_cpu(fns, args.repeats)
    if pool is not None:
        pool.shutdown()
    t_sweep = best_of(lambda: hyp.sweep(data, grid, window=win, threads=1), args.repeats)

    def loop() -> None:
        for t in grid["Tc"]:
            holds, defined = hyp.evaluate3(data, {"Tc": float(t)}, threads=1)
            h = holds[:, win]
            h.sum(axis=1), defined[:, win].sum(axis=1)
            np.where(h.any(axis=1), h.argmax(axis=1), -1)

    t_loop = best_of(loop, 1)
    sw = hyp.sweep(data, grid, window=win)  # the sweep equals the loop
    for i in (0, 10, 25, 49):
        holds = hyp.evaluate(data, {"Tc": float(grid["Tc"][i])})
        assert np.array_equal(sw.alarms[:, i], holds[:, win].sum(axis=1))
    mb = sum(v.nbytes for v in data.values()) / 1e6
    print(
        f"machine: {platform.machine()} {platform.processor() or ''} "
        f"{os.cpu_count()} cores, Python {platform.python_version()}, numpy {np.__version__}"
    )
    print(f"CUSUM_F1 ({hyp.expression}) on {args.runs} runs x {args.samples} samples ({mb:.0f} MB)")
    print("                                    wall         CPU   wall / read wall")
    for nt, ((rw, rc), (ew, ec)) in part.items():
        print(f" {nt} thread(s):")
        print(f"  read inputs once (sum)      {rw * 1e3:7.1f} ms {rc * 1e3:8.1f} ms")
        print(
            f"  evaluate                    {ew * 1e3:7.1f} ms {ec * 1e3:8.1f} ms   {ew / rw:5.2f} x"
            "   (target <= 5)"
        )
    print(f"CUSUM_F1 sweep, 50 values of Tc, window {win.start}..{win.stop or args.samples}")
    print(f"  sweep (one pass, CPU)       {t_sweep:9.3f} s")
    print(f"  evaluate per grid point     {t_loop:9.3f} s    (all 50 points)")
    print(f"  speed-up                    {t_loop / t_sweep:9.1f} x   (target >= 100)")


if __name__ == "__main__":
    main()
