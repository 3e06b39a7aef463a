"""The lane kernel's numba/llvmlite range: outside it, one clear PluginError line, not a crash."""

from __future__ import annotations

import llvmlite
import numba
import pytest

from ehafdi.errors import PluginError
from ehafdi.estimators.dekf import _simd


def test_the_installed_versions_are_in_the_pinned_range():
    _simd.check_toolchain()  # raises outside the range; pyproject.toml pins the same one


@pytest.mark.parametrize(("mod", "version"), [(numba, "0.70.0"), (llvmlite, "0.44.0")])
def test_an_untested_version_gives_one_line(monkeypatch, mod, version):
    monkeypatch.setattr(mod, "__version__", version)
    with pytest.raises(PluginError) as e:
        _simd.check_toolchain()
    msg = str(e.value)
    assert "\n" not in msg and f"{mod.__name__} {version} is outside the tested range" in msg


def test_pyproject_pins_the_checked_range():
    import pathlib
    import tomllib

    root = pathlib.Path(__file__).resolve().parents[2]
    deps = tomllib.loads((root / "pyproject.toml").read_text())["project"]["dependencies"]
    (lo, hi), (llo, lhi) = _simd.NUMBA_RANGE, _simd.LLVMLITE_RANGE
    assert f"numba>={lo[0]}.{lo[1]},<{hi[0]}.{hi[1]}" in deps
    assert f"llvmlite>={llo[0]}.{llo[1]},<{lhi[0]}.{lhi[1]}" in deps
