"""The claims engine: every rule decides from the numbers, and a verdict flips with its evidence."""

from __future__ import annotations

import dataclasses

import pytest

from ehafdi.reports.paper_claims import (
    AllEqual,
    Claim,
    Exceeds,
    IsolatesGroup,
    PaperInInterval,
    PoorerThan,
    Quantity,
    ReachesRegion,
    Variant,
    Verdict,
)


def q(key, value, lo=None, hi=None, paper=None):
    return Quantity(key, key, value, lo, hi, paper)


def ev(*qs):
    return {x.key: x for x in qs}


def test_paper_in_interval_uses_the_widened_interval_edges():
    rule = PaperInInterval(("a",), spread=0.03)
    # our [0.10, 0.20] widened by 0.03 is [0.07, 0.23]: 0.23 is in, 0.2301 is out
    assert rule.check(ev(q("a", 0.15, 0.10, 0.20, paper=0.23))).holds
    assert not rule.check(ev(q("a", 0.15, 0.10, 0.20, paper=0.2301))).holds
    assert rule.check(ev(q("a", 0.15, 0.10, 0.20, paper=0.07))).holds
    assert not rule.check(ev(q("a", 0.15, 0.10, 0.20, paper=0.0699))).holds
    half = PaperInInterval(("a", "b"), min_fraction=0.5)
    two = ev(q("a", 0.1, 0.1, 0.1, paper=0.1), q("b", 0.1, 0.1, 0.1, paper=0.9))
    assert half.check(two).holds and not PaperInInterval(("a", "b")).check(two).holds
    assert half.check(two).numbers == {"inside": 1, "compared": 2, "spread": 0.03}


def test_reaches_region_on_estimates_and_on_bounds():
    cells = (("c", "pd", "pfa"),)
    e = ev(q("pd", 0.93, 0.89, 0.96), q("pfa", 0.08, 0.06, 0.11))
    assert ReachesRegion(cells).check(e).holds
    # on the bounds: P_D lower bound 0.89 < 0.9 fails
    assert not ReachesRegion(cells, on="bounds").check(e).holds
    # strict inequalities, as the paper's P_D > 0.9 and P_FA < 0.1
    assert not ReachesRegion(cells).check(ev(q("pd", 0.9), q("pfa", 0.05))).holds
    assert not ReachesRegion(cells).check(ev(q("pd", 0.95), q("pfa", 0.1))).holds


def test_exceeds_needs_every_pair():
    rule = Exceeds((("m1", "a1", "b1"), ("m2", "a2", "b2")))
    assert rule.check(ev(q("a1", 0.7), q("b1", 0.6), q("a2", 0.8), q("b2", 0.6))).holds
    assert not rule.check(ev(q("a1", 0.7), q("b1", 0.6), q("a2", 0.5), q("b2", 0.6))).holds


def test_all_equal_names_the_differing_cells():
    rule = AllEqual((("Rx1", "F2.Rx1", "F4.Rx1"), ("B2", "F2.B2", "F4.B2")))
    c = rule.check(ev(q("F2.Rx1", 0), q("F4.Rx1", 0), q("F2.B2", 1), q("F4.B2", 0)))
    assert not c.holds and "B2" in c.detail and "Rx1" not in c.detail


# the paper's Table 2 (columns of interest only) as evidence
TABLE2 = {
    "F1": {"Rx1": 1, "Rp1": 0, "B1": 0, "Rx2": 1, "Rp2": 1, "Rx3": 1},
    "F2": {"Rx1": 1, "Rp1": 1, "B1": 0, "Rx2": 1, "Rp2": 1, "Rx3": 1},
    "F3": {"Rx1": 0, "Rp1": 0, "B1": 0, "Rx2": 1, "Rp2": 1, "Rx3": 0},
    "F4": {"Rx1": 1, "Rp1": 1, "B1": 0, "Rx2": 1, "Rp2": 1, "Rx3": 1},
    "F5": {"Rx1": 0, "Rp1": 0, "B1": 1, "Rx2": 0, "Rp2": 0, "Rx3": 0},
}
FAULTS = tuple(TABLE2)


