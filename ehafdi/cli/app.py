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


@app.callback()
def _root() -> None:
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
        _print_error(exc.for_option(flag) if flag else exc)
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


def _print_error(exc: EhafdiError) -> None:
    from rich.console import Console
    from rich.markup import escape

    Console(stderr=True, highlight=False, soft_wrap=True).print(
        f"[red]error:[/red] {escape(exc.render())}"
    )
