"""Write ``dekf_reference.npz``: E1-E3 residuals of the dual-EKF engine as it stood before the
one-engine refactor (main at d409b93), the bytes ``test_dekf_reference.py`` holds every later
engine to.

For each fault case (NF and F1, F2, F3, F5 at their Table 1 largest magnitudes) and each of E1,
E2, E3, the estimator runs on the default scenario's first 1 (single run: the scalar kernel),
3 and 11 runs (the lane kernel, padded last groups) over the whole 12 s. Stored per combination:
the SHA-256 of the residual array's float64 bytes (every sample) and every 97th sample (a prime
stride: a view of the numbers for a failing test, and the onset at 6 s is inside it).

    python tests/estimators/data/make_dekf_reference.py   # only on the reference engine
"""

from __future__ import annotations

import hashlib
import pathlib

import numpy as np

from ehafdi.estimators.dekf import E1, E2, E3
from ehafdi.plant import simulate
from ehafdi.scenario import FAULTS, NF, FaultCase, Scenario

CASES = ("NF", "F1", "F2", "F3", "F5")
RUN_SETS = (1, 3, 11)
STRIDE = 97
OUT = pathlib.Path(__file__).with_name("dekf_reference.npz")


def case_of(code: str) -> FaultCase:
    return NF if code == "NF" else FaultCase(code, FAULTS[code].largest)


def residuals(sim, cls, runs: int) -> np.ndarray:
    """``cls``'s residual values on the first ``runs`` runs of ``sim``, float64 (runs, r, N)."""
    m = sim.measurements
    sub = type(m)(m.names, np.ascontiguousarray(m.values[:runs]), m.dt, m.t0)
    return np.ascontiguousarray(cls(Scenario()).run(sub).values, dtype=np.float64)


def digest(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a, dtype=np.float64).tobytes()).hexdigest()


def main() -> None:
    out: dict[str, np.ndarray] = {}
    sc = Scenario()
    for code in CASES:
        sim = simulate(sc, case_of(code), runs=max(RUN_SETS))
        for cls in (E1, E2, E3):
            for runs in RUN_SETS:
                v = residuals(sim, cls, runs)
                key = f"{cls.name}_{code}_{runs}"
                out[key + "_sha256"] = np.array(digest(v))
                out[key + "_every97"] = v[:, :, ::STRIDE].copy()
                print(key, v.shape, digest(v)[:16])
    np.savez_compressed(OUT, **out)
    print(OUT, OUT.stat().st_size, "bytes")


if __name__ == "__main__":
    main()
