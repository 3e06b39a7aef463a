"""The registry: add/get/owner_of/for_residuals, duplicate names, directory plugins, entry points,
load errors recorded by plugin name while the others keep working."""

from __future__ import annotations

import os
import textwrap
from dataclasses import dataclass
from importlib import metadata

import numpy as np
import pytest

from ehafdi.errors import PluginError
from ehafdi.estimators import Estimator, Registry, load_registry
from ehafdi.estimators import registry as registry_mod


def make_estimator(name, residuals, consumes=("x_m",)):
    """A trivial estimator class: each residual is x_m decimated (enough for registry tests)."""

    class Fake(Estimator):
        def run(self, measurements):
            u = self.inputs(measurements)
            vals = np.repeat(u.values[:, :1, :], len(self.residuals), axis=1)
            return self.output(vals, u)

    Fake.name = name
    Fake.residuals = tuple(residuals)
    Fake.consumes = tuple(consumes)
    Fake.__qualname__ = f"Fake{name}"
    return Fake


A = make_estimator("A", ("Ra", "Ka"))
B = make_estimator("B", ("Rb",))
C = make_estimator("C", ("Rc1", "Rc2"))


def test_add_get_names_owner_of_and_for_residuals():
    reg = Registry()
    for cls in (A, B, C):
        assert reg.add(cls) is cls
    assert reg.names() == ["A", "B", "C"]
    assert reg.get("B") is B and "A" in reg and len(reg) == 3
    assert reg.owner_of("Rc2") == "C" and reg.owner_of("Ka") == "A"
    assert reg.residual_names() == ["Ra", "Ka", "Rb", "Rc1", "Rc2"]
    # fewest estimators producing the residuals: each owner once, in registration order
    assert reg.for_residuals(["Rc1", "Ra", "Ka", "Rc2"]) == [A, C]
    assert reg.for_residuals([]) == []
    assert reg.info("A").origin == "<direct>" and reg.info("A").plugin == "<direct>"


def test_unknown_names_list_the_known_ones():
    reg = Registry()
    reg.add(A)
    reg.add(B)
    with pytest.raises(PluginError, match=r"unknown estimator 'Q'; known estimators: A, B"):
        reg.get("Q")
    with pytest.raises(PluginError, match=r"unknown residual 'Rbb' \(did you mean 'Rb'\?\)"):
        reg.owner_of("Rbb")
    with pytest.raises(PluginError, match="unknown residual 'Zz'"):
        reg.for_residuals(["Ra", "Zz"])


def test_same_residual_from_two_estimators_names_both():
    reg = Registry()
    reg.add(A)
    clash = make_estimator("D", ("Rd", "Ka"))
    with pytest.raises(PluginError) as exc:
        reg.add(clash)
    msg = str(exc.value)
    assert "'Ka'" in msg and "A (plugin" in msg and "D (plugin" in msg
    assert reg.names() == ["A"] and reg.owner_of("Ka") == "A"  # nothing half-added


def test_same_estimator_name_twice():
    reg = Registry()
    reg.add(A)
    with pytest.raises(PluginError, match="estimator name 'A' is already registered"):
        reg.add(make_estimator("A", ("Rz",)))


@pytest.mark.parametrize(
    ("mutate", "match"),
    [
        (lambda c: setattr(c, "name", "not an id"), "identifier"),
        (lambda c: setattr(c, "residuals", ["Rx"]), "tuple of non-empty strings"),
        (lambda c: setattr(c, "residuals", ()), "declares no residuals"),
        (lambda c: setattr(c, "residuals", ("Rx", "Rx")), "declares a residual twice"),
        (lambda c: setattr(c, "residuals", ("R-x",)), "must be identifiers"),
        (lambda c: setattr(c, "consumes", ("x_m", "")), "tuple of non-empty strings"),
        (lambda c: setattr(c, "Config", dict), "frozen dataclass"),
        (lambda c: setattr(c, "Config", _NotAnEstimatorConfig), "subclassing EstimatorConfig"),
    ],
)
def test_declarative_contract_checked_at_add(mutate, match):
    cls = make_estimator("Bad", ("Rbad",))
    mutate(cls)
    with pytest.raises(PluginError, match=match):
        Registry().add(cls)


