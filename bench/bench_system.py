"""Benchmark ``ehafdi evaluate`` and ``ehafdi design``: cold and warm wall time, CPU time, cases/s.

Every end-to-end figure comes from the real command line in a subprocess (start-up, imports and
numba compilation counted). *Cold* = a fresh bank directory and a fresh ``NUMBA_CACHE_DIR``;
*warm* = the same command again. CPU seconds of the process tree are printed beside wall seconds:
on a machine shared with other work the wall time grows, the CPU time much less. Where the time
goes: the study's own ``timings`` (bank vs evaluation), and the bank's share split into plant and
estimators by timing both, in this process, on one chunk of 8 runs (numba compiled first).

    python bench/bench_system.py                                  # paper.toml, 400 runs, all
    python bench/bench_system.py --runs 40 --skip-design          # fewer runs (say so!)
    python bench/bench_system.py --system hypotheses/systems/paper_abs.toml --skip-cold
    python bench/bench_system.py --bank DIR --runs 200 --skip-design   # warm on an existing bank
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAPER_HYPS = ["dh1.hyp", "dh2.hyp", "f3.hyp", "f5.hyp"]


def run(args: list[str], env: dict[str, str]) -> tuple[float, float, dict]:
    """Wall seconds, CPU seconds (children, user + sys) and the JSON output of one command."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    proc = subprocess.run(["ehafdi", *args], capture_output=True, text=True, env=env, cwd=ROOT)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise SystemExit(f"ehafdi {' '.join(args)} failed:\n{proc.stderr}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, json.loads(proc.stdout)


def split_bank_time() -> dict[str, float]:
    """CPU seconds per case-run of the plant and of E1-E3, on 8 runs (after a compile pass)."""
    from ehafdi.estimators.registry import load_registry
    from ehafdi.plant import simulate
    from ehafdi.scenario import FaultCase, Scenario

    sc = Scenario()
    reg = load_registry()
    ests = [reg.get(n)(sc) for n in ("E1", "E2", "E3")]
    case = FaultCase("F1", 0.11)
    sim = simulate(sc, case, runs=8)  # compile
    for e in ests:
        e.run(sim.measurements)
    t = time.process_time()
    sim = simulate(sc, case, runs=8)
    plant = (time.process_time() - t) / 8
    t = time.process_time()
    for e in ests:
        e.run(sim.measurements)
    est = (time.process_time() - t) / 8
    return {"plant_cpu_s_per_run": plant, "estimators_cpu_s_per_run": est}


