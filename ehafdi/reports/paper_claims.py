"""The paper's claims as rules evaluated on numbers: a verdict is computed, never written.

A :class:`Claim` holds what the paper says, where, the evidence (:class:`Quantity` items, our
numbers with their intervals and, where the paper prints one, the paper's value), a rule and
optional :class:`Variant` s (the same rule on other evidence: another rate, a smoothed
statistic, ``|Rx3|``). :meth:`Claim.assess` gives

- **reproduced** when the rule holds on the evidence at the paper's own settings;
- **reproduced in a variant** when it does not, but holds on a variant's evidence (the first
  that does is named);
- **not reproduced** otherwise;
- **not evaluated** when a number the rule reads is missing (NaN or absent).

Change a number and the verdict follows: the rules below are the whole logic.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

__all__ = [
    "MC_SPREAD",
    "VERDICT_RULE",
    "AllEqual",
    "AllReach",
    "Assessment",
    "Check",
    "Claim",
    "Exceeds",
    "IsolatesGroup",
    "Missing",
    "PaperInInterval",
    "PoorerThan",
    "Quantity",
    "ReachesRegion",
    "Rule",
    "Variant",
    "Verdict",
    "fmt",
]

MC_SPREAD = 0.03
"""The paper's Monte Carlo spread: each cell of Tables 4-6 came from its own noise, and at 400
runs a rate near 0.1 has a 95 % half-width of about ±0.03 (docs/roc.md, notes §B.4)."""

VERDICT_RULE = (
    "**How a verdict is reached.** Each claim has a rule evaluated on the numbers of this run "
    "(the code is `ehafdi.reports.paper_claims`). A claim is **reproduced** when its rule holds "
    "at the paper's own settings (its thresholds, magnitudes, rate and statistic); **reproduced "
    "in a variant** when it fails there but holds for a named variant (the per-run rate, a "
    "smoothed statistic, `|Rx3|`); **not reproduced** otherwise; **not evaluated** when a number "
    "it needs is missing. A printed value of the paper **agrees** with ours when it lies inside "
    f"our 95 % interval over runs widened by ±{MC_SPREAD:g}, the paper's own Monte Carlo spread "
    "(its cells each came from their own noise)."
)


class Verdict(enum.Enum):
    """The four verdicts; ``mark`` is the table cell's style."""

    REPRODUCED = "reproduced"
    VARIANT = "reproduced in a variant"
    NOT_REPRODUCED = "not reproduced"
    NOT_EVALUATED = "not evaluated"

    @property
    def mark(self) -> str:
        return {
            "reproduced": "ok",
            "reproduced in a variant": "variant",
            "not reproduced": "bad",
            "not evaluated": "none",
        }[self.value]


def fmt(x: float, digits: int = 3) -> str:
    """A number as the claims table shows it (``digits`` decimals, a real minus sign)."""
    if x is None or not math.isfinite(x):
        return "–"
    s = f"{x:.{digits}f}"
    return s.replace("-", "−")


@dataclass(frozen=True)
class Quantity:
    """One number of evidence.

    Attributes
    ----------
    key
        Unique name in the report (``report.json`` lists the evidence under it).
    label
        What it is, for the reader (``"P_D per sample, Tx3 = 0.06, Tp1 = 2.4"``).
    value
        Our estimate.
    lo, hi
        Our 95 % interval (``None`` when the number has none, e.g. a D-matrix entry).
    paper
        The paper's printed value, where it prints one.
    """

    key: str
    label: str
    value: float
    lo: float | None = None
    hi: float | None = None
    paper: float | None = None

    def to_json(self) -> dict[str, Any]:
        def f(v: float | None) -> float | None:
            return None if v is None or not math.isfinite(v) else float(v)

        return {
            "label": self.label,
            "value": f(self.value),
            "lo": f(self.lo),
            "hi": f(self.hi),
            "paper": f(self.paper),
        }


class Missing(Exception):
    """A rule needs a quantity the evidence lacks (or holds as NaN)."""


def _get(ev: Mapping[str, Quantity], key: str) -> Quantity:
    q = ev.get(key)
    if q is None or q.value is None or not math.isfinite(q.value):
        raise Missing(key)
    return q


@dataclass(frozen=True)
class Check:
    """What a rule found: whether it holds, and the numbers that decided, in words."""

    holds: bool
    detail: str
    numbers: Mapping[str, float] = field(default_factory=dict)  # derived numbers shown in detail


