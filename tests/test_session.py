"""ehafdi.Session: one composition root; studies read their runs through its bank; errors name
parameters; one progress protocol."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from ehafdi import ConfigError, Session
from ehafdi.plant import simulate
from ehafdi.scenario import NF, FaultCase, FaultTiming, MonteCarloSpec, Scenario, TimingSpec

SC = Scenario(
    timing=TimingSpec(dt=1e-4, t_end=1.2, steady_start=0.8),
    faults=FaultTiming(onset=0.4, full=0.6),
    monte_carlo=MonteCarloSpec(seed=5),
)


@pytest.fixture
def session(tmp_path):
    seen: list[tuple[str, int, int]] = []
    s = Session(SC, cache_dir=tmp_path / "bank", jobs=1, progress=lambda *a: seen.append(a))
    s.seen = seen  # type: ignore[attr-defined]
    return s


def test_residuals_are_read_through_the_bank_and_equal_running_the_estimators(session):
    study = session.residuals("F2=5", runs=[3, 1])
    assert session.bank.last_runs_computed > 0
    # independent: the plant and the estimators run directly, without the bank
    ests = session.estimators()
    for case, got in ((FaultCase("F2", 5.0), study.fault), (NF, study.nominal)):
        meas = simulate(SC, case, [3, 1]).measurements
        want = np.concatenate([e.run(meas).values for e in ests], axis=1)
        # as the bank stores them (float32 by default: each value rounded once, widened back)
        want = want.astype(session.bank.storage).astype(np.float64)
        np.testing.assert_array_equal(got.values, want)
    again = session.residuals("F2=5", runs=[3, 1])
    assert session.bank.last_runs_computed == 0  # cached, like every other study
    np.testing.assert_array_equal(again.fault.values, study.fault.values)


def test_one_progress_protocol_through_bank_and_study(session):
    session.residuals("F1=0.09", runs=2)
    stages = [s for s, _, _ in session.seen]
    assert stages[0] == "residuals" and stages[-1] == "done"
    res = [(d, t) for s, d, t in session.seen if s == "residuals"]
    assert res[0][0] == 0 and res[-1][0] == res[-1][1] > 0  # 0 .. total case-runs
    assert all(b[0] >= a[0] for a, b in itertools.pairwise(res))


def test_seed_and_scenario_variants_share_the_bank(session):
    other = session.with_seed(9)
    assert other.scenario.monte_carlo.seed == 9 and other.bank is session.bank
    assert session.with_seed(None) is session
    sim = session.simulate("F1=0.09", runs=1, seed=9)
    assert sim.measurements.values.shape[0] == 1


@pytest.mark.parametrize(
    "call, param",
    [
        (lambda s: s.dmatrix(runs=1), "runs"),
        (lambda s: s.dmatrix(faults=["NF"]), "faults"),
        (lambda s: s.residuals("F1=0.09", runs=0), "runs"),
        (lambda s: s.roc("hypotheses/dh1.hyp", runs=1), "runs"),
        (lambda s: s.roc("hypotheses/dh1.hyp", faults=["F2=1"]), "faults"),
        (lambda s: s.roc("hypotheses/dh1.hyp", window=(5.0, 9.0)), "window"),
        (lambda s: s.roc("hypotheses/dh1.hyp", sweeps={"Tq": (1.0,)}), "sweeps"),
        (lambda s: s.roc("hypotheses/dh1.hyp", bogus=1), "bogus"),
        (lambda s: s.residual_roc("Rx3", []), "faults"),
        (lambda s: s.with_seed(-1), "seed"),
    ],
)
def test_library_errors_name_the_parameter_not_a_flag(session, call, param, monkeypatch):
    monkeypatch.chdir(__import__("pathlib").Path(__file__).resolve().parents[1])
    with pytest.raises(ConfigError) as exc:
        call(session)
    assert exc.value.param == param and str(exc.value).startswith(param)
    assert "--" not in str(exc.value)
    assert session.bank.last_runs_computed == 0  # validated before any work


def test_the_cli_maps_a_parameter_to_its_flag():
    from ehafdi.cli._common import PARAM_FLAGS

    err = ConfigError("runs 1: expected an integer >= 2", param="runs")
    assert str(err.for_option(PARAM_FLAGS["runs"])) == "--runs 1: expected an integer >= 2"
    assert PARAM_FLAGS["sweeps"] == "--sweep" and PARAM_FLAGS["faults"] == "--fault"


def test_executor_options_exclude_each_other():
    with pytest.raises(ConfigError, match="jobs and scheduler"):
        Session(jobs=2, scheduler="tcp://127.0.0.1:1")
    with pytest.raises(ConfigError, match="jobs 0"):
        Session(jobs=0)
    assert not Session(jobs=1).parallel and Session(jobs=2).parallel
