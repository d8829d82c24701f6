"""``dmadrive config show``: print the resolved configuration, as TOML that loads back.

``dmadrive config show > bench.toml`` then ``--config bench.toml`` gives the same
configuration: fields that are None (TOML has no null) are left out, and every such field
defaults to None, so leaving it out means the same thing.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import tomlkit
import typer

from ..config import Config, config_to_dict
from . import app
from .common import CONFIG_OPTION, JSON_OPTION, echo_json, get_config

config_app = typer.Typer(help="Show the resolved configuration.", no_args_is_help=True)
app.add_typer(config_app, name="config")


def _without_none(data: dict[str, Any]) -> dict[str, Any]:
    return {k: _without_none(v) if isinstance(v, dict) else v for k, v in data.items() if v is not None}


def config_toml(cfg: Config) -> str:
    """The configuration as TOML text that :func:`~dmadrive.config.load_config` reads back
    into an equal :class:`Config`."""
    return tomlkit.dumps(_without_none(config_to_dict(cfg)))


@config_app.command("show")
def show(config: Path = CONFIG_OPTION, json_out: bool = JSON_OPTION) -> None:
    """Print every section with defaults filled in, as TOML (or --json)."""
    cfg = get_config(config)
    if json_out:
        echo_json(config_to_dict(cfg))
        return
    typer.echo(config_toml(cfg), nl=False)
