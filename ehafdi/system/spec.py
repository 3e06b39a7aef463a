"""The system file: an FDI system as detectors with fixed thresholds and declared fault groups.

A system file is TOML (notes/fdi-system-evaluation.md §1)::

    # ehafdi FDI system (check with `ehafdi system check FILE`)
    name = "paper"
    scenario = "3f9c...e1"      # Scenario.fingerprint() of the scenario it was designed on
    persistence = 1             # samples a diagnosis other than NF must hold (§3)

    [design]                    # the runs the thresholds were tuned on (and how)
    runs_from = 0
    runs = 400

    [[detector]]
    name = "DH1"
    hyp = "../dh1.hyp"          # a .hyp file, relative to this file ...
    group = "F1"                # the fault group it declares when it fires
    thresholds = { Tx3 = 0.12, Tp1 = 1.5 }

    [[detector]]
    name = "F5"
    expression = "B1 > TB1"     # ... or an inline expression
    group = "F5"
    thresholds = { TB1 = 900.0 }

A group is one fault code or several joined by ``+`` (``"F2+F4"``, or the list ``["F2", "F4"]``);
two detectors may declare the same group. Every threshold of a detector's expression needs a value
and no other threshold may be given. Errors name ``file:line:col`` (tomllib gives no positions for
values, so keys are located in the text, as :mod:`ehafdi.scenario.loader` does).
"""

from __future__ import annotations

import math
import os
import re
import tomllib
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ehafdi.errors import ConfigError, HypothesisError
from ehafdi.hypotheses import PAPER_RESIDUALS, Hypothesis
from ehafdi.hypotheses.check import check
from ehafdi.hypotheses.parser import parse
from ehafdi.scenario.spec import FAULTS

__all__ = [
    "AMBIGUOUS",
    "NF_LABEL",
    "DesignRuns",
    "Detector",
    "System",
    "group_label",
    "load_system",
    "parse_group",
    "system_from_toml",
    "system_to_toml",
]

NF_LABEL = "NF"
AMBIGUOUS = "ambiguous"
_TOP_KEYS = ("name", "description", "scenario", "persistence", "design", "detector")
_DETECTOR_KEYS = ("name", "hyp", "expression", "group", "thresholds", "note")
_DESIGN_KEYS = (
    "runs_from",
    "runs",
    "budget",
    "rate",
    "split",
    "deadline",
    "level",
    "magnitudes",
)
_FINGERPRINT = re.compile(r"^[0-9a-f]{64}$")


# --- positions --------------------------------------------------------------------------------


class _Locator:
    """Where keys and values sit in a TOML text: ``path`` → (line, key column, value column).

    Paths are tuples: ``("name",)``, ``("detector", 1, "thresholds", "Tx3")`` (array-of-tables
    entries by index). Handles ``[table]``, ``[[array]]``, ``key = value``, dotted keys and
    inline tables on one line; lines inside multi-line strings are skipped.
    """

    def __init__(self, text: str) -> None:
        self.text = text
        self.where: dict[tuple, tuple[int, int, int]] = {}
        self.offsets: list[int] = []
        arrays: dict[tuple, int] = {}
        table: tuple = ()
        in_multi: str | None = None
        offset = 0
        for no, raw in enumerate(text.split("\n"), start=1):
            self.offsets.append(offset)
            offset += len(raw) + 1
            if in_multi is not None:
                if raw.count(in_multi) % 2 == 1:
                    in_multi = None
                continue
            line = raw.strip()
            m = re.match(r"^\[\[\s*([A-Za-z0-9_.\-]+)\s*\]\]", line)
            if m:
                base = tuple(m.group(1).split("."))
                idx = arrays.get(base, -1) + 1
                arrays[base] = idx
                table = (*self._resolve(base, arrays), idx)
                col = raw.index("[") + 1
                self.where.setdefault(table, (no, col, col))
                continue
            m = re.match(r"^\[\s*([A-Za-z0-9_.\-]+)\s*\]", line)
            if m:
                table = self._resolve(tuple(m.group(1).split(".")), arrays)
                col = raw.index("[") + 1
                self.where.setdefault(table, (no, col, col))
                continue
            m = re.match(r"^(\s*)([A-Za-z0-9_\-]+(?:\s*\.\s*[A-Za-z0-9_\-]+)*)\s*=\s*", raw)
            if not m:
                continue
            keys = tuple(k.strip() for k in m.group(2).split("."))
            path = (*table, *keys)
            self.where.setdefault(path, (no, len(m.group(1)) + 1, m.end() + 1))
            rest = raw[m.end() :]
            for delim in ('"""', "'''"):
                if rest.startswith(delim) and rest.count(delim) == 1:
                    in_multi = delim
            if rest.startswith("{"):  # inline table: its keys on this line
                for km in re.finditer(r"([A-Za-z0-9_\-]+)\s*=\s*", rest):
                    before = rest[: km.start()].rstrip()
                    if before.endswith(("{", ",")):
                        self.where.setdefault(
                            (*path, km.group(1)),
                            (no, m.end() + km.start() + 1, m.end() + km.end() + 1),
                        )

    @staticmethod
    def _resolve(keys: tuple, arrays: Mapping[tuple, int]) -> tuple:
        """``detector.thresholds`` after ``[[detector]]`` n → ``("detector", n, "thresholds")``."""
        out: tuple = ()
        for i, k in enumerate(keys):
            out = (*out, k)
            if tuple(keys[: i + 1]) in arrays and i + 1 < len(keys):
                out = (*out, arrays[tuple(keys[: i + 1])])
        return out

    def find(self, path: tuple, value: bool = True) -> tuple[int, int] | None:
        """(line, column) of ``path``'s value (or key); the nearest located parent otherwise."""
        p = tuple(path)
        while p:
            hit = self.where.get(p)
            if hit is not None:
                return hit[0], hit[2] if value and p == tuple(path) else hit[1]
            p = p[:-1]
        return None

    def offset(self, line: int, column: int) -> int:
        return self.offsets[line - 1] + column - 1


