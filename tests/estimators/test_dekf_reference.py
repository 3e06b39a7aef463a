"""E1-E3 residuals are bit-identical to the dual-EKF engine as it stood before the one-engine
refactor (main at d409b93): the saved ``data/dekf_reference.npz`` (written by
``data/make_dekf_reference.py`` on that engine).

Five fault cases (NF; F1, F2, F3, F5 at their Table 1 largest magnitudes) on the default
scenario, the whole 12 s, and 1 (the scalar kernel), 3 and 11 runs (the lane kernel with a
padded last group; 11 is not a multiple of 8). Every sample's float64 bytes are compared
through their SHA-256; the stored every-97th samples show where a failure starts.
"""

from __future__ import annotations

import importlib.util
import pathlib

import numpy as np
import pytest

from ehafdi.estimators.dekf import E1, E2, E3
from ehafdi.plant import simulate
from ehafdi.scenario import Scenario

DATA = pathlib.Path(__file__).with_name("data")
_spec = importlib.util.spec_from_file_location("make_ref", DATA / "make_dekf_reference.py")
make_ref = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(make_ref)


@pytest.fixture(scope="module")
def ref():
    with np.load(DATA / "dekf_reference.npz") as z:
        return {k: z[k] for k in z.files}


@pytest.fixture(scope="module")
def sims():
    sc = Scenario()
    return {
        c: simulate(sc, make_ref.case_of(c), runs=max(make_ref.RUN_SETS)) for c in make_ref.CASES
    }


@pytest.mark.parametrize("case", make_ref.CASES)
@pytest.mark.parametrize("cls", [E1, E2, E3])
def test_residuals_are_the_saved_bits(ref, sims, cls, case):
    for runs in make_ref.RUN_SETS:
        key = f"{cls.name}_{case}_{runs}"
        got = make_ref.residuals(sims[case], cls, runs)
        sub = got[:, :, :: make_ref.STRIDE]
        want = ref[key + "_every97"]
        assert sub.shape == want.shape, key
        bad = np.argwhere(sub.view(np.uint64) != want.view(np.uint64))
        assert bad.size == 0, f"{key}: first differing (run, residual, sample/97) {bad[0]}"
        assert make_ref.digest(got) == str(ref[key + "_sha256"]), key
