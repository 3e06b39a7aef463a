"""Isolation logic from a 0/1 D-matrix: per fault group, the shortest conjunction of residual literals.

A *signature* is a fault's 0/1 row of the D-matrix. Faults with identical signatures form one group
(non-isolable among themselves). For each group with signature ``s`` a rule is a conjunction of
literals, one per chosen residual ``j``: ``R_j`` when ``s[j] = 1`` and ``¬R_j`` (exoneration) when
``s[j] = 0``. It is true on ``s`` by construction and must be false on every other signature and on
the NF row, i.e. for every other row ``t`` some chosen ``j`` has ``t[j] != s[j]``: a set cover.

The search is exact (all subsets in increasing size, so the first size with a cover is the minimum
and no literal of a minimum cover can be dropped). Covers of the minimum size are all kept as
alternatives and ranked by the sensitivity of their literals (see :func:`derive_logic`).
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from ehafdi.errors import ConfigError

__all__ = [
    "FaultGroup",
    "IsolationLogic",
    "Literal",
    "Rule",
    "derive_logic",
    "fault_groups",
    "format_rule",
]

MAX_RESIDUALS = 20  # the exact search enumerates subsets; 20 residuals is ~1e6 subsets at worst


@dataclass(frozen=True)
class Literal:
    """One residual test in a rule: ``residual`` fires (``negated=False``) or stays quiet."""

    residual: str
    negated: bool

    def __str__(self) -> str:
        return f"¬{self.residual}" if self.negated else self.residual


@dataclass(frozen=True)
class Rule:
    """A conjunction of literals and its tie-break score (sum of literal sensitivities)."""

    literals: tuple[Literal, ...]
    score: float

    def __str__(self) -> str:
        return format_rule(self.literals)

    def holds(self, row: Sequence[int], residuals: Sequence[str]) -> bool:
        """Whether the rule is true on a 0/1 signature ``row`` over ``residuals``."""
        idx = {r: i for i, r in enumerate(residuals)}
        return all(bool(row[idx[lit.residual]]) != lit.negated for lit in self.literals)


@dataclass(frozen=True)
class FaultGroup:
    """Faults sharing one signature, and the rules that isolate them (empty when none can)."""

    faults: tuple[str, ...]
    signature: tuple[int, ...]
    rules: tuple[Rule, ...] = ()
    reason: str | None = None  # why no rule separates the group, when ``rules`` is empty

    @property
    def label(self) -> str:
        """``"F1"`` or ``"F2 or F4"`` (Table 3's wording)."""
        return " or ".join(self.faults)

    @property
    def isolable(self) -> bool:
        """True when the group is a single fault and some rule separates it."""
        return len(self.faults) == 1 and bool(self.rules)

    @property
    def best(self) -> Rule | None:
        """The chosen rule (highest sensitivity among the shortest), or ``None``."""
        return self.rules[0] if self.rules else None


@dataclass(frozen=True)
class IsolationLogic:
    """The derived isolation logic of a whole D-matrix."""

    residuals: tuple[str, ...]
    groups: tuple[FaultGroup, ...]
    nf_row: tuple[int, ...] = field(default=())

    @property
    def non_isolable(self) -> list[list[str]]:
        """Groups of two or more faults with identical signatures."""
        return [list(g.faults) for g in self.groups if len(g.faults) > 1]

    def to_json(self) -> dict:
        """A JSON-ready dict: residuals, NF row, and per group its rules and alternatives."""
        return {
            "residuals": list(self.residuals),
            "nf_row": list(self.nf_row),
            "non_isolable": self.non_isolable,
            "groups": [
                {
                    "faults": list(g.faults),
                    "signature": list(g.signature),
                    "rule": str(g.best) if g.best else None,
                    "literals": (
                        [{"residual": x.residual, "negated": x.negated} for x in g.best.literals]
                        if g.best
                        else []
                    ),
                    "alternatives": [str(r) for r in g.rules[1:]],
                    "scores": [round(r.score, 6) for r in g.rules],
                    "reason": g.reason,
                }
                for g in self.groups
            ],
        }


def format_rule(literals: Sequence[Literal]) -> str:
    """``Rx3·¬Rp1`` (Table 3's notation with ¬ for the overbar)."""
    return "·".join(str(x) for x in literals) if literals else "(always)"


def fault_groups(
    matrix: np.ndarray, faults: Sequence[str]
) -> list[tuple[tuple[str, ...], tuple[int, ...]]]:
    """Faults with identical 0/1 rows, in order of first appearance.

    Parameters
    ----------
    matrix
        0/1 array, shape ``(n_faults, n_residuals)``.
    faults
        Row names, length ``n_faults``.

    Returns
    -------
    list of (faults, signature)
    """
    m = _as_binary(matrix, len(faults))
    groups: dict[tuple[int, ...], list[str]] = {}
    for name, row in zip(faults, m, strict=True):
        groups.setdefault(tuple(int(v) for v in row), []).append(name)
    return [(tuple(v), k) for k, v in groups.items()]


def derive_logic(
    matrix: np.ndarray,
    faults: Sequence[str],
    residuals: Sequence[str],
    *,
    nf_row: Sequence[int] | None = None,
    sensitivity: Mapping[str, Mapping[str, float]] | None = None,
) -> IsolationLogic:
    """Shortest isolating conjunctions for every fault group of a D-matrix.

    Parameters
    ----------
    matrix
        0/1 D-matrix without the NF row, shape ``(n_faults, n_residuals)``.
    faults, residuals
        Row and column names.
    nf_row
        The NF signature each rule must be false on; all zeros when ``None``.
    sensitivity
        ``sensitivity[fault][residual]``: how strongly the residual reacts to the fault, e.g. the
        single-residual AUC against NF (0.5 = no reaction, 1 = perfect). Ties between covers of the
        minimum size are broken by the sum of literal scores: a positive literal ``R`` scores the
        mean sensitivity of ``R`` to the group's faults; a negated literal ``¬R`` scores the mean
        sensitivity of ``R`` to the faults of the rows it excludes (an exoneration is worth as much
        as the residual reacts to what it rules out). Without sensitivities every score is 0 and
        covers are ordered by residual order.

    Returns
    -------
    IsolationLogic
        Groups in order of first appearance; each group's ``rules`` are all minimum covers, best
        first. A group whose signature equals the NF row has no rule and a ``reason``.
    """
    residuals = tuple(residuals)
    faults = tuple(faults)
    m = _as_binary(matrix, len(faults), len(residuals))
    if len(residuals) > MAX_RESIDUALS:
        raise ConfigError(
            f"isolation logic: {len(residuals)} residuals; the exact search supports at most "
            f"{MAX_RESIDUALS}"
        )
    nf = (
        np.zeros(len(residuals), dtype=np.int8)
        if nf_row is None
        else _as_binary(np.asarray(nf_row)[None, :], 1, len(residuals))[0]
    )
    sens = {f: dict(sensitivity.get(f, {})) for f in faults} if sensitivity else {}
    groups = fault_groups(m, faults)
    sigs = [np.array(s, dtype=np.int8) for _, s in groups]

    out: list[FaultGroup] = []
    for gi, (members, sig) in enumerate(groups):
        s = sigs[gi]
        others = [(groups[k][0], sigs[k]) for k in range(len(groups)) if k != gi]
        others.append((("NF",), nf))
        if np.array_equal(s, nf):
            out.append(
                FaultGroup(
                    members,
                    sig,
                    (),
                    "its signature equals the NF row: no residual reacts beyond the rule, so no "
                    "conjunction can tell it from no fault",
                )
            )
            continue
        # differs[k, j]: residual j's literal (polarity of s) is false on other row k
        differs = np.array([t != s for _, t in others], dtype=bool)
        covers = _minimum_covers(differs)

        def score(cover: tuple[int, ...], members=members, s=s, others=others) -> float:
            if not sens:
                return 0.0
            total = 0.0
            for j in cover:
                r = residuals[j]
                if s[j]:
                    total += float(np.mean([sens.get(f, {}).get(r, 0.5) for f in members]))
                else:
                    excluded = [f for names, t in others if t[j] for f in names if f != "NF"]
                    total += (
                        float(np.mean([sens.get(f, {}).get(r, 0.5) for f in excluded]))
                        if excluded
                        else 0.5
                    )
            return total

        # literals written as Table 3 does: positive ones first, then exonerations
        rules = [
            Rule(
                tuple(
                    Literal(residuals[j], not bool(s[j]))
                    for j in sorted(c, key=lambda j, s=s: (not s[j], j))
                ),
                score(c),
            )
            for c in covers
        ]
        # stable sort: equal scores keep residual order (the enumeration order)
        rules.sort(key=lambda r: -r.score)
        out.append(FaultGroup(members, sig, tuple(rules), None))
    return IsolationLogic(residuals, tuple(out), tuple(int(v) for v in nf))


def _minimum_covers(differs: np.ndarray) -> list[tuple[int, ...]]:
    """All column subsets of minimum size whose union covers every row of ``differs``.

    ``differs`` is bool, shape ``(n_rows, n_cols)``; every row must have a True somewhere (the
    caller guarantees the signature differs from every other row).
    """
    n_rows, n_cols = differs.shape
    if n_rows == 0:
        return [()]
    # each column as a bit mask of the rows it covers
    masks = [sum(1 << k for k in range(n_rows) if differs[k, j]) for j in range(n_cols)]
    full = (1 << n_rows) - 1
    for size in range(1, n_cols + 1):
        found = []
        for combo in itertools.combinations(range(n_cols), size):
            acc = 0
            for j in combo:
                acc |= masks[j]
            if acc == full:
                found.append(combo)
        if found:
            return found
    raise AssertionError("unreachable: the full set covers every differing row")


def _as_binary(matrix: np.ndarray, n_rows: int, n_cols: int | None = None) -> np.ndarray:
    m = np.asarray(matrix)
    if m.ndim != 2 or m.shape[0] != n_rows or (n_cols is not None and m.shape[1] != n_cols):
        raise ConfigError(
            f"D-matrix must have shape ({n_rows}, {n_cols if n_cols is not None else 'residuals'}),"
            f" got {m.shape}"
        )
    if not np.isin(m, (0, 1)).all():
        raise ConfigError("D-matrix entries must be 0 or 1")
    return m.astype(np.int8)
