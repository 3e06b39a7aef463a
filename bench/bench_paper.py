"""Benchmark ``ehafdi paper``: cold (empty bank, empty numba cache) and warm wall time, with where
the time goes (the report's own per-stage timings, and the figures and files written after).

Every figure comes from the real command line in a subprocess, so start-up, imports and numba
compilation count. CPU seconds of the process tree are printed beside wall seconds, and the load
average before and after: on a shared machine the wall time grows with the load, the CPU time
much less.

The bank's key holds a hash of the package source in a development (editable) install, so an
edit anywhere in ``ehafdi/`` between two runs empties it. ``--snapshot`` runs a frozen copy of
the package instead (``ehafdi/`` and ``hypotheses/`` copied to a temporary folder, no
``pyproject.toml`` beside them: keyed like an installed wheel, by version), so the warm runs read
what the cold run wrote whatever happens to the checkout meanwhile, and ``--cache DIR`` may be
reused by a later snapshot of other code with the same estimators.

``--peer REV`` also runs a snapshot of git revision ``REV`` (``git archive``) warm on the same
bank, alternating with this code, and prints the ratio of CPU seconds: the same machine, the same
minutes, so the ratio holds where the load makes the seconds themselves say little. With
``--skip-cold`` each side first runs once untimed (numba compiles a fresh snapshot's kernels).

Run:  python bench/bench_paper.py [--snapshot] [--runs 400] [--warm 2] [--skip-cold] [--jobs N]
          [--cache DIR] [--numba-cache DIR] [--peer REV]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run(args: list[str], env: dict[str, str], cwd: Path | None = None) -> tuple[float, float, dict]:
    """Wall seconds, CPU seconds (children, user + sys) and report.json of one command."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    cmd = [
        sys.executable,
        "-c",
        "import sys; from ehafdi.cli.app import main; sys.argv[0] = 'ehafdi'; main()",
        *args,
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=cwd)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise SystemExit(f"ehafdi {' '.join(args)} failed:\n{proc.stderr}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, json.loads(proc.stdout)


def line(what: str, wall: float, cpu: float, doc: dict) -> str:
    t = doc["meta"]["timings"]
    study = t.get("total_s", float("nan"))
    stages = ", ".join(f"{k} {v:.1f}" for k, v in t.items() if k != "total_s")
    c = doc["meta"].get("cpu_timings", {})
    cpu_stages = ", ".join(f"{k} {v:.1f}" for k, v in c.items() if k != "total_s")
    return (
        f"{what}: {wall:.1f} s wall, {cpu:.1f} s CPU; study {study:.1f} s "
        f"(stages: {stages}); figures + files {wall - study:.1f} s; "
        f"{doc['meta']['runs_computed']} case-runs computed\n"
        f"  study CPU of the main process {c.get('total_s', float('nan')):.1f} s "
        f"(stages: {cpu_stages}); the rest of the CPU: workers (bank, figures), start-up"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=None, help="runs per ROC case (default 400)")
    ap.add_argument("--warm", type=int, default=2, help="warm repetitions")
    ap.add_argument("--jobs", type=int, default=None, help="local workers (default: all)")
    ap.add_argument("--skip-cold", action="store_true", help="only warm runs (reuse --cache)")
    ap.add_argument("--cache", default=None, help="bank directory (default: a fresh one)")
    ap.add_argument(
        "--snapshot", action="store_true", help="run a frozen copy of the package (see above)"
    )
    ap.add_argument(
        "--numba-cache", default=None, help="NUMBA_CACHE_DIR (default: a fresh one per cold run)"
    )
    ap.add_argument("--peer", default=None, help="git revision to run beside (see above)")
    a = ap.parse_args()
    if a.peer and not (a.skip_cold and a.cache):
        raise SystemExit("--peer needs --skip-cold and --cache (a bank both sides can read)")
    isa = subprocess.run(
        "lscpu | grep -o 'avx512[a-z]*\\|avx2' | sort -u | tr '\\n' ' '",
        shell=True,
        capture_output=True,
        text=True,
    ).stdout.strip()
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, ISA "
        f"{isa or 'unknown'}, Python {platform.python_version()}; load {os.getloadavg()}"
    )
    with tempfile.TemporaryDirectory() as tmp:
        bank = a.cache or str(Path(tmp) / "bank")
        env = dict(os.environ)
        cwd = None
        if a.snapshot:
            snap = Path(tmp) / "snap"
            for d in ("ehafdi", "hypotheses"):
                shutil.copytree(ROOT / d, snap / d, ignore=shutil.ignore_patterns("__pycache__"))
            env["PYTHONPATH"] = str(snap)
            cwd = snap  # not the checkout: its ehafdi/ must not shadow the copy
            check = subprocess.run(
                [sys.executable, "-c", "import ehafdi.bank.bank as b; print(b.__file__, "
                 "b.source_hash())"],
                capture_output=True, text=True, env=env, cwd=cwd, check=True,
            ).stdout.split()  # fmt: skip
            print(f"snapshot: {check[0]} (source hash {check[1]}: keyed by version)")
        if a.numba_cache:
            env["NUMBA_CACHE_DIR"] = a.numba_cache
        elif not a.skip_cold:
            env["NUMBA_CACHE_DIR"] = str(Path(tmp) / "numba")  # every kernel compiled
        base = ["paper", "--json", "--cache-dir", bank]
        if a.runs is not None:
            base += ["--runs", str(a.runs)]
        if a.jobs is not None:
            base += ["--jobs", str(a.jobs)]
        if not a.skip_cold:
            w, c, doc = run([*base, "--out", str(Path(tmp) / "cold")], env, cwd)
            print(line("cold (empty bank and numba caches)", w, c, doc), flush=True)
        sides = [("this code", env, cwd)]
        if a.peer:
            peer = Path(tmp) / "peer"
            peer.mkdir()
            tar = subprocess.run(
                ["git", "-C", str(ROOT), "archive", a.peer, "ehafdi", "hypotheses"],
                capture_output=True, check=True,
            ).stdout  # fmt: skip
            subprocess.run(["tar", "-x", "-C", str(peer)], input=tar, check=True)
            sides.insert(0, (f"peer {a.peer}", dict(env, PYTHONPATH=str(peer)), peer))
        if a.skip_cold:
            for _name, e, d in sides:  # untimed: numba compiles the snapshot's kernels
                run([*base, "--out", str(Path(tmp) / "prime")], e, d)
        cpus: dict[str, list[float]] = {name: [] for name, _, _ in sides}
        for i in range(a.warm):
            for name, e, d in sides:
                w, c, doc = run([*base, "--out", str(Path(tmp) / f"warm{i}")], e, d)
                cpus[name].append(c)
                print(line(f"warm {i + 1} ({name})", w, c, doc), flush=True)
        if a.peer:
            ours, theirs = cpus["this code"], cpus[f"peer {a.peer}"]
            print(
                f"CPU seconds, this code / peer {a.peer}: "
                + ", ".join(
                    f"{x:.1f} / {y:.1f} = {x / y:.2f}" for x, y in zip(ours, theirs, strict=True)
                )
            )
    print(f"load after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
