"""Benchmark of ``ehafdi roc``, side by side in one process.

1. The grid evaluation alone: DH1's one-pass sweep over its whole .hyp grid on R runs × 12 000
   samples (window [8 s, 12 s)), against (a) a loop calling ``Hypothesis.evaluate`` once per grid
   point on the samples the window needs (timed on a sample of grid points, extrapolated per
   point and stated so; both sides on every core) and (b) the time to read the residuals once
   from a warm residual bank (the floor any evaluation pays).
2. End to end: ``ehafdi roc --hyp hypotheses/dh1.hyp`` with its defaults, from a cold cache (a fresh
   bank directory and a fresh ``NUMBA_CACHE_DIR``: compilation included) and then three times
   warm, as subprocesses.

    python bench/bench_roc.py                     # both parts, 400 runs
    python bench/bench_roc.py --runs 100 --skip-cli
    python bench/bench_roc.py --skip-grid --jobs 2
    python bench/bench_roc.py --skip-grid --jobs 2 --storage float32   # the bank's float32 setting

Residuals for part 1 are synthetic white Gaussian (the sweep's cost does not depend on the values);
the bank read uses the real bank on the default scenario (built first if missing, not timed).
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
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _synthetic(runs: int, n: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        "Rx3": rng.standard_normal((runs, n)) * 0.05 + 0.02,
        "Rp1": rng.standard_normal((runs, n)) * 2.0,
        "B1": rng.standard_normal((runs, n)) * 89.0,
    }


def bench_grid(runs: int, loop_points: int, cache: str | None, jobs: int | None) -> dict:
    from ehafdi.hypotheses import load_hyp

    hf = load_hyp(ROOT / "hypotheses" / "dh1.hyp")
    hyp = hf.compile(["Rx1", "Rp1", "K1", "B1", "Rx2", "Rp2", "K2", "B2", "Rx3", "K3"])
    grid = {k: np.asarray(v, float) for k, v in hf.sweeps.items()}
    n_points = int(np.prod([len(v) for v in grid.values()]))
    data = _synthetic(runs, 12_000)
    win = slice(8000, 12000)
    hyp.sweep({k: v[:2] for k, v in data.items()}, grid, window=win, rate=1000.0)  # warm-up / JIT
    t_sweep = math.inf
    for _ in range(3):  # best of 3 (the loop's figure is a mean over its points)
        t0 = time.perf_counter()
        sw = hyp.sweep(data, grid, window=win, rate=1000.0)
        t_sweep = min(t_sweep, time.perf_counter() - t0)
    # the loop over grid points: evaluate + count, on `loop_points` points spread over the grid
    rng = np.random.default_rng(1)
    names = list(grid)
    idx = [tuple(int(rng.integers(len(grid[a]))) for a in names) for _ in range(loop_points)]
    # the loop evaluates what the sweep reads: the window and the warm-up samples before it
    # (decisions at k read samples k − warm-up … k only); both use every core (threads=None)
    lo = win.start - hyp.warmup(1000.0)
    part = {k: v[:, lo : win.stop] for k, v in data.items()}
    t0 = time.perf_counter()
    for ij in idx:
        th = {a: grid[a][i] for a, i in zip(names, ij, strict=True)}
        d = hyp.evaluate(part, th, rate=1000.0)[:, win.start - lo :]
        alarms = d.sum(axis=1)
        assert np.array_equal(alarms, sw.alarms[(slice(None), *ij)])
    t_loop_point = (time.perf_counter() - t0) / loop_points
    out = {
        "runs": runs,
        "grid_points": n_points,
        "sweep_s": t_sweep,
        "loop_s_per_point": t_loop_point,
        "loop_s_extrapolated": t_loop_point * n_points,
        "speedup": t_loop_point * n_points / t_sweep,
    }
    if cache is not None:
        from ehafdi.bank import ResidualBank, make_executor
        from ehafdi.estimators.registry import load_registry
        from ehafdi.scenario import FaultCase, Scenario

        sc = Scenario()
        reg = load_registry()
        ests = [c(sc) for c in reg.for_residuals(hyp.residuals)]
        bank = ResidualBank(cache)  # storage from $EHAFDI_BANK_STORAGE (set by --storage)
        ex = make_executor(jobs)
        try:
            bank.residuals(sc, FaultCase("F1", 0.09), runs, ests, executor=ex)  # build, untimed
        finally:
            ex.shutdown()
        from ehafdi.bank import Request

        case = FaultCase("F1", 0.09)
        bank.residuals(sc, case, runs, ests)  # once untimed: the files into the page cache
        t0 = time.perf_counter()
        sig = bank.residuals(sc, case, runs, ests)
        out["read_s"] = time.perf_counter() - t0
        # all residuals against only the hypothesis's (per-row CRCs: the other rows are skipped
        # unread), alternated 3 times each; the minimum of each is reported
        t_all, t_sub = [], []
        for _ in range(3):
            for sub, ts in ((None, t_all), (list(hyp.residuals), t_sub)):
                t0 = time.perf_counter()
                got = bank.residuals_many([Request(sc, case, runs, ests, residuals=sub)])
                ts.append(time.perf_counter() - t0)
                del got
        out["read_all_min_s"], out["read_subset_s"] = min(t_all), min(t_sub)
        out["subset"] = list(hyp.residuals)
        out["all"] = list(sig.names)
        data = {k: sig[k] for k in hyp.residuals}
        t0 = time.perf_counter()
        hyp.sweep(data, grid, window=win, rate=sig.rate)
        out["sweep_real_s"] = time.perf_counter() - t0
        out["sweep_over_read"] = out["sweep_real_s"] / out["read_s"]
    return out


def bench_cli(jobs: int | None, runs: int | None, warm_repeats: int = 3) -> dict:
    """Cold: an empty bank directory and an empty numba cache (every kernel compiled); then
    ``warm_repeats`` warm calls on both caches. Wall time and the child's CPU time."""
    import resource

    cache = tempfile.mkdtemp(prefix="ehafdi-bench-roc-")
    env = dict(os.environ, NUMBA_CACHE_DIR=tempfile.mkdtemp(prefix="ehafdi-bench-numba-"))
    cmd = [str(Path(sys.executable).with_name("ehafdi")), "roc", "--hyp", "hypotheses/dh1.hyp"]
    cmd += ["--cache-dir", cache, "--json"]
    if jobs is not None:
        cmd += ["--jobs", str(jobs)]
    if runs is not None:
        cmd += ["--runs", str(runs)]
    times: dict = {"warm_s": [], "cache": cache}
    for label in ["cold"] + ["warm"] * warm_repeats:
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, check=False, env=env)
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        if res.returncode != 0:
            raise SystemExit(f"ehafdi roc failed ({label}): {res.stderr.strip()}")
        if label == "cold":
            times["cold_s"] = wall
            times["cold_cpu_s"] = (after.ru_utime + after.ru_stime) - (
                before.ru_utime + before.ru_stime
            )
        else:
            times["warm_s"].append(wall)
    return times


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=400)
    ap.add_argument("--loop-points", type=int, default=10)
    ap.add_argument("--jobs", type=int, default=None)
    ap.add_argument(
        "--cache-dir", default=None, help="bank for the read-once floor (default: a temp dir)"
    )
    ap.add_argument("--skip-grid", action="store_true")
    ap.add_argument("--skip-cli", action="store_true")
    ap.add_argument("--skip-read", action="store_true", help="no real-bank read floor")
    ap.add_argument(
        "--storage", choices=("float64", "float32"), default=None, help="the bank's storage dtype"
    )
    args = ap.parse_args()
    if args.storage:  # read by every ResidualBank, here and in the ehafdi subprocesses
        os.environ["EHAFDI_BANK_STORAGE"] = args.storage
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"load average {os.getloadavg()[0]:.1f}, python {platform.python_version()}"
    )
    if not args.skip_grid:
        cache = (
            None if args.skip_read else (args.cache_dir or tempfile.mkdtemp(prefix="ehafdi-bench-"))
        )
        g = bench_grid(args.runs, args.loop_points, cache, args.jobs)
        print(
            f"DH1 grid ({g['grid_points']} points) on {g['runs']} runs × 12000 samples: one-pass "
            f"sweep {g['sweep_s']:.3f} s; loop of evaluate {g['loop_s_per_point']:.3f} s/point "
            f"(timed on {args.loop_points} points) → {g['loop_s_extrapolated']:.1f} s for the grid; "
            f"speed-up {g['speedup']:.0f}×"
        )
        if "read_s" in g:
            print(
                f"read {g['runs']} runs of E1+E3 residuals once from the warm bank: "
                f"{g['read_s']:.3f} s; sweep on them {g['sweep_real_s']:.3f} s = "
                f"{g['sweep_over_read']:.2f}× the read"
            )
            print(
                f"read only {' '.join(g['subset'])} of {' '.join(g['all'])}: "
                f"{g['read_subset_s']:.3f} s, all six {g['read_all_min_s']:.3f} s (min of 3 each, "
                f"alternated)"
            )
    if not args.skip_cli:
        c = bench_cli(args.jobs, None if args.runs == 400 else args.runs)
        print(
            f"ehafdi roc --hyp hypotheses/dh1.hyp (runs {args.runs}, jobs {args.jobs or 'all'}, "
            f"storage {os.environ.get('EHAFDI_BANK_STORAGE') or 'float64'}): "
            f"cold (empty bank and numba caches) {c['cold_s']:.1f} s wall, "
            f"{c['cold_cpu_s']:.1f} s CPU; warm "
            + ", ".join(f"{w:.2f}" for w in c["warm_s"])
            + f" s (cache {c['cache']}); load average now {os.getloadavg()[0]:.1f}"
        )


if __name__ == "__main__":
    main()