def profile_chunk(n_runs: int = 8) -> dict[str, float]:
    """One bank chunk of NF + the 25 Table 1 cases with E1-E3, in this process (compiled first).

    CPU seconds of (a) the tasks as the bank grouped them before (one per plant simulation: NF
    with the sensor biases, then each F4 and F5 case alone) and (b) one task for every case (the
    plant's and the filters' pre-onset prefix once), the plant alone both ways, and writing the
    chunks to a bank store; the bits of (a) and (b) are compared.
    """
    import numpy as np

    from ehafdi.bank import DEFAULT_STORAGE, effective_case
    from ehafdi.bank.bank import DEFAULT_SAMPLE_CHUNK
    from ehafdi.bank.compute import compute_chunks
    from ehafdi.bank.store import Layout, ZarrStore
    from ehafdi.estimators.registry import load_registry
    from ehafdi.plant import simulate, simulate_branches
    from ehafdi.plant.sensors import plant_case
    from ehafdi.scenario import NF, Scenario
    from ehafdi.study.evaluate import table1_cases

    sc = Scenario()
    reg = load_registry()
    ests = [reg.get(n)(sc) for n in ("E1", "E2", "E3")]
    runs = tuple(range(10_000, 10_000 + n_runs))
    parts: dict = {}
    for case in (NF, *table1_cases()):
        for e in ests:  # as the bank asks: an estimator blind to the fault reuses NF's entry
            parts.setdefault(effective_case(case, e), []).append(e)
    parts = {c: tuple(dict.fromkeys(es)) for c, es in parts.items()}
    groups: dict = {}
    for c, es in parts.items():
        groups.setdefault(plant_case(c), []).append((c, es))
    plants = list(groups)
    compute_chunks(sc, runs[:1], ((NF, tuple(ests)),))  # compile or load numba's kernels
    t = time.process_time()
    old = {}
    for group in groups.values():
        for (c, _), res in zip(group, compute_chunks(sc, runs, tuple(group)), strict=True):
            old[c] = res
    t_old = time.process_time() - t
    t = time.process_time()
    new = dict(zip(parts, compute_chunks(sc, runs, tuple(parts.items())), strict=True))
    t_new = time.process_time() - t
    for c in parts:
        for (_, a, _, _), (_, b, _, _) in zip(old[c], new[c], strict=True):
            if not np.array_equal(a.view(np.uint64), b.view(np.uint64)):
                raise SystemExit(f"profile_chunk: {c.label}: one task and separate tasks differ")
    t = time.process_time()
    for c in plants:
        simulate(sc, c, runs=runs)
    p_old = time.process_time() - t
    t = time.process_time()
    simulate_branches(sc, plants, runs=runs)
    p_new = time.process_time() - t
    with tempfile.TemporaryDirectory() as tmp:
        # the bank's own store and storage dtype (NF-prefix sharing left out: an upper bound)
        store = ZarrStore(Path(tmp))
        t0, t = time.perf_counter(), time.process_time()
        for c, res in new.items():
            for e, (names, values, dt, t0_) in zip(parts[c], res, strict=True):
                n = values.shape[2]
                lay = Layout(
                    tuple(names), tuple(e.unit_of(r) for r in names), n, dt, t0_,
                    DEFAULT_STORAGE, len(runs), min(DEFAULT_SAMPLE_CHUNK, n),
                )  # fmt: skip
                entry = store.create_entry(f"{c.label}-{e.name}", lay, {})
                chunk = runs[0] // len(runs)
                entry.write(chunk, np.ascontiguousarray(values, dtype=DEFAULT_STORAGE), runs)
        w_cpu, w_wall = time.process_time() - t, time.perf_counter() - t0
        nbytes = sum(v.nbytes for res in new.values() for _, v, _, _ in res)
    case_runs = (1 + len(table1_cases())) * n_runs
    return {
        "case_runs": case_runs,
        "entries": sum(len(es) for es in parts.values()),
        "separate_tasks_cpu_s": t_old,
        "one_task_cpu_s": t_new,
        "plant_separate_cpu_s": p_old,
        "plant_branched_cpu_s": p_new,
        "plant_sims": len(plants),
        "write_cpu_s": w_cpu,
        "write_wall_s": w_wall,
        "write_bytes": nbytes,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--system", default="hypotheses/systems/paper.toml")
    ap.add_argument("--runs", type=int, default=400, help="runs per case (default 400)")
    ap.add_argument("--jobs", type=int, default=None)
    ap.add_argument("--warm", type=int, default=3, help="warm repetitions")
    ap.add_argument("--skip-cold", action="store_true")
    ap.add_argument("--skip-design", action="store_true")
    ap.add_argument("--skip-split", action="store_true")
    ap.add_argument("--skip-profile", action="store_true", help="skip the one-chunk profile")
    ap.add_argument("--only-profile", action="store_true", help="only the one-chunk profile")
    ap.add_argument(
        "--bank", default=None, help="reuse this bank directory for the warm runs (no cold run)"
    )
    a = ap.parse_args()
    jobs = ["--jobs", str(a.jobs)] if a.jobs else []
    with open("/proc/loadavg") as fh:
        load = fh.read().split()[:3]
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"python {sys.version.split()[0]}, load average at start {' '.join(load)}"
    )
    if a.only_profile:
        a.skip_cold = a.skip_design = a.skip_split = True
        a.warm = 0
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ)
        env["NUMBA_CACHE_DIR"] = str(Path(tmp) / "numba")
        bank = a.bank or str(Path(tmp) / "bank")
        ev = ["evaluate", a.system, "--runs", str(a.runs), "--json", "--cache-dir", bank, *jobs]
        cases = None
        if not a.skip_cold and a.bank is None:
            wall, cpu, doc = run(ev, env)
            cases = len(doc["held_out"]["modes"])
            t = doc["timings"]
            print(
                f"evaluate cold: {wall:.1f} s wall, {cpu:.1f} s CPU, {cases} cases × {a.runs} "
                f"runs = {cases * a.runs} case-runs, {cases * a.runs / wall:.1f} case-runs/s; "
                f"bank {t['residuals']:.1f} s, evaluation {t['evaluation']:.1f} s"
            )
        for i in range(a.warm):
            wall, cpu, doc = run(ev, env)
            cases = len(doc["held_out"]["modes"])
            t = doc["timings"]
            print(
                f"evaluate warm {i + 1}: {wall:.1f} s wall, {cpu:.1f} s CPU, "
                f"{cases / wall:.2f} cases/s; bank read {t['residuals']:.1f} s, "
                f"evaluation {t['evaluation']:.1f} s"
            )
        if not a.skip_design:
            env["NUMBA_CACHE_DIR"] = str(Path(tmp) / "numba-design")
            dbank = str(Path(tmp) / "bank-design")
            hyps = [x for h in PAPER_HYPS for x in ("--hyp", f"hypotheses/{h}")]
            de = ["design", *hyps, "--runs", str(a.runs), "--json", "--cache-dir", dbank, *jobs]
            for label in ("cold", "warm"):
                wall, cpu, doc = run(de, env)
                t = doc["timings"]
                print(
                    f"design --hyp (paper's four) {label}: {wall:.1f} s wall, {cpu:.1f} s CPU; "
                    f"ROC studies {t['roc']:.1f} s"
                )
    if not a.skip_profile:
        p = profile_chunk()
        n = p["case_runs"]
        est = p["one_task_cpu_s"] - p["plant_branched_cpu_s"]
        print(
            f"one bank chunk (8 runs × NF + 25 cases = {n} case-runs, E1-E3 where the case "
            f"needs them, {p['entries']} entries), in-process CPU:\n"
            f"  one task per plant simulation (before): {p['separate_tasks_cpu_s']:.2f} s "
            f"({1000 * p['separate_tasks_cpu_s'] / n:.1f} ms per case-run)\n"
            f"  one task, prefix shared (now):          {p['one_task_cpu_s']:.2f} s "
            f"({1000 * p['one_task_cpu_s'] / n:.1f} ms per case-run), ratio "
            f"{p['separate_tasks_cpu_s'] / p['one_task_cpu_s']:.2f}, same bits\n"
            f"  of which plant: {p['plant_branched_cpu_s']:.2f} s branched vs "
            f"{p['plant_separate_cpu_s']:.2f} s as {p['plant_sims']} simulations; estimators "
            f"{est:.2f} s\n"
            f"  writing the chunks: {p['write_cpu_s']:.2f} s CPU, {p['write_wall_s']:.2f} s wall "
            f"({p['write_bytes'] / 2**20:.0f} MiB)"
        )
    if not a.skip_split:
        s = split_bank_time()
        tot = s["plant_cpu_s_per_run"] + s["estimators_cpu_s_per_run"]
        print(
            f"bank compute per case-run (in-process, 8 runs): plant "
            f"{s['plant_cpu_s_per_run'] * 1000:.0f} ms CPU ({100 * s['plant_cpu_s_per_run'] / tot:.0f} %), "
            f"E1-E3 {s['estimators_cpu_s_per_run'] * 1000:.0f} ms CPU "
            f"({100 * s['estimators_cpu_s_per_run'] / tot:.0f} %)"
        )


if __name__ == "__main__":
    main()
