"""The ``dmadrive`` command line (typer).

Each command group lives in its own module and registers itself on :data:`app`. Every
command uses the simulated bench unless a config selects hardware, prints human output by
default and one JSON object with ``--json``. The exit codes and the one-line errors are
the policy of :mod:`dmadrive.cli.common` (every command is wrapped by its ``command``).
"""

from __future__ import annotations

import sys

import typer

from .. import __version__
from .common import apply_policy, run_cli

app = typer.Typer(
    name="dmadrive",
    help="Driver, simulated bench and experiments for a Dual Motor Actuator collision bench.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    # Plain text help: "[can]" in a help string is a TOML section, not rich markup.
    rich_markup_mode=None,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"dmadrive {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version and exit."
    ),
) -> None:
    """Without a bench config every command runs on the simulated bench."""


# Registration order is the order `dmadrive --help` lists the groups in.
from . import config_cmd  # noqa: E402,F401

for _name in ("predict", "bus", "prms", "sim", "run", "runs", "console", "identify", "tune"):
    try:
        __import__(f"{__name__}.{_name}")
    except ModuleNotFoundError as _exc:  # a group not built yet
        if _exc.name != f"{__name__}.{_name}":
            raise


# Every command, whichever module registered it, under the one exit-code policy.
apply_policy(app)


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``dmadrive`` console script: exit with the policy's code."""
    sys.exit(run_cli(app, argv))