class _Ctx:
    """The text being read, for located errors."""

    def __init__(self, text: str, filename: str) -> None:
        self.text = text
        self.filename = filename
        self.loc = _Locator(text)

    def at(self, path: tuple, value: bool = True) -> str:
        hit = self.loc.find(path, value)
        return f"{self.filename}:{hit[0]}:{hit[1]}" if hit else self.filename

    def error(self, path: tuple, message: str, value: bool = True) -> ConfigError:
        return ConfigError(f"{self.at(path, value)}: {message}")


def _key_name(path: tuple) -> str:
    return ".".join(str(p) if not isinstance(p, int) else f"[{p + 1}]" for p in path).replace(
        ".[", "["
    )


# --- the spec -----------------------------------------------------------------------------------


def parse_group(value: Any, what: str = "group") -> tuple[str, ...]:
    """``"F2+F4"`` or ``["F2", "F4"]`` → ``("F2", "F4")`` (Table 1 order, no duplicates).

    Raises
    ------
    ConfigError
        Not a string or list of strings, empty, or naming a fault that is not F1..F5.
    """
    if isinstance(value, str):
        codes = [c.strip() for c in value.split("+")]
    elif isinstance(value, list | tuple) and all(isinstance(c, str) for c in value):
        codes = [c.strip() for c in value]
    else:
        raise ConfigError(
            f"{what} = {value!r}: expected a fault code or codes joined by '+' such as \"F2+F4\""
        )
    if not codes or any(not c for c in codes):
        raise ConfigError(
            f"{what} = {value!r}: expected a fault code or codes joined by '+' such as \"F2+F4\""
        )
    for c in codes:
        if c not in FAULTS:
            raise ConfigError(
                f"{what} = {value!r}: unknown fault {c!r}; expected codes of {', '.join(FAULTS)}"
            )
    if len(set(codes)) != len(codes):
        raise ConfigError(f"{what} = {value!r}: a fault is named twice")
    order = list(FAULTS)
    return tuple(sorted(codes, key=order.index))


def group_label(codes: Sequence[str]) -> str:
    """``("F2", "F4")`` → ``"F2+F4"``."""
    return "+".join(codes)


@dataclass(frozen=True)
class DesignRuns:
    """The runs a system's thresholds were tuned on, ``[runs_from, runs_from + runs)``, and how.

    ``settings`` keeps what ``ehafdi design`` recorded (budget, rate, split, deadline, level,
    magnitudes), for the reader; evaluation uses only the run range.
    """

    runs_from: int
    runs: int
    settings: Mapping[str, Any] = field(default_factory=dict)

    @property
    def stop(self) -> int:
        return self.runs_from + self.runs

    def overlaps(self, start: int, count: int) -> bool:
        """Whether ``[start, start + count)`` shares a run index with the design runs."""
        return start < self.stop and self.runs_from < start + count

    def describe(self) -> str:
        return f"{self.runs_from}–{self.stop - 1}"


