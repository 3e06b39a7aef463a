"""The ``ehafdi`` typer app: one module per command group, one error handler.

Each module named in ``COMMAND_MODULES`` exposes ``register(app: typer.Typer) -> None``.
"""

from __future__ import annotations

import importlib
import sys

import typer

from ehafdi.errors import ConfigError, EhafdiError

COMMAND_MODULES = [
    # one entry per line; each module is ehafdi.cli.<name> with a register(app) function
    "scenario",
    "simulate",
    "estimators",
    "residuals",
    "roc",
    "hyp",
    "bank",
    "dmatrix",
    "logic",
    "system",
    "design",
    "evaluate",
    "paper_report",
]

app = typer.Typer(
    name="ehafdi",
    help="Design and validate fault detection and isolation for an electro-hydraulic actuator.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _version(value: bool) -> None:
    if value:
        from importlib.metadata import PackageNotFoundError, version

        try:
            v = version("ehafdi")
        except PackageNotFoundError:  # running from a source tree that is not installed
            v = "(not installed: version unknown)"
        typer.echo(f"ehafdi {v}")
        raise typer.Exit()


@app.callback()
def _root(
    show_version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version and exit."
    ),
) -> None:
    """ehafdi: numba EHA plant, dual-EKF residuals, D-matrix, isolation logic, hypotheses, ROC."""


for _name in COMMAND_MODULES:
    importlib.import_module(f"ehafdi.cli.{_name}").register(app)


def fail(message: str) -> typer.Exit:
    """Print one red line on stderr and return the exit (code 2) to raise."""
    from rich.console import Console

    Console(stderr=True, highlight=False, soft_wrap=True).print(
        f"[red]error:[/red] {message}", markup=True
    )
    return typer.Exit(code=2)


def main() -> None:
    """Console-script entry point: run the app, turning every EhafdiError into one line + exit 2.

    The app runs in click's standalone mode, which already turns usage errors into a message and
    exit code 2 and ``typer.Exit`` into its code; only EhafdiError needs handling here. Any other
    exception is a bug in ehafdi and keeps its traceback. A :class:`ConfigError` that names a
    library parameter (``runs``) is printed naming the option that sets it (``--runs``).
    """
    try:
        app()
    except ConfigError as exc:
        from ehafdi.cli._common import PARAM_FLAGS

        flag = PARAM_FLAGS.get(exc.param or "")
        exc = exc.for_option(flag) if flag else exc
        if "raise max_memory" in str(exc):  # the library's parameter is this option here
            exc = ConfigError(str(exc).replace("raise max_memory", "raise --max-memory"))
        _print_error(exc)
        sys.exit(2)
    except EhafdiError as exc:
        _print_error(exc)
        sys.exit(2)
    except KeyboardInterrupt:  # outside typer's own handler
        sys.stderr.write("interrupted\n")
        sys.exit(130)
    except SystemExit as exc:
        if exc.code == 130:  # typer's exit for a KeyboardInterrupt: one line instead of none
            sys.stderr.write("interrupted\n")
        raise


HEAD_MAX = 400
"""Characters of an error's first line kept (a value echoed from a huge input is cut)."""

EXCERPT_WIDTH = 96
"""Columns of a source excerpt shown under an error (a window around the carets)."""


def error_text(exc: EhafdiError) -> str:
    """The text printed for ``exc`` (:func:`cut_message` of its rendering)."""
    return cut_message(exc.render())


def cut_message(rendered: str) -> str:
    """An error's text with its first line cut to :data:`HEAD_MAX` characters, and a source
    excerpt (line and carets) cut to a window of :data:`EXCERPT_WIDTH` columns around the
    carets, so a 1 MB source line is never echoed whole."""
    lines = rendered.split("\n")
    head = lines[0]
    if len(head) > HEAD_MAX:
        head = f"{head[:HEAD_MAX]}… ({len(head)} characters)"
    rest = lines[1:]
    if len(rest) == 2 and rest[1].strip().startswith("^") and len(rest[0]) > 4 + EXCERPT_WIDTH:
        text, carets = rest[0][4:], rest[1][4:]  # render() indents both by 4
        col = carets.index("^")
        width = len(carets) - col
        start = max(0, col - EXCERPT_WIDTH // 2)
        left = "…" if start > 0 else ""
        right = "…" if len(text) > start + EXCERPT_WIDTH else ""
        shown = text[start : start + EXCERPT_WIDTH]
        pad = len(left) + col - start
        rest = [
            f"    {left}{shown}{right}",
            "    " + " " * pad + "^" * max(1, min(width, EXCERPT_WIDTH - (col - start))),
        ]
    return "\n".join([head, *rest])


def _print_error(exc: EhafdiError) -> None:
    from rich.console import Console
    from rich.markup import escape

    Console(stderr=True, highlight=False, soft_wrap=True).print(
        f"[red]error:[/red] {escape(error_text(exc))}"
    )
