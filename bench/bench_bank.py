"""The residual bank's disk and time: the Zarr store (this tree) against the old chunk store (main).

Each version runs from a frozen copy of its package (``--old`` and ``--new``: folders holding
``ehafdi/`` and ``pyproject.toml``; ``--snapshot`` makes them, from ``git archive`` of
``--old-ref`` in ``--repo`` and of this tree's HEAD), so the bank keys stay put and a test
session's edits cannot change them. Every figure is the real CLI in a subprocess
(``python -c 'from ehafdi.cli.app import main; main()' ...``), start-up and imports included;
CPU is the children's user + system time (``resource.getrusage``), which the other load of a
shared machine inflates less than wall time.

Parts:

- ``study`` (default): ``dmatrix --json`` then ``roc --hyp hypotheses/dh1.hyp --json`` on an
  empty cache (numba compiled beforehand by a 2-run D-matrix in another cache): wall, CPU and
  the cache's size on disk; then warm ``roc --hyp hypotheses/dh1.hyp --json`` ``--warm N``
  times, the two versions alternated. The ``--json`` outputs of the two versions are compared
  (less timings): identical, or only continuous statistics moved (float32 storage).
- ``paper`` (``--paper``): the paper study as seven commands (``PAPER``) on an empty cache,
  each version in ``--versions``: disk after each command.
- ``write`` (``--write``): this tree only, in this process: the CPU time per chunk file of the
  store's own writer (``Entry.write``) against Zarr's array assignment of the same values into
  the same arrays, on float32 residual-like data (``--write-entries`` entries × 2 chunks ×
  4 residuals × 4 time blocks); the files of the two are compared byte for byte.

Rerun: ``python bench/bench_bank.py --snapshot`` (add ``--paper``; ``--versions new`` for one).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ENTRY = "from ehafdi.cli.app import main; main()"
HYP = ROOT / "hypotheses"
DH1 = ["roc", "--hyp", str(HYP / "dh1.hyp"), "--json"]
PAPER = [
    ["dmatrix", "--json"],
    DH1,
    ["roc", "--hyp", str(HYP / "dh1.hyp"), "--fault", "F1=0.09", "--fas", "NF", "--fas",
     "F2=5", "--json"],
    ["roc", "--hyp", str(HYP / "dh2.hyp"), "--json"],
    ["roc", "--hyp", str(HYP / "dh2_abs.hyp"), "--json"],
    ["roc", "--residual", "Rx3", "--fault", "F1=0.03,0.05,0.07,0.09,0.11", "--json"],
    ["roc", "--residual", "Rx1", "--fault", "F1=0.03,0.05,0.07,0.09,0.11", "--json"],
]  # fmt: skip


def snapshot(repo: Path, ref: str | None, dest: Path) -> Path:
    """``ehafdi/`` and ``pyproject.toml`` of ``ref`` (``None``: HEAD of ``repo``) in ``dest``."""
    dest.mkdir(parents=True, exist_ok=True)
    archive = subprocess.run(
        ["git", "-C", str(repo), "archive", ref or "HEAD", "ehafdi", "pyproject.toml"],
        check=True, capture_output=True,
    ).stdout  # fmt: skip
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
    return dest


def run(version: Path, args: list[str], cache: Path, env: dict[str, str]) -> dict:
    """One CLI command of ``version``: wall, CPU, stdout (a failure ends the benchmark)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    r = subprocess.run(
        [sys.executable, "-c", ENTRY, *args, "--cache-dir", str(cache)],
        # run outside this tree: with -c, the current folder is first on sys.path
        capture_output=True, text=True, cwd=version,
        env={**env, "PYTHONPATH": str(version)},
    )  # fmt: skip
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if r.returncode != 0:
        sys.exit(f"{version.name} {' '.join(args)}: exit {r.returncode}\n{r.stderr[-2000:]}")
    return {"wall": wall, "cpu": cpu, "out": r.stdout}


def du(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file()) if path.exists() else 0


def leaves(doc, path=""):
    if isinstance(doc, dict):
        for k, v in doc.items():
            if k != "timings":
                yield from leaves(v, f"{path}.{k}")
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from leaves(v, f"{path}[{i}]")
    else:
        yield path, doc


def compare(a: str, b: str) -> str:
    """How two ``--json`` outputs differ (less timings)."""
    la, lb = dict(leaves(json.loads(a))), dict(leaves(json.loads(b)))
    if la.keys() != lb.keys():
        return "different fields"
    diff = [(k, la[k], lb[k]) for k in la if la[k] != lb[k]]
    if not diff:
        return f"identical ({len(la)} values)"
    nums = [abs(x - y) for _, x, y in diff if isinstance(x, float) and isinstance(y, float)]
    kinds = sorted({k.split("[")[0].split(".")[-1] for k, _, _ in diff})
    return (
        f"{len(diff)} of {len(la)} values differ, largest |Δ| {max(nums, default=0):.2e}, in "
        f"{', '.join(kinds)}"
    )