class Rule(Protocol):
    """A verdict rule: ``describe()`` states it, ``check(evidence)`` applies it."""

    def describe(self) -> str: ...

    def check(self, evidence: Mapping[str, Quantity]) -> Check: ...


@dataclass(frozen=True)
class PaperInInterval:
    """The paper's value of every quantity in ``keys`` lies in ``[lo − spread, hi + spread]``.

    ``min_fraction`` < 1 accepts a table where that fraction of the cells agree.
    """

    keys: tuple[str, ...]
    spread: float = MC_SPREAD
    min_fraction: float = 1.0

    def describe(self) -> str:
        need = "every" if self.min_fraction >= 1 else f"≥ {self.min_fraction:.0%} of the"
        return f"{need} paper value inside our 95 % interval ± {self.spread:g}"

    def check(self, evidence: Mapping[str, Quantity]) -> Check:
        inside, worst, worst_q = 0, -1.0, None
        for k in self.keys:
            q = _get(evidence, k)
            if q.paper is None or q.lo is None or q.hi is None:
                raise Missing(k)
            lo, hi = q.lo - self.spread, q.hi + self.spread
            if lo <= q.paper <= hi:
                inside += 1
            gap = max(lo - q.paper, q.paper - hi, 0.0)
            if gap > worst:
                worst, worst_q = gap, q
        n = len(self.keys)
        holds = n > 0 and inside >= self.min_fraction * n - 1e-12
        detail = f"{inside} of {n} paper values inside our interval ± {self.spread:g}"
        if worst_q is not None and worst > 0:
            detail += (
                f"; farthest: {worst_q.label}: paper {fmt(worst_q.paper)}, ours "
                f"{fmt(worst_q.value)} [{fmt(worst_q.lo)}, {fmt(worst_q.hi)}]"
            )
        return Check(holds, detail, {"inside": inside, "compared": n, "spread": self.spread})


@dataclass(frozen=True)
class ReachesRegion:
    """Some cell has P_D > ``pd_min`` and P_FA < ``pfa_max`` (estimates, or bounds).

    ``cells`` are ``(label, pd_key, pfa_key)``; ``on="bounds"`` applies the rule to the lower
    bound of P_D and the upper bound of P_FA.
    """

    cells: tuple[tuple[str, str, str], ...]
    pd_min: float = 0.9
    pfa_max: float = 0.1
    on: str = "estimate"

    def describe(self) -> str:
        on = " (on the interval bounds)" if self.on == "bounds" else ""
        return f"some cell with P_D > {self.pd_min:g} and P_FA < {self.pfa_max:g}{on}"

    def check(self, evidence: Mapping[str, Quantity]) -> Check:
        best = None
        for label, kd, kf in self.cells:
            d, f = _get(evidence, kd), _get(evidence, kf)
            pd = d.lo if self.on == "bounds" and d.lo is not None else d.value
            pfa = f.hi if self.on == "bounds" and f.hi is not None else f.value
            ok = pd > self.pd_min and pfa < self.pfa_max
            # the best cell: acceptable first, then the largest P_D among P_FA < pfa_max
            score = (ok, pfa < self.pfa_max, pd, -pfa)
            if best is None or score > best[0]:
                best = (score, label, d, f, ok)
        if best is None:
            raise Missing("cells")
        _, label, d, f, ok = best
        word = "meets it" if ok else "best"
        return Check(
            ok,
            f"{word}: {label}: P_D {fmt(d.value)} [{fmt(d.lo)}, {fmt(d.hi)}], "
            f"P_FA {fmt(f.value)} [{fmt(f.lo)}, {fmt(f.hi)}]",
        )