@dataclass(frozen=True)
class _NotAnEstimatorConfig:
    rate: float | None = None


def test_add_rejects_non_estimators_and_abstract_classes():
    class Abstract(Estimator):
        name = "Abs"
        consumes = ("x_m",)
        residuals = ("Rabs",)

    with pytest.raises(PluginError, match="does not implement"):
        Registry().add(Abstract)
    with pytest.raises(PluginError, match="Estimator subclass"):
        Registry().add(object)


# --- directory plugins ----------------------------------------------------------------------------

GOOD = """
import numpy as np
from ehafdi.estimators import Estimator

class Good(Estimator):
    name = "G{n}"
    consumes = ("x_m",)
    residuals = ("Rg{n}",)

    def run(self, measurements):
        u = self.inputs(measurements)
        return self.output(np.asarray(u.values), u)

def register(registry):
    registry.add(Good)
"""


def write(dirpath, name, text):
    path = dirpath / name
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(textwrap.dedent(text))
    return path


@pytest.fixture
def plugin_dir(tmp_path):
    d = tmp_path / "plugins"
    write(d, "good.py", GOOD.format(n=1))
    # a package plugin with a relative import
    write(d, "pkg/__init__.py", "from .impl import register\n")
    write(d, "pkg/impl.py", GOOD.format(n=2))
    write(d, "broken.py", "import no_such_module_ehafdi_test\n")
    write(d, "raises.py", "def register(registry):\n    raise RuntimeError('boom in register')\n")
    write(d, "noreg.py", "X = 1\n")
    write(d, "exits.py", "import sys\nsys.exit('bye')\n")  # must not end the process
    # registers one estimator, then fails: the first must be rolled back
    write(
        d,
        "half.py",
        GOOD.format(n=3).replace(
            "    registry.add(Good)", "    registry.add(Good)\n    raise ValueError('half way')"
        ),
    )
    write(d, "_private.py", "raise SystemExit('must not be imported')\n")
    write(d, "notes.txt", "not python\n")
    return d


def test_directory_plugins_load_and_failures_are_recorded_by_name(plugin_dir):
    reg = load_registry([plugin_dir], entry_points=False, env=False)
    assert reg.names() == ["G1", "G2"]  # sorted file order: broken, good, half, noreg, pkg, raises
    assert reg.info("G1").plugin == "good"
    assert reg.info("G1").origin == str((plugin_dir / "good.py").resolve())
    assert reg.info("G2").origin == str((plugin_dir / "pkg" / "__init__.py").resolve())
    errors = {e.plugin: e for e in reg.errors}
    assert set(errors) == {"broken", "raises", "noreg", "half", "exits"}
    assert "SystemExit: bye" in errors["exits"].message
    assert "ModuleNotFoundError" in errors["broken"].message
    assert "RuntimeError: boom in register" in errors["raises"].message
    assert "raises.py:2" in errors["raises"].message  # where, in the plugin
    assert "no register(registry)" in errors["noreg"].message
    assert "ValueError: half way" in errors["half"].message
    assert "G3" not in reg and "Rg3" not in reg.residual_names()  # rolled back
    for e in reg.errors:
        assert "\n" not in str(e) and e.plugin in str(e)
    # an unknown name mentions the plugins that failed
    with pytest.raises(PluginError, match=r"plugin 'raises' .* failed to load"):
        reg.get("Graises")


def test_directory_plugins_are_loaded_once_per_process(plugin_dir):
    r1 = load_registry([plugin_dir], entry_points=False, env=False)
    r2 = load_registry([plugin_dir], entry_points=False, env=False)
    assert r1.get("G1") is r2.get("G1")  # same class object: pickling and isinstance work


def test_missing_plugin_directory_is_an_error(tmp_path):
    with pytest.raises(PluginError, match=r"plugin directory '.*nope' \(from --plugins\) does not"):
        load_registry([tmp_path / "nope"], entry_points=False, env=False)
    f = write(tmp_path, "file.py", "")
    with pytest.raises(PluginError, match="is not a directory"):
        load_registry([f], entry_points=False, env=False)