def dm_evidence(table):
    return {
        f"dm.{f}.{r}": q(f"dm.{f}.{r}", float(v))
        for f, row in table.items()
        for r, v in row.items()
    }


def test_isolates_group_on_the_papers_table2_and_when_rx1_drops_under_f2():
    f3 = IsolatesGroup((("Rx1", True), ("Rx2", False), ("Rp2", False)), ("F3",), FAULTS)
    assert f3.check(dm_evidence(TABLE2)).holds
    # F2 without Rx1 (our D-matrix): the paper's F3 rule fires under F2 too
    ours = {f: dict(row) for f, row in TABLE2.items()}
    ours["F2"]["Rx1"] = 0
    c = f3.check(dm_evidence(ours))
    assert not c.holds and "F2" in c.detail
    # a rule with no positive literal is true on NF's zero row
    assert (
        "NF" in IsolatesGroup((("Rx1", True),), ("F3",), FAULTS).check(dm_evidence(TABLE2)).detail
    )


def test_poorer_than_compares_best_youden_index():
    rule = PoorerThan((("a", "pa", "fa"),), (("b", "pb", "fb"),), "T6", "T5")
    e = ev(q("pa", 0.9), q("fa", 0.1), q("pb", 0.95), q("fb", 0.05))
    c = rule.check(e)
    assert c.holds and c.numbers == pytest.approx({"youden_T6": 0.8, "youden_T5": 0.9})
    e["pa"] = q("pa", 0.99)
    e["fa"] = q("fa", 0.01)
    assert not rule.check(e).holds


def test_a_claims_verdict_flips_when_its_evidence_changes():
    cells = (("Tx3 = 0.06", "pd", "pfa"),)
    claim = Claim(
        "C1",
        "DH1 reaches the region",
        "§4.3",
        "dh1",
        ReachesRegion(cells),
        ev(q("pd", 0.30, 0.29, 0.31), q("pfa", 0.05, 0.04, 0.06)),
        variants=(Variant("per run", ReachesRegion(cells), ev(q("pd", 0.97), q("pfa", 0.07))),),
    )
    assert claim.assess().verdict is Verdict.VARIANT and claim.assess().variant == "per run"
    better = dataclasses.replace(claim, evidence=ev(q("pd", 0.95), q("pfa", 0.05)))
    assert better.assess().verdict is Verdict.REPRODUCED
    worse = dataclasses.replace(claim, variants=())
    assert worse.assess().verdict is Verdict.NOT_REPRODUCED
    nan = dataclasses.replace(claim, evidence=ev(q("pd", float("nan")), q("pfa", 0.05)))
    assert nan.assess().verdict is Verdict.NOT_EVALUATED
    doc = claim.to_json()
    assert doc["verdict"] == "reproduced in a variant"
    assert doc["variants"][0]["evidence"]["pd"]["value"] == 0.97


def test_all_reach_needs_every_cell():
    from ehafdi.reports.paper_claims import AllReach

    cells = (("F1", "c1", "fa"), ("F3", "c3", "fa"))
    good = ev(q("c1", 0.95, 0.9, 0.99), q("c3", 0.99), q("fa", 0.02))
    assert AllReach(cells).check(good).holds
    # one cell below 0.9 (strict, as the paper's P_D > 0.9), or the false alarms at 0.1: fails
    assert not AllReach(cells).check({**good, "c1": q("c1", 0.9)}).holds
    assert not AllReach(cells).check({**good, "fa": q("fa", 0.1)}).holds
    detail = AllReach(cells, what="correct isolation").check({**good, "c3": q("c3", 0.4)}).detail
    assert detail.startswith("1 of 2 meet it") and "F3" in detail and "F1" not in detail
    claim = Claim("C", "t", "w", "a", AllReach(cells), good)
    assert claim.assess().verdict is Verdict.REPRODUCED
    bad = dataclasses.replace(claim, evidence={**good, "c3": q("c3", float("nan"))})
    assert bad.assess().verdict is Verdict.NOT_EVALUATED