@dataclass(frozen=True, eq=False)
class Detector:
    """One detector: a hypothesis with fixed thresholds and the group it declares.

    Attributes
    ----------
    name
        Unique within the system.
    group
        Fault codes it declares when it fires, in Table 1 order.
    thresholds
        Threshold name → fixed value (every threshold of the expression, nothing else).
    hypothesis
        The compiled hypothesis (names checked against the system's residuals).
    hyp
        The ``.hyp`` path as written in the file (``None`` for an inline expression).
    hyp_file
        That path resolved against the system file's directory.
    note
        Optional free text.
    """

    name: str
    group: tuple[str, ...]
    thresholds: Mapping[str, float]
    hypothesis: Hypothesis
    hyp: str | None = None
    note: str | None = None
    hyp_file: str | None = None

    @property
    def label(self) -> str:
        return group_label(self.group)

    @property
    def expression(self) -> str:
        return self.hypothesis.expression


@dataclass(frozen=True, eq=False)
class System:
    """An FDI system: detectors, the persistence setting, the scenario and runs it was designed on.

    Attributes
    ----------
    name
        The system's name.
    detectors
        In file order.
    persistence
        Samples a diagnosis other than NF must hold to become a run's decision (§3; ≥ 1).
    scenario
        ``Scenario.fingerprint()`` of the scenario it was designed for (``None``: not stated).
    design
        The design runs (``None``: not stated, e.g. a hand-written system).
    description, path
        Free text; the file it was read from (``None`` when built in code).
    """

    name: str
    detectors: tuple[Detector, ...]
    persistence: int = 1
    scenario: str | None = None
    design: DesignRuns | None = None
    description: str | None = None
    path: str | None = None

    def __post_init__(self) -> None:
        if not self.detectors:
            raise ConfigError(f"system {self.name!r}: expected at least one detector")
        names = [d.name for d in self.detectors]
        for n in names:
            if names.count(n) > 1:
                raise ConfigError(f"system {self.name!r}: two detectors are named {n!r}")
        if (
            isinstance(self.persistence, bool)
            or not isinstance(self.persistence, int)
            or self.persistence < 1
        ):
            raise ConfigError(
                f"persistence = {self.persistence!r}: expected a whole number of samples ≥ 1"
            )

    @property
    def groups(self) -> tuple[tuple[str, ...], ...]:
        """The distinct declared groups, ordered by their first fault code (Table 1 order)."""
        order = list(FAULTS)
        seen = {d.group for d in self.detectors}
        return tuple(sorted(seen, key=lambda g: ([order.index(c) for c in g], len(g))))

    @property
    def columns(self) -> tuple[str, ...]:
        """Decision labels: ``NF``, each group, ``ambiguous`` (the confusion matrices' columns)."""
        return (NF_LABEL, *(group_label(g) for g in self.groups), AMBIGUOUS)

    def group_index(self) -> tuple[int, ...]:
        """For each detector, the 1-based column of its group (0 is NF)."""
        groups = self.groups
        return tuple(groups.index(d.group) + 1 for d in self.detectors)

    @property
    def residuals(self) -> tuple[str, ...]:
        """Every residual some detector reads, in order of first use."""
        seen: dict[str, None] = {}
        for d in self.detectors:
            for r in d.hypothesis.residuals:
                seen.setdefault(r)
        return tuple(seen)

    def correct_columns(self, fault: str | None) -> tuple[int, ...]:
        """The columns of the groups containing ``fault`` (empty for NF or a fault no group names)."""
        if fault is None:
            return ()
        return tuple(i + 1 for i, g in enumerate(self.groups) if fault in g)

    def warmup(self, rate: float | None) -> int:
        """Samples before which some detector's decision may be undefined (the largest warm-up)."""
        return max(d.hypothesis.warmup(rate) for d in self.detectors)

    def lookback(self, rate: float | None) -> int | None:
        """How many samples before k the detectors' decisions at k read, or ``None`` when one
        depends on every earlier sample (cusum, ewma, latch: a run is then evaluated from its
        first sample), as :meth:`Hypothesis.lookback`."""
        backs = [d.hypothesis.lookback(rate) for d in self.detectors]
        return None if any(b is None for b in backs) else max(b for b in backs if b is not None)


# --- reading --------------------------------------------------------------------------------


