"""Helpers shared by the command modules: JSON output, config loading, error checks."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import typer

from ..config import Config, load_config
from ..errors import UserError

JSON_OPTION = typer.Option(False, "--json", help="Print one JSON object instead of human output.")
CONFIG_OPTION = typer.Option(None, "--config", help="Bench config (TOML). Default: the simulated bench.")


def _clean(obj: Any) -> Any:
    # JSON has no NaN/inf: emit null so every consumer can parse the output.
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    if hasattr(obj, "item") and callable(obj.item):  # numpy scalar
        return _clean(obj.item())
    return obj


def echo_json(obj: Any) -> None:
    typer.echo(json.dumps(_clean(obj), indent=2))


def get_config(path: Path | None, overrides: dict[str, Any] | None = None) -> Config:
    return load_config(path, overrides)


def parse_float_list(text: str, name: str) -> list[float]:
    """``"5,12,20"`` -> [5.0, 12.0, 20.0]; a bad item names the option."""
    out = []
    for item in text.split(","):
        item = item.strip()
        if not item:
            continue
        try:
            out.append(float(item))
        except ValueError:
            raise UserError(f"{name}: not a number: {item!r}") from None
    if not out:
        raise UserError(f"{name}: empty list")
    return out


def require_positive(value: float | None, name: str) -> None:
    if value is not None and not value > 0:
        raise UserError(f"{name}: must be > 0, got {value}")
