"""The estimator registry: built-ins and third-party plugins load the same way.

A *plugin* is a module (or package) exposing ``register(registry)``, which calls
``registry.add(EstimatorClass)`` once per estimator. Plugins come from two places only:

1. the entry-point group ``ehafdi.estimators`` of installed distributions (the built-in dual EKFs
   are the entry point ``dekf = "ehafdi.estimators.dekf:register"`` of the ``ehafdi`` package);
2. plugin directories the user names (``--plugins DIR``, repeatable, or the environment variable
   ``EHAFDI_PLUGINS``, ``os.pathsep``-separated): every ``*.py`` file and every package
   (folder with ``__init__.py``) directly inside, names starting with ``_`` or ``.`` skipped.

Nothing is imported from the working directory unless it is named, and no directory is put on
``sys.path``. A plugin that fails to import, has no ``register``, or whose ``register`` raises is
recorded in :attr:`Registry.errors` (with what it had added rolled back) and the others still work.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import os
import sysconfig
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from types import ModuleType
from typing import Any

from ehafdi.errors import PluginError, PluginLoadError
from ehafdi.estimators.base import Estimator, EstimatorConfig, import_plugin_file

__all__ = [
    "ENTRY_POINT_GROUP",
    "ENV_VAR",
    "EstimatorInfo",
    "PluginLoadError",
    "Registry",
    "load_registry",
    "plugin_dirs_from_env",
]

ENTRY_POINT_GROUP = "ehafdi.estimators"
ENV_VAR = "EHAFDI_PLUGINS"


@dataclass(frozen=True)
class EstimatorInfo:
    """Where a registered estimator came from.

    Attributes
    ----------
    cls
        The estimator class.
    plugin
        The plugin that registered it: the entry-point name (``"dekf"``), the module stem of a
        directory plugin, or ``"<direct>"`` for a direct :meth:`Registry.add`.
    origin
        The distribution (``"ehafdi 0.1.0"``) or the file path of the plugin.
    """

    cls: type[Estimator]
    plugin: str
    origin: str

    @property
    def name(self) -> str:
        return self.cls.name

    def as_dict(self) -> dict[str, Any]:
        """A JSON-ready summary (what ``ehafdi estimators --json`` prints)."""
        return {
            "name": self.cls.name,
            "plugin": self.plugin,
            "origin": self.origin,
            "class": f"{self.cls.__module__}.{self.cls.__qualname__}",
            "consumes": list(self.cls.consumes),
            "residuals": list(self.cls.residuals),
            "config": _config_defaults(self.cls),
            "presets": sorted(getattr(self.cls.Config, "PRESETS", {"default": {}})),
            "units": {r: self.cls.unit_of(r) for r in self.cls.residuals},
            "descriptions": dict(getattr(self.cls, "descriptions", {})),
        }


def _config_defaults(cls: type[Estimator]) -> dict[str, Any]:
    """Default config values, JSON-ready (numbers, strings, lists, None; anything else as repr)."""

    def plain(v: Any) -> Any:
        if isinstance(v, (list, tuple)):
            return [plain(x) for x in v]
        if v is None or isinstance(v, (bool, int, str)):
            return v
        if isinstance(v, float) and math.isfinite(v):
            return v
        return repr(v)

    try:
        return {k: plain(v) for k, v in dataclasses.asdict(cls.Config()).items()}
    except Exception as exc:  # reported, not raised: listing must work on a broken plugin
        return {"<error>": f"{type(exc).__name__}: {exc}"}


def _validate_class(cls: Any, who: str) -> None:
    """The declarative part of the contract, checked at registration."""
    if not (isinstance(cls, type) and issubclass(cls, Estimator)):
        raise PluginError(f"{who}: registry.add() takes an Estimator subclass, got {cls!r}")
    label = f"{who}: estimator class {cls.__qualname__}"
    name = getattr(cls, "name", None)
    if not isinstance(name, str) or not name.isidentifier():
        raise PluginError(
            f"{label} needs a class attribute name that is an identifier, got {name!r}"
        )
    if getattr(cls, "__abstractmethods__", None):
        raise PluginError(f"{label} ({name}) does not implement {sorted(cls.__abstractmethods__)}")
    for attr in ("consumes", "residuals"):
        val = getattr(cls, attr, None)
        if not (isinstance(val, tuple) and all(isinstance(s, str) and s for s in val)):
            raise PluginError(
                f"{label} ({name}) needs {attr} as a tuple of non-empty strings, got {val!r}"
            )
    if not cls.residuals:
        raise PluginError(f"{label} ({name}) declares no residuals")
    if len(set(cls.residuals)) != len(cls.residuals):
        raise PluginError(f"{label} ({name}) declares a residual twice: {list(cls.residuals)}")
    bad = [r for r in cls.residuals if not r.isidentifier()]
    if bad:
        raise PluginError(
            f"{label} ({name}): residual names must be identifiers (hypotheses name them), "
            f"got {bad}"
        )
    config = getattr(cls, "Config", None)
    if not (
        isinstance(config, type)
        and issubclass(config, EstimatorConfig)
        and dataclasses.is_dataclass(config)
        and config.__dataclass_params__.frozen  # type: ignore[attr-defined]
    ):
        raise PluginError(
            f"{label} ({name}): Config must be a frozen dataclass subclassing EstimatorConfig, "
            f"got {config!r}"
        )
    if "PRESETS" in vars(cls):
        raise PluginError(
            f"{label} ({name}): PRESETS is set on the Estimator class, where nothing reads it; "
            f"expected it on its Config class ({name}.Config.PRESETS)"
        )
    for preset in getattr(config, "PRESETS", {}):
        if preset == "default":  # Config() itself: the contract check builds and names it
            continue
        try:
            config.preset(preset)
        except Exception as exc:  # a preset that cannot be built is the plugin's bug
            raise PluginError(f"{label} ({name}): preset {preset!r} is invalid: {exc}") from None
    for attr in ("units", "descriptions"):
        val = getattr(cls, attr, {})
        if not (
            isinstance(val, Mapping)
            and all(isinstance(k, str) and isinstance(v, str) for k, v in val.items())
        ):
            raise PluginError(f"{label} ({name}): {attr} must map residual names to text")
        extra = sorted(set(val) - set(cls.residuals))
        if extra:
            raise PluginError(
                f"{label} ({name}): {attr} names {extra}, which it does not produce "
                f"(residuals: {list(cls.residuals)})"
            )


class Registry:
    """Name → estimator class, with the residual each produces and where each came from.

    ``Registry()`` is empty; :func:`load_registry` fills one from entry points and plugin
    directories. Residual names are unique across the registry, so every residual has one owner.
    """

    def __init__(self) -> None:
        self._entries: dict[str, EstimatorInfo] = {}
        self._owners: dict[str, str] = {}
        self.errors: list[PluginLoadError] = []
        self._plugin = "<direct>"
        self._origin = "<direct>"

    # Registration -------------------------------------------------------------------------------
    def add(self, cls: type[Estimator]) -> type[Estimator]:
        """Register an estimator class (returns it, so it also works as a decorator).

        Raises
        ------
        PluginError
            The class breaks the declarative contract, its name is taken, or one of its residual
            names is produced by an estimator already registered (naming both).
        """
        who = f"plugin {self._plugin!r} ({self._origin})"
        _validate_class(cls, who)
        if cls.name in self._entries:
            other = self._entries[cls.name]
            raise PluginError(
                f"{who}: estimator name {cls.name!r} is already registered by plugin "
                f"{other.plugin!r} ({other.origin})"
            )
        for r in cls.residuals:
            if r in self._owners:
                other = self._entries[self._owners[r]]
                raise PluginError(
                    f"residual {r!r} is produced by two estimators: {other.name} "
                    f"(plugin {other.plugin!r}, {other.origin}) and {cls.name} "
                    f"(plugin {self._plugin!r}, {self._origin})"
                )
        self._entries[cls.name] = EstimatorInfo(cls, self._plugin, self._origin)
        for r in cls.residuals:
            self._owners[r] = cls.name
        return cls

    def load_plugin(self, plugin: str, origin: str, register: Callable[[Registry], Any]) -> bool:
        """Call one plugin's ``register(self)``; on failure record a :class:`~ehafdi.errors.PluginLoadError`.

        What the plugin had added before failing is removed again, so a plugin is in the
        registry entirely or not at all. Returns True when it loaded.
        """
        entries, owners = dict(self._entries), dict(self._owners)
        self._plugin, self._origin = plugin, origin
        try:
            register(self)
        except (Exception, SystemExit) as exc:  # a plugin's bug must not stop the others
            self._entries, self._owners = entries, owners
            self.errors.append(PluginLoadError(plugin, origin, _describe(exc)))
            return False
        finally:
            self._plugin = self._origin = "<direct>"
        return True

    # Look-up ------------------------------------------------------------------------------------
    def names(self) -> list[str]:
        """Registered estimator names, in registration order."""
        return list(self._entries)

    def __contains__(self, name: object) -> bool:
        return name in self._entries

    def __len__(self) -> int:
        return len(self._entries)

    def info(self, name: str) -> EstimatorInfo:
        """Class, plugin and origin of estimator ``name`` (unknown → :class:`PluginError`)."""
        try:
            return self._entries[name]
        except KeyError:
            raise PluginError(self._unknown("estimator", name, self.names())) from None

    def get(self, name: str) -> type[Estimator]:
        """The class of estimator ``name``; unknown → PluginError listing the known ones."""
        return self.info(name).cls

    def origin(self, name: str) -> str:
        """Distribution or file that registered ``name``."""
        return self.info(name).origin

    def entries(self) -> list[EstimatorInfo]:
        """All registered estimators with their origins, in registration order."""
        return list(self._entries.values())

    def residual_names(self) -> list[str]:
        """Every residual any registered estimator produces, in registration order."""
        return list(self._owners)

    def owner_of(self, residual: str) -> str:
        """Name of the estimator producing ``residual`` (unknown → PluginError)."""
        try:
            return self._owners[residual]
        except KeyError:
            raise PluginError(self._unknown("residual", residual, self.residual_names())) from None

    def for_residuals(self, residual_names: Iterable[str]) -> list[type[Estimator]]:
        """The fewest estimators producing all of ``residual_names``, in registration order.

        Residual names are unique in a registry, so this is the set of their owners.
        """
        wanted = {self.owner_of(r) for r in residual_names}
        return [info.cls for name, info in self._entries.items() if name in wanted]

    def _unknown(self, what: str, name: str, known: Sequence[str]) -> str:
        msg = f"unknown {what} {name!r}"
        close = difflib.get_close_matches(name, known, n=1)
        if close:
            msg += f" (did you mean {close[0]!r}?)"
        msg += f"; known {what}s: {', '.join(known) if known else '(none)'}"
        if self.errors:
            msg += "; " + "; ".join(str(e) for e in self.errors)
        return msg

    def __repr__(self) -> str:
        return f"Registry({self.names()}, errors={len(self.errors)})"


_STDLIB = sysconfig.get_paths()["stdlib"]


def _describe(exc: BaseException) -> str:
    """``Type: message`` plus the plugin file and line where it was raised, one line."""
    tb = exc.__traceback__
    where = ""
    while tb is not None:
        frame_file = tb.tb_frame.f_code.co_filename
        # The innermost frame outside this loader and importlib: usually the plugin's line.
        ours = frame_file.replace(os.sep, "/").endswith("ehafdi/estimators/registry.py")
        if not ours and not frame_file.startswith(("<frozen", _STDLIB)):
            where = f" [{frame_file}:{tb.tb_lineno}]"
        tb = tb.tb_next
    text = " ".join(str(exc).split()) if not isinstance(exc, PluginError) else str(exc)
    return f"{type(exc).__name__}: {text}{where}"


# Directory plugins --------------------------------------------------------------------------------
# Loaded modules are kept by (path, mtime) so that repeated load_registry() calls in one process
# return the same class objects (pickling to forked workers and isinstance checks rely on it).


def plugin_dirs_from_env(environ: dict[str, str] | None = None) -> list[str]:
    """The directories named in ``EHAFDI_PLUGINS`` (``os.pathsep``-separated; empty parts ignored)."""
    value = (os.environ if environ is None else environ).get(ENV_VAR, "")
    return [p for p in value.split(os.pathsep) if p.strip()]


def _dir_plugin_files(directory: Path) -> list[tuple[str, Path]]:
    found = []
    for child in sorted(directory.iterdir()):
        if child.name.startswith(("_", ".")):
            continue
        if child.is_file() and child.suffix == ".py":
            found.append((child.stem, child))
        elif child.is_dir() and (child / "__init__.py").is_file():
            found.append((child.name, child / "__init__.py"))
    return found


def _register_of(module: ModuleType) -> Callable[[Registry], Any]:
    register = getattr(module, "register", None)
    if not callable(register):
        raise AttributeError(f"module {module.__name__!r} has no register(registry) function")
    return register


def _load_dir(registry: Registry, directory: str | os.PathLike[str], source: str) -> None:
    path = Path(directory).expanduser()
    if not path.is_dir():
        what = "does not exist" if not path.exists() else "is not a directory"
        raise PluginError(f"plugin directory {str(directory)!r} ({source}) {what}")
    for stem, file in _dir_plugin_files(path):
        origin = str(file.resolve())
        try:
            module = import_plugin_file(stem, file)
            register = _register_of(module)
        except (Exception, SystemExit) as exc:
            registry.errors.append(PluginLoadError(stem, origin, _describe(exc)))
            continue
        registry.load_plugin(stem, origin, register)


# Entry points -------------------------------------------------------------------------------------
def _entry_points() -> list[metadata.EntryPoint]:
    eps = metadata.entry_points(group=ENTRY_POINT_GROUP)
    seen: set[tuple[str, str]] = set()
    unique = []
    for ep in eps:  # a package found twice on sys.path lists its entry points twice
        if (ep.name, ep.value) not in seen:
            seen.add((ep.name, ep.value))
            unique.append(ep)
    return unique


def _ep_origin(ep: metadata.EntryPoint) -> str:
    dist = getattr(ep, "dist", None)
    if dist is None:
        return f"entry point {ep.value}"
    return f"{dist.metadata['Name']} {dist.version}"


def _load_entry_points(registry: Registry) -> None:
    eps = _entry_points()
    if not any(ep.value.startswith("ehafdi.estimators.dekf") for ep in eps):
        # Running from a source tree without `pip install -e .`: load the built-ins through the
        # same register() call the entry point would make.
        eps = [
            metadata.EntryPoint("dekf", "ehafdi.estimators.dekf:register", ENTRY_POINT_GROUP),
            *eps,
        ]
    for ep in eps:
        origin = _ep_origin(ep)
        try:
            obj = ep.load()
            register = obj if callable(obj) else _register_of(obj)
        except (Exception, SystemExit) as exc:
            registry.errors.append(PluginLoadError(ep.name, origin, _describe(exc)))
            continue
        registry.load_plugin(ep.name, origin, register)


def load_registry(
    plugin_dirs: Sequence[str | os.PathLike[str]] = (),
    *,
    entry_points: bool = True,
    env: bool = True,
) -> Registry:
    """A registry with every installed and every named plugin.

    Parameters
    ----------
    plugin_dirs
        Plugin directories to load (``--plugins DIR``), after the entry points.
    entry_points
        Load the ``ehafdi.estimators`` entry points (the built-ins among them).
    env
        Also load the directories named in ``EHAFDI_PLUGINS`` (before ``plugin_dirs``).

    Raises
    ------
    PluginError
        A named plugin directory does not exist (a broken plugin *inside* one is recorded in
        :attr:`Registry.errors` instead).
    """
    registry = Registry()
    if entry_points:
        _load_entry_points(registry)
    dirs: list[tuple[str | os.PathLike[str], str]] = []
    if env:
        dirs += [(d, f"from ${ENV_VAR}") for d in plugin_dirs_from_env()]
    dirs += [(d, "from --plugins") for d in plugin_dirs]
    for d, source in dirs:
        _load_dir(registry, d, source)
    return registry