def _compile_inline(
    ctx: _Ctx, path: tuple, text: str, residuals: Collection[str] | None
) -> Hypothesis:
    """Compile an inline expression with errors at their file position where possible."""
    hit = ctx.loc.find(path)
    source, filename = ctx.text, ctx.filename
    start = None
    if hit is not None:
        off = ctx.loc.offset(*hit)
        for delim in ('"""', "'''", '"', "'"):
            if ctx.text.startswith(delim, off):
                start = off + len(delim)
                if len(delim) == 3 and ctx.text.startswith("\n", start):
                    start += 1  # TOML trims a newline right after the opening delimiter
                break
    if start is not None and ctx.text[start : start + len(text)] == text:
        # the file with everything but the expression blanked: lark positions are file positions
        chars = [c if c == "\n" else " " for c in ctx.text]
        chars[start : start + len(text)] = text
        expr_source = "".join(chars)
    else:  # an escaped string: positions relative to the value's text
        expr_source, source = text, text
        filename = f"{ctx.filename}:{hit[0] if hit else '?'} ({_key_name(path)})"
    try:
        tree = check(parse(expr_source, filename), residuals, expr_source, filename)
    except HypothesisError as err:
        raise HypothesisError(err.message, err.span, source, filename) from None
    hyp = Hypothesis(expr_source, tree, filename)
    hyp.source = source
    hyp.expression = " ".join(text.split())
    return hyp


