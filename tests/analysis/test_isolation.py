"""Isolation logic: sound and minimal against a brute-force search, and on the paper's Table 2."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from ehafdi.analysis.isolation import derive_logic, fault_groups
from ehafdi.errors import ConfigError

RES = ("Rx1", "Rp1", "K1", "B1", "Rx2", "Rp2", "K2", "B2", "Rx3", "K3")
# The paper's Table 2 (rows F1..F5; NF is all zeros)
TABLE2 = np.array(
    [
        [1, 0, 1, 0, 1, 1, 1, 0, 1, 1],
        [1, 1, 1, 0, 1, 1, 1, 0, 1, 1],
        [0, 0, 0, 0, 1, 1, 1, 1, 0, 0],
        [1, 1, 1, 0, 1, 1, 1, 0, 1, 1],
        [0, 0, 0, 1, 0, 0, 0, 1, 0, 0],
    ]
)
FAULTS = ("F1", "F2", "F3", "F4", "F5")
# Table 3 rule lengths: F1 Rx3·¬Rp1·¬B1, F2/F4 Rx3·Rp1, F3 ¬Rx1·Rx2·Rp2, F5 B1
TABLE3_LEN = {"F1": 3, "F2 or F4": 2, "F3": 3, "F5": 1}


def brute_force(matrix, nf_row):
    """Every conjunction over {absent, R, ¬R}^m true on the group row only; the minimum ones."""
    rows = [tuple(r) for r in matrix]
    sigs = list(dict.fromkeys(rows))
    out = {}
    m = matrix.shape[1]
    for s in sigs:
        others = [t for t in sigs if t != s] + [tuple(nf_row)]
        best, sols = None, []
        for assign in itertools.product((None, 1, 0), repeat=m):
            lits = [(j, v) for j, v in enumerate(assign) if v is not None]
            size = len(lits)
            if best is not None and size > best:
                continue

            def holds(row, lits=lits):
                return all(row[j] == v for j, v in lits)

            if holds(s) and not any(holds(t) for t in others):
                if best is None or size < best:
                    best, sols = size, []
                sols.append(frozenset(lits))
        out[s] = (best, set(sols))
    return out


def rule_key(rule, residuals):
    idx = {r: i for i, r in enumerate(residuals)}
    return frozenset((idx[x.residual], 0 if x.negated else 1) for x in rule.literals)


def test_table2_groups_and_rules():
    logic = derive_logic(TABLE2, FAULTS, RES)
    assert logic.non_isolable == [["F2", "F4"]]
    by = {g.label: g for g in logic.groups}
    assert set(by) == {"F1", "F2 or F4", "F3", "F5"}
    for label, n in TABLE3_LEN.items():
        assert len(by[label].best.literals) <= n, label
    # F1 needs ¬Rp1 (only Rp1 tells it from F2/F4) and one positive literal: 2 < Table 3's 3
    assert len(by["F1"].best.literals) == 2
    assert all(any(x.residual == "Rp1" and x.negated for x in r.literals) for r in by["F1"].rules)
    # F5 is isolated by B1 alone, as in Table 3 (B2 also fires under F3)
    assert {str(r) for r in by["F5"].rules} == {"B1"}
    # F3: B2 and one negated E1/E3 residual; Table 3 uses ¬Rx1·Rx2·Rp2
    assert len(by["F3"].best.literals) == 2
    # F2/F4: Rp1 alone separates them from every other row (Table 3 uses Rx3·Rp1)
    assert "Rp1" in {str(r) for r in by["F2 or F4"].rules}


def test_sensitivity_breaks_ties():
    # make Rx3 the most sensitive residual to F1: Rx3·¬Rp1 must come first
    sens = {f: {r: 0.6 for r in RES} for f in FAULTS}
    sens["F1"]["Rx3"] = 0.99
    logic = derive_logic(TABLE2, FAULTS, RES, sensitivity=sens)
    f1 = next(g for g in logic.groups if g.faults == ("F1",))
    assert str(f1.best) == "Rx3·¬Rp1"
    sens["F1"]["Rx3"], sens["F1"]["K1"] = 0.6, 0.99
    f1 = next(
        g for g in derive_logic(TABLE2, FAULTS, RES, sensitivity=sens).groups if g.faults == ("F1",)
    )
    assert str(f1.best) == "K1·¬Rp1"


@pytest.mark.parametrize("seed", range(60))
def test_random_matrices_match_brute_force(seed):
    rng = np.random.default_rng(seed)
    n_f, m = int(rng.integers(2, 7)), int(rng.integers(2, 7))
    matrix = (rng.random((n_f, m)) < rng.uniform(0.2, 0.8)).astype(int)
    if seed % 3 == 0:  # force a duplicated row now and then
        matrix[-1] = matrix[0]
    nf = np.zeros(m, dtype=int) if seed % 4 else (rng.random(m) < 0.2).astype(int)
    faults = [f"F{i}" for i in range(n_f)]
    res = [f"R{j}" for j in range(m)]
    logic = derive_logic(matrix, faults, res, nf_row=nf)
    ref = brute_force(matrix, nf)
    for g in logic.groups:
        best, sols = ref[g.signature]
        if best is None:
            assert g.rules == () and g.reason
            assert list(g.signature) == list(nf)
            continue
        # minimal: the same minimum size and the same set of minimum rules as brute force
        assert {len(r.literals) for r in g.rules} == {best}
        assert {rule_key(r, res) for r in g.rules} == sols
        # sound: true on its own row, false on every other row and on NF
        for r in g.rules:
            assert r.holds(g.signature, res)
            for row in [*list(matrix), nf]:
                if tuple(row) != g.signature:
                    assert not r.holds(row, res)
            # no literal can be dropped
            for k in range(len(r.literals)):
                sub = r.literals[:k] + r.literals[k + 1 :]
                others = [row for row in [*list(matrix), nf] if tuple(row) != g.signature]
                idx = {x: i for i, x in enumerate(res)}
                assert any(
                    all(bool(row[idx[x.residual]]) != x.negated for x in sub) for row in others
                )


def test_group_equal_to_nf_is_reported():
    m = np.array([[0, 0, 0], [1, 0, 1]])
    logic = derive_logic(m, ["Fa", "Fb"], ["A", "B", "C"])
    fa = logic.groups[0]
    assert fa.rules == () and "NF row" in fa.reason and not fa.isolable
    assert logic.groups[1].isolable


def test_fault_groups_order():
    groups = fault_groups(TABLE2, FAULTS)
    assert [g for g, _ in groups] == [("F1",), ("F2", "F4"), ("F3",), ("F5",)]


def test_bad_matrix():
    with pytest.raises(ConfigError, match="0 or 1"):
        derive_logic(np.array([[2, 0]]), ["F1"], ["A", "B"])
    with pytest.raises(ConfigError, match="shape"):
        derive_logic(np.array([[1, 0]]), ["F1"], ["A", "B", "C"])


def test_table3_rules_are_sound_on_table2_but_not_minimal():
    # the paper's Table 3, checked with the same Rule.holds as the derived rules
    from ehafdi.analysis.isolation import Literal, Rule

    def rule(text):
        lits = [Literal(t.lstrip("¬"), t.startswith("¬")) for t in text.split("·")]
        return Rule(tuple(lits), 0.0)

    table3 = {
        ("F1",): "Rx3·¬Rp1·¬B1",
        ("F2", "F4"): "Rx3·Rp1",
        ("F3",): "¬Rx1·Rx2·Rp2",
        ("F5",): "B1",
    }
    rows = {f: TABLE2[i] for i, f in enumerate(FAULTS)}
    rows["NF"] = np.zeros(10, dtype=int)
    derived = {g.faults: g for g in derive_logic(TABLE2, FAULTS, RES).groups}
    for group, text in table3.items():
        r = rule(text)
        for f, row in rows.items():
            assert r.holds(row, RES) == (f in group), (text, f)
        # every derived rule is at most as long; Table 3 is longer for F1, F2/F4 and F3
        assert len(derived[group].best.literals) <= len(r.literals)
    assert [len(derived[g].best.literals) for g in table3] == [2, 1, 2, 1]
