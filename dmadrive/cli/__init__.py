"""The ``dmadrive`` command line (typer).

Each command group lives in its own module and registers itself on :data:`app`. Every
command uses the simulated bench unless a config selects hardware, prints human output by
default and one JSON object with ``--json``. A :class:`~dmadrive.errors.UserError` ends the
program with its message on one line and exit status 2, without a traceback.
"""

from __future__ import annotations

import sys

import typer

from .. import __version__
from ..errors import UserError

app = typer.Typer(
    name="dmadrive",
    help="Driver, simulated bench and experiments for a Dual Motor Actuator collision bench.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"dmadrive {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version and exit."),
) -> None:
    """Without a bench config every command runs on the simulated bench."""


# Registration order is the order `dmadrive --help` lists the groups in.
from . import config_cmd  # noqa: E402,F401

for _name in ("predict", "bus", "prms", "sim", "run", "runs", "console"):
    try:
        __import__(f"{__name__}.{_name}")
    except ModuleNotFoundError as _exc:  # a group not built yet
        if _exc.name != f"{__name__}.{_name}":
            raise


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``dmadrive`` console script.

    Usage errors are click's (exit 2, with the usage line); a :class:`UserError` from a
    command is one line on stderr and exit 2; Ctrl-C is exit 130."""
    try:
        app(args=argv, standalone_mode=True)
    except UserError as exc:
        typer.echo(f"error: {exc}", err=True)
        sys.exit(2)
    except KeyboardInterrupt:
        typer.echo("interrupted", err=True)
        sys.exit(130)
