"""``dmadrive config show``: print the resolved configuration."""

from __future__ import annotations

from pathlib import Path

import typer

from ..config import config_to_dict
from . import app
from .common import CONFIG_OPTION, JSON_OPTION, echo_json, get_config

config_app = typer.Typer(help="Show the resolved configuration.", no_args_is_help=True)
app.add_typer(config_app, name="config")


@config_app.command("show")
def show(config: Path = CONFIG_OPTION, json_out: bool = JSON_OPTION) -> None:
    """Print every section with defaults filled in."""
    data = config_to_dict(get_config(config))
    if json_out:
        echo_json(data)
        return
    for section, fields in data.items():
        _print_section(section, fields)


def _print_section(name: str, fields: dict) -> None:
    scalars = {k: v for k, v in fields.items() if not isinstance(v, dict) or not v or k == "options"}
    typer.echo(f"[{name}]")
    for k, v in scalars.items():
        typer.echo(f"  {k} = {v!r}")
    for k, v in fields.items():
        if isinstance(v, dict) and v and k != "options":
            _print_section(f"{name}.{k}", v)