@dataclass(frozen=True)
class AllReach:
    """Every cell has P_D > ``pd_min`` and P_FA < ``pfa_max`` (estimates): ``cells`` are
    ``(label, pd_key, pfa_key)``; ``what`` names the rate read as P_D (e.g. correct isolation).
    """

    cells: tuple[tuple[str, str, str], ...]
    pd_min: float = 0.9
    pfa_max: float = 0.1
    what: str = "P_D"

    def describe(self) -> str:
        return f"every cell with {self.what} > {self.pd_min:g} and P_FA < {self.pfa_max:g}"

    def check(self, evidence: Mapping[str, Quantity]) -> Check:
        rows = []
        for label, kd, kf in self.cells:
            d, f = _get(evidence, kd), _get(evidence, kf)
            rows.append((label, d, f, d.value > self.pd_min and f.value < self.pfa_max))
        if not rows:
            raise Missing("cells")
        bad = [r for r in rows if not r[3]]
        shown = bad or rows
        detail = "; ".join(
            f"{lab}: {self.what} {fmt(d.value)} [{fmt(d.lo)}, {fmt(d.hi)}], P_FA {fmt(f.value)}"
            for lab, d, f, _ in shown
        )
        head = f"{len(rows) - len(bad)} of {len(rows)} meet it"
        return Check(not bad, f"{head}: {detail}", {"meet": len(rows) - len(bad)})


@dataclass(frozen=True)
class Exceeds:
    """For every ``(label, a_key, b_key)`` pair, ``a − b > margin``."""

    pairs: tuple[tuple[str, str, str], ...]
    margin: float = 0.0
    what: str = "a > b"

    def describe(self) -> str:
        m = f" by more than {self.margin:g}" if self.margin else ""
        return f"{self.what}{m} in every case"

    def check(self, evidence: Mapping[str, Quantity]) -> Check:
        rows = []
        for label, ka, kb in self.pairs:
            a, b = _get(evidence, ka), _get(evidence, kb)
            rows.append((label, a.value, b.value, a.value - b.value > self.margin))
        if not rows:
            raise Missing("pairs")
        holds = all(r[3] for r in rows)
        if len(rows) <= 5:
            detail = "; ".join(f"{lab}: {fmt(a)} vs {fmt(b)}" for lab, a, b, _ in rows)
            return Check(holds, detail)
        # many pairs: how many hold, and the closest one to failing (or the worst failure)
        ok = sum(r[3] for r in rows)
        lab, a, b, _ = min(rows, key=lambda r: r[1] - r[2])
        detail = f"holds in {ok} of {len(rows)}; smallest difference: {lab}: {fmt(a)} vs {fmt(b)}"
        return Check(holds, detail, {"holds": ok, "compared": len(rows)})


@dataclass(frozen=True)
class AllEqual:
    """Every ``(label, a_key, b_key)`` pair holds equal values (e.g. two D-matrix rows)."""

    pairs: tuple[tuple[str, str, str], ...]
    what: str = "equal"

    def describe(self) -> str:
        return self.what

    def check(self, evidence: Mapping[str, Quantity]) -> Check:
        differ = []
        for label, ka, kb in self.pairs:
            a, b = _get(evidence, ka), _get(evidence, kb)
            if a.value != b.value:
                differ.append(f"{label} ({fmt(a.value, 0)} vs {fmt(b.value, 0)})")
        if differ:
            return Check(
                False,
                f"differ on {len(differ)} of {len(self.pairs)}: " + ", ".join(differ),
                {"differ": len(differ), "compared": len(self.pairs)},
            )
        return Check(
            bool(self.pairs), f"equal on all {len(self.pairs)}", {"compared": len(self.pairs)}
        )


@dataclass(frozen=True)
class IsolatesGroup:
    """A conjunction of residual tests is true on every row of ``group`` and false on every
    other row (and on NF's all-zero signature).

    ``literals`` are ``(residual, negated)``; the evidence holds the 0/1 entries under
    ``f"{prefix}{fault}.{residual}"``.
    """

    literals: tuple[tuple[str, bool], ...]
    group: tuple[str, ...]
    faults: tuple[str, ...]
    prefix: str = "dm."

    def describe(self) -> str:
        return "true on the group's rows, false on every other row and on NF"

    def _holds(self, evidence: Mapping[str, Quantity], fault: str | None) -> bool:
        for r, neg in self.literals:
            v = 0.0 if fault is None else _get(evidence, f"{self.prefix}{fault}.{r}").value
            if bool(v) == neg:
                return False
        return True

    def check(self, evidence: Mapping[str, Quantity]) -> Check:
        missed = [f for f in self.group if not self._holds(evidence, f)]
        fired = [f for f in self.faults if f not in self.group and self._holds(evidence, f)]
        if self._holds(evidence, None):
            fired.append("NF")
        parts = []
        if missed:
            parts.append(f"false on {', '.join(missed)}")
        if fired:
            parts.append(f"also true on {', '.join(fired)}")
        if not parts:
            return Check(True, f"true on {', '.join(self.group)} only")
        return Check(False, "; ".join(parts))


