"""The one error tree of ehafdi.

::

    EhafdiError                 anything a user can cause; the CLI prints one line, exit code 2
    ├── ConfigError             a scenario / option value is wrong (names the key path and the value)
    ├── PluginError             an estimator plugin failed to load, register or run (names the plugin)
    │   └── PluginLoadError     one plugin that could not be loaded (collected by the registry)
    ├── HypothesisError         a hypothesis text or .hyp file is wrong (carries a source span)
    ├── BankError               the residual bank cannot be read or written (names the path)
    └── ExecutorError           a Monte Carlo executor cannot be reached or failed (names the address)

Any other exception escaping to the CLI is a bug in ehafdi and keeps its traceback.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

__all__ = [
    "BankError",
    "ConfigError",
    "EhafdiError",
    "ExecutorError",
    "HypothesisError",
    "PluginError",
    "PluginLoadError",
    "Span",
]


def one_line(text: str) -> str:
    """``text`` with every non-printable character escaped as Python writes it (``\\n``,
    ``\\x1b``, ``\\u2028``): a value echoed from the user's input (a path holding a newline, a
    terminal escape) cannot split an error line or reach the terminal raw."""
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


class EhafdiError(Exception):
    """Base class of every error a user can cause."""

    def render(self) -> str:
        """The message as the CLI prints it: one line (:func:`one_line`); a
        :class:`HypothesisError` adds a two-line source excerpt under it."""
        return one_line(str(self))


class ConfigError(EhafdiError, ValueError):
    """A configuration value is wrong: unknown key, wrong type, non-physical value.

    Parameters
    ----------
    message
        What is wrong and what was expected. When ``param`` is given the message starts with
        it (``"runs 1: expected an integer >= 2"``).
    param
        The library parameter (or scenario key) the message names, if any; the CLI renames it to
        its option with :meth:`for_option`.
    """

    def __init__(self, message: str, *, param: str | None = None) -> None:
        super().__init__(message)
        self.param = param

    def __reduce__(self) -> tuple[Any, ...]:  # keep ``param`` across processes
        return (_config_error, (str(self), self.param))

    def for_option(self, option: str) -> ConfigError:
        """The same error naming ``option`` (a CLI flag) where the message names ``param``."""
        text = str(self)
        if self.param and text.startswith(self.param):
            text = option + text[len(self.param) :]
        return ConfigError(text, param=self.param)


def _config_error(message: str, param: str | None) -> ConfigError:
    return ConfigError(message, param=param)


class PluginError(EhafdiError):
    """An estimator plugin failed to import, register or produce valid residuals."""


class PluginLoadError(PluginError):
    """A plugin that could not be loaded: its name, where it is, and why.

    The registry collects these (``Registry.errors``) instead of raising them, so that one broken
    plugin does not hide the others; ``ehafdi estimators`` reports them.
    """

    def __init__(self, plugin: str, origin: str, message: str) -> None:
        super().__init__(plugin, origin, message)
        self.plugin, self.origin, self.message = plugin, origin, message

    def __str__(self) -> str:
        return f"plugin {self.plugin!r} ({self.origin}) failed to load: {self.message}"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, PluginLoadError) and self.as_dict() == other.as_dict()

    def __hash__(self) -> int:
        return hash((self.plugin, self.origin, self.message))

    def as_dict(self) -> dict[str, str]:
        """``{"plugin", "origin", "error"}`` (what ``ehafdi estimators --json`` prints)."""
        return {"plugin": self.plugin, "origin": self.origin, "error": self.message}


class BankError(EhafdiError):
    """The residual bank cache cannot be used (not writable, unreadable)."""


class ExecutorError(EhafdiError):
    """A Monte Carlo executor (process pool, Dask scheduler) cannot be used."""


@dataclass(frozen=True)
class Span:
    """A half-open character range ``[start, end)`` in a source text, with 1-based line/column."""

    start: int
    end: int
    line: int
    column: int


class HypothesisError(EhafdiError):
    """An error in a hypothesis expression or a ``.hyp`` file, located by a :class:`Span`.

    Parameters
    ----------
    message
        What is wrong and what was expected.
    span
        Where, in ``source``; ``None`` when no position is known.
    source
        The whole text the span refers to.
    filename
        Shown in the ``file:line:col:`` prefix; ``"<hypothesis>"`` for inline text.
    """

    def __init__(
        self,
        message: str,
        span: Span | None = None,
        source: str | None = None,
        filename: str | None = None,
    ) -> None:
        super().__init__(message)
        self.message = message
        self.span = span
        self.source = source
        self.filename = filename or "<hypothesis>"

    def __str__(self) -> str:
        if self.span is None:
            return f"{self.filename}: {self.message}"
        return f"{self.filename}:{self.span.line}:{self.span.column}: {self.message}"

    def render(self) -> str:
        head = one_line(str(self))
        if self.span is None or self.source is None:
            return head
        lines = self.source.splitlines() or [""]
        idx = min(self.span.line - 1, len(lines) - 1)
        text = lines[idx] if idx >= 0 else ""
        width = max(1, min(self.span.end - self.span.start, len(text) - self.span.column + 1))
        carets = " " * (self.span.column - 1) + "^" * width
        return f"{head}\n    {text}\n    {carets}"