def write_part(n_entries: int) -> None:
    """CPU per chunk file: Entry.write against Zarr's ``array[...] = values`` (same bytes)."""
    import numpy as np
    import zarr

    from ehafdi.bank.store import Layout, ZarrStore

    lay = Layout(("a", "b", "c", "d"), ("V",) * 4, 12000, 1e-3, 0.0, "float32", 8, 3000)
    rng = np.random.default_rng(0)
    # residual-like: a slow component plus noise, float32
    t = np.linspace(0.0, 12.0, 12000)
    vals = [
        (1e-3 * np.sin(t * (i + 1)) + 1e-4 * rng.standard_normal((8, 4, 12000))).astype("f4")
        for i in range(n_entries)
    ]
    n_files = n_entries * 2 * 4 * 4
    with tempfile.TemporaryDirectory() as tmp:
        ours, theirs = ZarrStore(Path(tmp) / "ours"), ZarrStore(Path(tmp) / "zarr")
        e_ours = [ours.create_entry(f"k{i}", lay, {}) for i in range(n_entries)]
        for i in range(n_entries):
            theirs.create_entry(f"k{i}", lay, {})
        groups = [zarr.open_group(theirs.zstore, path=f"k{i}", mode="r+") for i in range(n_entries)]
        c0 = time.process_time()
        for i, e in enumerate(e_ours):
            e.write(0, vals[i], range(8)).write(1, vals[i], range(8, 16))
        mine = time.process_time() - c0
        c0 = time.process_time()
        for i, g in enumerate(groups):
            g["residuals"].resize((16, 4, 12000))
            g["run"].resize((16,))
            g["residuals"][0:16] = np.concatenate([vals[i], vals[i]])
            g["run"][0:16] = np.arange(16)
        zt = time.process_time() - c0

        def files(store: ZarrStore) -> dict[str, bytes]:
            base = Path(store.base)
            return {
                str(p.relative_to(base)): p.read_bytes()
                for p in sorted(base.rglob("*"))
                if p.is_file() and "/residuals/c/" in str(p)
            }

        same = files(ours) == files(theirs)
    print(
        f"write: {n_files} chunk files of 96 KiB; Entry.write {1e3 * mine / n_files:.2f} ms CPU "
        f"a file, Zarr's assignment {1e3 * zt / n_files:.2f} ms ({zt / mine:.1f}x); "
        f"files {'identical' if same else 'DIFFER'}"
    )


def mb(n: int) -> str:
    return f"{n / 1e6:.0f} MB"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--snapshot", action="store_true", help="make --old and --new from git")
    ap.add_argument("--repo", type=Path, default=Path("/work/main"), help="the old version's repo")
    ap.add_argument("--old-ref", default="main")
    ap.add_argument("--old", type=Path, help="a frozen copy of the old version")
    ap.add_argument("--new", type=Path, help="a frozen copy of this version")
    ap.add_argument("--versions", default="old,new", help="which versions run (old,new)")
    ap.add_argument("--warm", type=int, default=3, help="warm DH1 repetitions per version")
    ap.add_argument("--paper", action="store_true", help="the seven-command paper study")
    ap.add_argument("--work", type=Path, help="where caches go (default: a temporary folder)")
    ap.add_argument("--write", action="store_true", help="only the in-process write part")
    ap.add_argument("--write-entries", type=int, default=40)
    a = ap.parse_args()
    if a.write:
        write_part(a.write_entries)
        return
    work = a.work or Path(tempfile.mkdtemp(prefix="bench-bank-"))
    if a.snapshot:
        a.old = a.old or snapshot(a.repo, a.old_ref, work / "old")
        a.new = a.new or snapshot(ROOT, None, work / "new")
    versions = {"old": a.old, "new": a.new}
    names = [v for v in a.versions.split(",") if v]
    if any(versions[v] is None for v in names):
        sys.exit("give --old and --new (frozen copies) or --snapshot")
    env = {k: v for k, v in os.environ.items() if not k.startswith("EHAFDI_")}
    print(f"load average {os.getloadavg()[0]:.1f} at the start; work {work}", flush=True)
    for v in names:  # numba compiled for both, outside the timed builds
        run(versions[v], ["dmatrix", "--runs", "2", "--json"], work / f"compile-{v}", env)
    if not a.paper:
        outs: dict[str, dict[str, str]] = {}
        for v in names:
            cache = work / f"study-{v}"
            shutil.rmtree(cache, ignore_errors=True)
            dm = run(versions[v], ["dmatrix", "--json"], cache, env)
            roc = run(versions[v], DH1, cache, env)
            outs[v] = {"dm": dm["out"], "roc": roc["out"]}
            print(
                f"{v}: cold dmatrix {dm['wall']:.1f} s wall {dm['cpu']:.1f} s CPU, "
                f"roc DH1 {roc['wall']:.1f} s wall {roc['cpu']:.1f} s CPU; "
                f"cache {mb(du(cache))}",
                flush=True,
            )
        warm: dict[str, list[tuple[float, float]]] = {v: [] for v in names}
        for _ in range(a.warm):
            for v in names:
                r = run(versions[v], DH1, work / f"study-{v}", env)
                warm[v].append((r["wall"], r["cpu"]))
        for v in names:
            w = ", ".join(f"{x:.2f}" for x, _ in warm[v])
            c = ", ".join(f"{y:.2f}" for _, y in warm[v])
            print(f"{v}: warm roc DH1 wall {w} s; CPU {c} s")
        if set(names) == {"old", "new"}:
            for what in ("dm", "roc"):
                print(f"{what} --json old vs new: {compare(outs['old'][what], outs['new'][what])}")
    else:
        for v in names:
            cache = work / f"paper-{v}"
            shutil.rmtree(cache, ignore_errors=True)
            total_cpu = 0.0
            for cmd in PAPER:
                r = run(versions[v], cmd, cache, env)
                total_cpu += r["cpu"]
                print(
                    f"{v}: {' '.join(cmd[:3])}{' ...' if len(cmd) > 3 else ''}: "
                    f"{r['wall']:.1f} s wall {r['cpu']:.1f} s CPU, cache {mb(du(cache))}",
                    flush=True,
                )
            print(f"{v}: paper study cache {mb(du(cache))}, {total_cpu:.0f} s CPU in all")
    print(f"load average {os.getloadavg()[0]:.1f} at the end")


if __name__ == "__main__":
    main()