@dataclass(frozen=True)
class PoorerThan:
    """Table A performs worse than table B: A's best Youden index ``P_D − P_FA`` over its cells
    is below B's by more than ``margin``. Cells are ``(label, pd_key, pfa_key)``."""

    a_cells: tuple[tuple[str, str, str], ...]
    b_cells: tuple[tuple[str, str, str], ...]
    a_name: str = "A"
    b_name: str = "B"
    margin: float = 0.0

    def describe(self) -> str:
        return f"best P_D − P_FA (Youden) over {self.a_name}'s cells below {self.b_name}'s"

    def _best(self, evidence: Mapping[str, Quantity], cells: Sequence[tuple[str, str, str]]):
        best = None
        for label, kd, kf in cells:
            j = _get(evidence, kd).value - _get(evidence, kf).value
            if best is None or j > best[0]:
                best = (j, label)
        if best is None:
            raise Missing("cells")
        return best

    def check(self, evidence: Mapping[str, Quantity]) -> Check:
        ja, la = self._best(evidence, self.a_cells)
        jb, lb = self._best(evidence, self.b_cells)
        return Check(
            ja < jb - self.margin,
            f"best P_D − P_FA: {self.a_name} {fmt(ja)} ({la}), {self.b_name} {fmt(jb)} ({lb})",
            {f"youden_{self.a_name}": ja, f"youden_{self.b_name}": jb},
        )


@dataclass(frozen=True)
class Variant:
    """The claim's rule on other evidence: ``name`` says what differs from the paper."""

    name: str
    rule: Any
    evidence: Mapping[str, Quantity]


@dataclass(frozen=True)
class Assessment:
    """A verdict, the words that justify it, and the variant that gave it (if any)."""

    verdict: Verdict
    detail: str
    variant: str | None = None
    numbers: Mapping[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class Claim:
    """One claim of the paper and the evidence that decides it.

    Attributes
    ----------
    id
        Short id (``C1`` ...), stable across runs.
    text
        What the paper says.
    where
        Where it says it (``§4.2, Table 2``).
    anchor
        The report section holding the evidence.
    rule
        The rule (:class:`PaperInInterval`, :class:`ReachesRegion`, ...).
    evidence
        Key → :class:`Quantity`.
    variants
        Tried in order when the rule fails at the paper's settings.
    note
        Why the numbers come out as they do, where known (generated text).
    """

    id: str
    text: str
    where: str
    anchor: str
    rule: Any
    evidence: Mapping[str, Quantity]
    variants: tuple[Variant, ...] = ()
    note: str = ""

    def assess(self) -> Assessment:
        """Apply the rule (then the variants' rules) to the evidence now held."""
        try:
            main = self.rule.check(self.evidence)
        except Missing as exc:
            return Assessment(Verdict.NOT_EVALUATED, f"missing: {exc.args[0]}")
        if main.holds:
            return Assessment(Verdict.REPRODUCED, main.detail, None, dict(main.numbers))
        for v in self.variants:
            try:
                vc = v.rule.check(v.evidence)
            except Missing:
                continue
            if vc.holds:
                nums = {**main.numbers, **{f"variant.{k}": x for k, x in vc.numbers.items()}}
                return Assessment(
                    Verdict.VARIANT, f"{main.detail}. Variant {v.name}: {vc.detail}", v.name, nums
                )
        return Assessment(Verdict.NOT_REPRODUCED, main.detail, None, dict(main.numbers))

    def quantities(self) -> dict[str, Quantity]:
        """Every quantity the claim's rule and variants read, by key."""
        out = dict(self.evidence)
        for v in self.variants:
            out.update(v.evidence)
        return out

    def to_json(self) -> dict[str, Any]:
        a = self.assess()
        return {
            "id": self.id,
            "text": self.text,
            "where": self.where,
            "anchor": self.anchor,
            "rule": self.rule.describe(),
            "verdict": a.verdict.value,
            "detail": a.detail,
            "variant": a.variant,
            "note": self.note,
            "derived": {k: float(x) for k, x in a.numbers.items()},
            "evidence": {k: q.to_json() for k, q in self.evidence.items()},
            "variants": [
                {
                    "name": v.name,
                    "rule": v.rule.describe(),
                    "evidence": {k: q.to_json() for k, q in v.evidence.items()},
                }
                for v in self.variants
            ],
        }
