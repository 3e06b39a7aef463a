"""Scenario TOML: load (validated, errors naming file:line, key path, value) and write (round-trips).

A scenario file has the sections of :class:`~ehafdi.scenario.spec.Scenario` (``[plant]``,
``[sensors]``, ``[process_noise]``, ``[reference]``, ``[timing]``, ``[faults]``,
``[monte_carlo]``); any key left out keeps the paper's default. ``ehafdi scenario show`` prints
:func:`scenario_to_toml` of the default, which is a complete, editable file.
"""

from __future__ import annotations

import re
import tomllib
from dataclasses import fields
from pathlib import Path
from typing import Any

from ehafdi.errors import ConfigError
from ehafdi.scenario.spec import _SECTIONS, Scenario

__all__ = ["load_scenario", "scenario_from_toml", "scenario_to_toml"]

_COMMENTS = {
    "plant": "EHA parameters (eha-model.md §2); units: cm, kgf, ksc = kgf/cm², mA, s",
    "sensors": 'FDI channel noise σ (Table 1); noise_at = "output" (per sample) or "plant"',
    "process_noise": "w1..w6 of Eq. 1 as spectral densities [units²/s]; zeros switch it off",
    "reference": "x_c: N(mean, variance) held `hold` s through a 1st-order low-pass",
    "timing": "plant step dt [s] must divide 1/output_rate and reference.hold; rk4 or euler",
    "faults": "every fault ramps linearly from onset to full size at `full` [s]",
    "monte_carlo": "run r uses SeedSequence([seed, r, stream])",
}


def _line_of(text: str, section: str, key: str | None) -> int | None:
    """1-based line of ``[section]`` (key None) or of ``key =`` inside it; None if not found."""
    current = None
    for no, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        m = re.match(r"^\[\s*([A-Za-z0-9_.\-]+)\s*\]", line)
        if m:
            current = m.group(1)
            if key is None and current == section:
                return no
            continue
        if key is not None:
            m = re.match(r"^([A-Za-z0-9_\-]+)\s*=", line)
            if m and m.group(1) == key and current == section:
                return no
            # dotted keys at the top level: plant.K_SD = ...
            m = re.match(r"^([A-Za-z0-9_\-]+)\.([A-Za-z0-9_\-]+)\s*=", line)
            if m and current is None and (m.group(1), m.group(2)) == (section, key):
                return no
    return None


def _where(filename: str, text: str, section: str, key: str | None) -> str:
    line = _line_of(text, section, key)
    return f"{filename}:{line}" if line is not None else filename


def scenario_from_toml(text: str, filename: str = "<scenario>") -> Scenario:
    """Parse and validate a scenario from TOML text.

    Raises
    ------
    ConfigError
        ``file:line:col: invalid TOML ...`` for malformed text; ``file:line: <key path> = <value>:
        expected ...`` for unknown keys, wrong types and non-physical values.
    """
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        msg = str(exc)
        m = re.search(r"\(at line (\d+), column (\d+)\)", msg)
        if m:
            msg = msg[: m.start()].strip()
            raise ConfigError(
                f"{filename}:{m.group(1)}:{m.group(2)}: invalid TOML: {msg}"
            ) from None
        raise ConfigError(f"{filename}: invalid TOML: {msg}") from None
    sections: dict[str, Any] = {}
    for name, value in data.items():
        if name not in _SECTIONS:
            raise ConfigError(
                f"{_where(filename, text, name, None)}: unknown section {name!r}; expected one of "
                f"{', '.join(_SECTIONS)}"
            )
        if not isinstance(value, dict):
            raise ConfigError(
                f"{filename}: {name} = {value!r}: expected a table [{name}] of settings"
            )
        cls = _SECTIONS[name]
        known = [f.name for f in fields(cls)]
        for key in value:
            if key not in known:
                raise ConfigError(
                    f"{_where(filename, text, name, key)}: unknown key {name}.{key}; expected one "
                    f"of {', '.join(known)}"
                )
        try:
            sections[name] = cls(**value)
        except ConfigError as exc:
            bad = str(exc).split(" ", 1)[0]
            key = bad.split(".", 1)[1] if "." in bad else None
            raise ConfigError(f"{_where(filename, text, name, key)}: {exc}") from None
    try:
        return Scenario(**sections)
    except ConfigError as exc:
        path = str(exc).split(" ", 1)[0]
        if "." in path:
            sec, key = path.rstrip(":").split(".", 1)
            where = _where(filename, text, sec, key)
        else:
            where = filename
        raise ConfigError(f"{where}: {exc}") from None


def load_scenario(path: str | Path | None = None) -> Scenario:
    """Load a scenario file; ``None`` gives the embedded default (the paper's scenario).

    Raises
    ------
    ConfigError
        A missing or unreadable file, or any error of :func:`scenario_from_toml`.
    """
    if path is None:
        return Scenario()
    return scenario_from_toml(read_input_file(path, "scenario"), str(path))


def read_input_file(path: str | Path, what: str) -> str:
    """The UTF-8 text of an input file, or one ConfigError naming it (``what``: "scenario", ...)."""
    p = Path(path)
    try:
        return p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{p}: {what} file not found") from None
    except IsADirectoryError:
        raise ConfigError(f"{p}: expected a {what} TOML file, got a directory") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{p}: cannot read the {what} file ({exc})") from None


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        r = repr(v)  # shortest round-trip repr; TOML accepts 1e-05 and 628.3185307179587
        return r if any(c in r for c in ".en") else r + ".0"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} as TOML")


def scenario_to_toml(sc: Scenario) -> str:
    """The complete TOML text of a scenario; ``scenario_from_toml`` of it gives ``sc`` back."""
    lines = ["# ehafdi scenario (edit and check with `ehafdi scenario check FILE`)"]
    for name, section in sc.to_dict().items():
        lines.append("")
        lines.append(f"# {_COMMENTS[name]}")
        lines.append(f"[{name}]")
        for key, value in section.items():
            lines.append(f"{key} = {_toml_value(value)}")
    return "\n".join(lines) + "\n"