def _as_number(ctx: _Ctx, path: tuple, value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ctx.error(path, f"{what} = {value!r}: expected a number")
    v = float(value)
    if not math.isfinite(v):
        raise ctx.error(path, f"{what} = {value!r}: expected a finite number")
    return v


def _as_int(ctx: _Ctx, path: tuple, value: Any, what: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ctx.error(path, f"{what} = {value!r}: expected a whole number ≥ {minimum}")
    return int(value)


def _detector(
    ctx: _Ctx, i: int, entry: Any, residuals: Collection[str] | None, base: Path | None
) -> Detector:
    p = ("detector", i)
    if not isinstance(entry, dict):
        raise ctx.error(p, "expected [[detector]] tables")
    for key in entry:
        if key not in _DETECTOR_KEYS:
            raise ctx.error(
                (*p, key),
                f"unknown key {key!r} in detector {i + 1}; expected one of "
                f"{', '.join(_DETECTOR_KEYS)}",
                value=False,
            )
    name = entry.get("name")
    if not isinstance(name, str) or not re.match(r"^[A-Za-z_][A-Za-z0-9_\-]*$", name):
        where = (*p, "name") if "name" in entry else p
        raise ctx.error(
            where, f'detector {i + 1}: name = {name!r}: expected an identifier such as "DH1"'
        )
    has_hyp, has_expr = "hyp" in entry, "expression" in entry
    if has_hyp == has_expr:
        raise ctx.error(
            p,
            f'detector {name}: give exactly one of hyp = "FILE.hyp" or expression = "..."',
            value=False,
        )
    hyp_path = full = None
    note = entry.get("note")
    if note is not None and not isinstance(note, str):
        raise ctx.error((*p, "note"), f"detector {name}: note = {note!r}: expected text")
    if has_hyp:
        hyp_path = entry["hyp"]
        if not isinstance(hyp_path, str) or not hyp_path.strip():
            raise ctx.error((*p, "hyp"), f"detector {name}: hyp = {hyp_path!r}: expected a path")
        from ehafdi.hypotheses import load_hyp

        full = Path(hyp_path) if base is None else base / hyp_path
        if not full.is_file():
            raise ctx.error(
                (*p, "hyp"), f"detector {name}: hypothesis file {str(full)!r} not found"
            )
        hf = load_hyp(full)
        text = hf.expression_source
        try:  # the .hyp file's own sweeps are irrelevant here: its thresholds are fixed below
            tree = check(parse(text, hf.path), residuals, text, hf.path)
        except HypothesisError as err:
            raise HypothesisError(err.message, err.span, hf.source, hf.path) from None
        hypothesis = Hypothesis(text, tree, hf.path)
        hypothesis.source = hf.source
        hypothesis.expression = hf.expression
    else:
        expr = entry["expression"]
        if not isinstance(expr, str) or not expr.strip():
            raise ctx.error(
                (*p, "expression"), f"detector {name}: expression = {expr!r}: expected text"
            )
        hypothesis = _compile_inline(ctx, (*p, "expression"), expr, residuals)
    if "group" not in entry:
        raise ctx.error(p, f'detector {name}: no group; add group = "F1" (or "F2+F4")', value=False)
    try:
        group = parse_group(entry["group"], "group")
    except ConfigError as exc:
        raise ctx.error((*p, "group"), f"detector {name}: {exc}") from None
    raw = entry.get("thresholds", {})
    if not isinstance(raw, dict):
        raise ctx.error(
            (*p, "thresholds"),
            f"detector {name}: thresholds = {raw!r}: expected a table such as "
            "{ Tx3 = 0.12, Tp1 = 1.5 }",
        )
    thresholds: dict[str, float] = {}
    for key, value in raw.items():
        if key not in hypothesis.thresholds:
            raise ctx.error(
                (*p, "thresholds", key),
                f"detector {name}: {key} is not a threshold of its expression "
                f"(its thresholds: {', '.join(hypothesis.thresholds) or 'none'})",
                value=False,
            )
        thresholds[key] = _as_number(ctx, (*p, "thresholds", key), value, f"detector {name}: {key}")
    for t in hypothesis.thresholds:
        if t not in thresholds:
            where = (*p, "thresholds") if "thresholds" in entry else p
            raise ctx.error(
                where,
                f"detector {name}: threshold {t} has no value; add {t} = <number> to its "
                "thresholds (a system's thresholds are fixed)",
                value=False,
            )
    return Detector(
        name=name,
        group=group,
        thresholds={t: thresholds[t] for t in hypothesis.thresholds},
        hypothesis=hypothesis,
        hyp=hyp_path,
        note=note,
        hyp_file=None if hyp_path is None else str(full),
    )


def _design(ctx: _Ctx, raw: Any) -> DesignRuns:
    p = ("design",)
    if not isinstance(raw, dict):
        raise ctx.error(p, f"design = {raw!r}: expected a table [design] with runs_from, runs")
    for key in raw:
        if key not in _DESIGN_KEYS:
            raise ctx.error(
                (*p, key),
                f"unknown key design.{key}; expected one of {', '.join(_DESIGN_KEYS)}",
                value=False,
            )
    if "runs" not in raw:
        raise ctx.error(p, "[design] needs runs = N (the number of design runs)", value=False)
    runs_from = _as_int(ctx, (*p, "runs_from"), raw.get("runs_from", 0), "design.runs_from", 0)
    runs = _as_int(ctx, (*p, "runs"), raw["runs"], "design.runs", 1)
    settings = {k: v for k, v in raw.items() if k not in ("runs", "runs_from")}
    if "budget" in settings:
        b = _as_number(ctx, (*p, "budget"), settings["budget"], "design.budget")
        if not 0.0 < b < 1.0:
            raise ctx.error((*p, "budget"), f"design.budget = {b!r}: expected a rate in (0, 1)")
    return DesignRuns(runs_from, runs, settings)


def system_from_toml(
    text: str,
    filename: str = "<system>",
    residuals: Collection[str] | None = PAPER_RESIDUALS,
    base_dir: str | Path | None = None,
) -> System:
    """Parse, check and compile a system from TOML text.

    Parameters
    ----------
    text
        The file's text.
    filename
        Shown in errors.
    residuals
        The residual names the expressions may use (``None``: any identifier not starting with T).
    base_dir
        Where ``hyp`` paths are relative to (default: the current directory).

    Raises
    ------
    ConfigError
        ``file:line:col: ...`` for malformed TOML, unknown keys, a missing or non-numeric
        threshold value, a group naming an unknown fault, bad persistence / design runs.
    HypothesisError
        An expression that does not parse or names an unknown residual (located in its file).
    """
    ctx = _Ctx(text, filename)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        msg = str(exc)
        m = re.search(r"\(at line (\d+), column (\d+)\)", msg)
        if m:
            raise ConfigError(
                f"{filename}:{m.group(1)}:{m.group(2)}: invalid TOML: {msg[: m.start()].strip()}"
            ) from None
        raise ConfigError(f"{filename}: invalid TOML: {msg}") from None
    for key in data:
        if key not in _TOP_KEYS:
            raise ctx.error(
                (key,), f"unknown key {key!r}; expected one of {', '.join(_TOP_KEYS)}", value=False
            )
    name = data.get("name")
    if not isinstance(name, str) or not name.strip():
        where = ("name",) if "name" in data else ()
        raise ConfigError(
            f"{ctx.at(where) if where else filename + ':1:1'}: name = {name!r}: "
            'expected the system\'s name, e.g. name = "paper"'
        )
    description = data.get("description")
    if description is not None and not isinstance(description, str):
        raise ctx.error(("description",), f"description = {description!r}: expected text")
    scenario = data.get("scenario")
    if scenario is not None and (not isinstance(scenario, str) or not _FINGERPRINT.match(scenario)):
        raise ctx.error(
            ("scenario",),
            f"scenario = {scenario!r}: expected the 64 hex digits of a scenario fingerprint "
            "(`ehafdi scenario show --json` prints it)",
        )
    persistence = _as_int(ctx, ("persistence",), data.get("persistence", 1), "persistence", 1)
    design = _design(ctx, data["design"]) if "design" in data else None
    entries = data.get("detector")
    if not isinstance(entries, list) or not entries:
        raise ConfigError(
            f"{filename}: no detector; add at least one [[detector]] table with name, "
            "hyp or expression, group and thresholds"
        )
    base = Path(base_dir) if base_dir is not None else None
    detectors = tuple(_detector(ctx, i, e, residuals, base) for i, e in enumerate(entries))
    seen: dict[str, int] = {}
    for i, d in enumerate(detectors):
        if d.name in seen:
            raise ctx.error(
                ("detector", i, "name"),
                f"a second detector named {d.name!r} (the first is detector {seen[d.name] + 1})",
            )
        seen[d.name] = i
    return System(
        name=name,
        detectors=detectors,
        persistence=persistence,
        scenario=scenario,
        design=design,
        description=description,
        path=filename if filename != "<system>" else None,
    )


def load_system(path: str | Path, residuals: Collection[str] | None = PAPER_RESIDUALS) -> System:
    """Read, parse and check a system file (``hyp`` paths are relative to its directory).

    Raises
    ------
    ConfigError, HypothesisError
        As :func:`system_from_toml`; also a missing or unreadable file.
    """
    from ehafdi.scenario.loader import read_input_file

    p = Path(path)
    return system_from_toml(read_input_file(p, "system"), str(p), residuals, p.parent)


# --- writing --------------------------------------------------------------------------------


def _toml(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        r = repr(v)  # shortest round-trip repr
        return r if any(c in r for c in ".en") else r + ".0"
    if isinstance(v, str):
        if "\n" in v:
            return '"""\n' + v.replace("\\", "\\\\").replace('"""', '\\"""') + '"""'
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    if isinstance(v, Mapping):
        return "{ " + ", ".join(f"{k} = {_toml(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {v!r} as TOML")


def system_to_toml(
    system: System,
    out_dir: str | Path | None = None,
    comments: Mapping[str, Sequence[str]] | None = None,
    header: Sequence[str] = (),
) -> str:
    """The TOML text of a system; :func:`system_from_toml` of it gives the same system back.

    Parameters
    ----------
    out_dir
        The directory the file will be written to: ``hyp`` paths (relative to the system's own
        file, or absolute) are rewritten relative to it.
    comments
        Detector name → comment lines written above its ``[[detector]]`` (e.g. why its thresholds).
    header
        Comment lines at the top of the file.
    """
    lines = ["# ehafdi FDI system (check with `ehafdi system check FILE`)"]
    lines += [f"# {h}" if h else "#" for h in header]
    lines.append(f"name = {_toml(system.name)}")
    if system.description:
        lines.append(f"description = {_toml(system.description)}")
    if system.scenario:
        lines.append(f"scenario = {_toml(system.scenario)}")
    lines.append(f"persistence = {system.persistence}")
    if system.design is not None:
        lines += ["", "[design]", f"runs_from = {system.design.runs_from}"]
        lines.append(f"runs = {system.design.runs}")
        lines += [f"{k} = {_toml(v)}" for k, v in system.design.settings.items()]
    for d in system.detectors:
        lines.append("")
        lines += [f"# {c}" for c in (comments or {}).get(d.name, ())]
        lines += ["[[detector]]", f"name = {_toml(d.name)}"]
        if d.hyp is not None:
            hyp = Path(d.hyp_file or d.hyp)
            if out_dir is not None:
                rel = os.path.relpath(hyp.resolve(), Path(out_dir).resolve())
            else:
                rel = os.path.relpath(hyp.resolve(), Path.cwd())
            lines.append(f"hyp = {_toml(Path(rel).as_posix())}")
        else:
            lines.append(f"expression = {_toml(d.expression)}")
        lines.append(f"group = {_toml(d.label)}")
        lines.append(f"thresholds = {_toml(dict(d.thresholds))}")
        if d.note:
            lines.append(f"note = {_toml(d.note)}")
    return "\n".join(lines) + "\n"