def test_env_var_names_directories(tmp_path, monkeypatch):
    d1, d2 = tmp_path / "one", tmp_path / "two"
    write(d1, "p1.py", GOOD.format(n=11))
    write(d2, "p2.py", GOOD.format(n=12))
    monkeypatch.setenv("EHAFDI_PLUGINS", f"{d1}{os.pathsep}{os.pathsep}{d2}")
    assert load_registry(entry_points=False).names() == ["G11", "G12"]
    assert load_registry(entry_points=False, env=False).names() == []
    monkeypatch.setenv("EHAFDI_PLUGINS", str(tmp_path / "missing"))
    with pytest.raises(PluginError, match=r"from \$EHAFDI_PLUGINS"):
        load_registry(entry_points=False)


def test_nothing_is_imported_from_the_working_directory(tmp_path, monkeypatch):
    write(tmp_path, "register.py", "raise SystemExit('imported from cwd')\n")
    write(tmp_path, "plugin.py", GOOD.format(n=99))
    write(tmp_path, "ehafdi_plugins/p.py", GOOD.format(n=98))
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("EHAFDI_PLUGINS", raising=False)
    reg = load_registry()
    assert "G99" not in reg and "G98" not in reg
    assert all(str(tmp_path) not in e.origin for e in reg.entries())


def test_duplicate_residual_across_plugins_is_a_load_error_naming_both(tmp_path):
    d = tmp_path / "dup"
    write(d, "a_first.py", GOOD.format(n=5))
    write(d, "b_second.py", GOOD.format(n=5).replace('name = "G5"', 'name = "H5"'))
    reg = load_registry([d], entry_points=False, env=False)
    assert reg.names() == ["G5"]
    (err,) = reg.errors
    assert err.plugin == "b_second"
    assert "residual 'Rg5' is produced by two estimators: G5" in err.message
    assert "a_first.py" in err.message and "H5" in err.message


# --- entry points ---------------------------------------------------------------------------------


def test_entry_points_load_like_directories(monkeypatch):
    import types

    mod = types.ModuleType("ehafdi_test_ep_module")
    mod.register = lambda registry: registry.add(make_estimator("EP", ("Rep",)))
    monkeypatch.setitem(__import__("sys").modules, "ehafdi_test_ep_module", mod)
    group = registry_mod.ENTRY_POINT_GROUP
    eps = [
        metadata.EntryPoint("dekf", "ehafdi.estimators.dekf:register", group),
        metadata.EntryPoint("good", "ehafdi_test_ep_module:register", group),
        metadata.EntryPoint("mod", "ehafdi_test_ep_module", group),  # a module with register()
        metadata.EntryPoint("gone", "ehafdi_no_such_plugin_module:register", group),
    ]
    monkeypatch.setattr(registry_mod, "_entry_points", lambda: eps)
    reg = load_registry(env=False)
    assert reg.info("EP").plugin == "good"
    errors = {e.plugin: e.message for e in reg.errors}
    assert "ModuleNotFoundError" in errors["gone"]
    assert "already registered" in errors["mod"]  # the same class registered twice
    assert "dekf" not in errors


def test_builtins_come_from_the_ehafdi_entry_point():
    reg = load_registry(env=False)
    dekf = [e for e in reg.entries() if e.plugin == "dekf"]
    assert [e.name for e in dekf] == ["E1", "E2", "E3"]
    assert all(e.origin.startswith("ehafdi ") for e in dekf)
    assert [reg.owner_of(r) for r in ("Rx1", "B2", "K3")] == ["E1", "E2", "E3"]
    assert [c.name for c in reg.for_residuals(["K3", "Rx1", "Rp1"])] == ["E1", "E3"]


def test_builtins_load_without_an_installed_entry_point(monkeypatch):
    monkeypatch.setattr(registry_mod, "_entry_points", lambda: [])
    reg = load_registry(env=False)
    assert {"E1", "E2", "E3"} <= set(reg.names())
    assert reg.info("E1").plugin == "dekf"
