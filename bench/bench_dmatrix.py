"""Benchmark ``ehafdi dmatrix``: cold (empty bank cache, empty numba cache) and warm wall time,
runs per second, and scaling from 1 to 2 local worker processes.

Every figure comes from running the real command line in a subprocess (as a user would), so
process start-up, imports and numba compilation are all counted. CPU seconds of the process tree
are reported next to wall seconds: on a machine shared with other work the wall time grows, the
CPU time much less.

Run:  python bench/bench_dmatrix.py [--runs 20] [--scaling-runs 10] [--skip-cold]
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


def run(args: list[str], env: dict[str, str]) -> tuple[float, float, dict]:
    """Wall seconds, CPU seconds (children, user + sys) and the JSON output of one command."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    proc = subprocess.run(
        ["ehafdi", *args],
        capture_output=True,
        text=True,
        env=env,
    )
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise SystemExit(f"ehafdi {' '.join(args)} failed:\n{proc.stderr}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, json.loads(proc.stdout)


_COMPILE = """
import time
t = time.process_time()
from ehafdi.estimators.registry import load_registry
from ehafdi.plant import simulate
from ehafdi.scenario import NF, Scenario
sc = Scenario()
meas = simulate(sc, NF, runs=1).measurements
print(f"plant {time.process_time() - t:.1f}")
reg = load_registry()
for name in ("E1", "E2", "E3"):
    t = time.process_time()
    reg.get(name)(sc).run(meas)
    print(f"{name} {time.process_time() - t:.1f}")
"""


def compile_times(env: dict[str, str]) -> str:
    """CPU seconds of the first call (numba compilation + one run) of the plant and E1-E3."""
    out = subprocess.run(
        [sys.executable, "-c", _COMPILE], capture_output=True, text=True, env=env, check=True
    ).stdout.split()
    return ", ".join(f"{a} {b} s" for a, b in zip(out[::2], out[1::2], strict=True))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=None, help="runs per case (default: the CLI's)")
    ap.add_argument("--scaling-runs", type=int, default=10, help="runs per case, scaling test")
    ap.add_argument("--skip-cold", action="store_true", help="skip the cold/warm measurement")
    ap.add_argument("--save", type=Path, default=None, help="write the cold run's JSON here")
    ap.add_argument(
        "--snapshot",
        action="store_true",
        help="run a copy of the package (edits to a shared checkout then cannot change the "
        "source hash, and so the cache key, between the cold and the warm run)",
    )
    opts = ap.parse_args()
    venv_bin = str(Path(sys.executable).parent)
    env = dict(os.environ, PATH=venv_bin + os.pathsep + os.environ.get("PATH", ""))
    load = os.getloadavg()
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"python {platform.python_version()}, load average at start {load[0]:.1f}")  # fmt: skip
    runs = ["--runs", str(opts.runs)] if opts.runs else []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if opts.snapshot:
            import shutil

            root = Path(__file__).resolve().parents[1]
            shutil.copytree(root / "ehafdi", tmp / "snap" / "ehafdi",
                            ignore=shutil.ignore_patterns("__pycache__"))  # fmt: skip
            shutil.copy(root / "pyproject.toml", tmp / "snap" / "pyproject.toml")
            env["PYTHONPATH"] = str(tmp / "snap")
        # numba compiles afresh into its own cache; the scaling runs below reuse it (warm)
        env["NUMBA_CACHE_DIR"] = str(tmp / "numba")
        cold_env = env
        if not opts.skip_cold:
            compile_env = dict(env, NUMBA_CACHE_DIR=str(tmp / "numba-compile"))
            print(
                f"first call, CPU (numba compile + 1 run, one process): {compile_times(compile_env)}"
            )
            args = ["dmatrix", "--json", "--jobs", "2", "--cache-dir", str(tmp / "bank"), *runs]
            w, c, doc = run(args, cold_env)
            if opts.save:
                opts.save.write_text(json.dumps(doc, indent=1))
            n = doc["timings"]["runs_computed"]
            print(f"cold  (2 workers, numba compile included): {w:7.1f} s wall, {c:7.1f} s CPU, "
                  f"{int(n)} case-runs computed, {n / w:.2f} runs/s")  # fmt: skip
            w2, c2, doc2 = run(args, cold_env)
            assert doc2["timings"]["runs_computed"] == 0
            print(f"warm  (cache hit):                          {w2:7.1f} s wall, {c2:7.1f} s CPU")
            print(f"runs per case {doc['runs']}; agreement checked by tests/cli/test_dmatrix.py")
        # scaling: warm numba cache (after the cold run), empty bank caches
        rates = {}
        for jobs in (1, 2):
            args = ["dmatrix", "--json", "--jobs", str(jobs), "--runs", str(opts.scaling_runs),
                    "--cache-dir", str(tmp / f"bank-scaling-{jobs}")]  # fmt: skip
            w, c, doc = run(args, env)
            n = doc["timings"]["runs_computed"]
            rates[jobs] = n / doc["timings"]["build_s"]
            print(f"scaling {jobs} worker(s): {w:7.1f} s wall, {c:7.1f} s CPU, build "
                  f"{doc['timings']['build_s']:.1f} s, {rates[jobs]:.2f} runs/s")  # fmt: skip
        print(f"speed-up 1 -> 2 workers: {rates[2] / rates[1]:.2f}x")


if __name__ == "__main__":
    main()
