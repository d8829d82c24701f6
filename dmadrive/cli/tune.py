"""``dmadrive tune-observer``: the fastest collision observer that stays within ±10 N in free motion."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import typer

from .. import rt
from ..errors import UserError
from . import app
from .common import CONFIG_OPTION, JSON_OPTION, echo_json, get_config, parse_float_list

DEFAULT_PERIODS_MS = "1,2,5"
_WRITE_CONFIG_OPTION = typer.Option(
    None,
    "--write-config",
    help="write the tuned observers into this TOML config ([[observer.tuned]]; created if missing, other content kept)",
)
_OUT_OPTION = typer.Option(None, "--out", help="parent folder of the run folders (default ./runs)")


@app.command("tune-observer")
def tune_observer_cmd(
    period_ms: str = typer.Option(DEFAULT_PERIODS_MS, "--period-ms", help="control period(s), ms: one or a list 1,2,5"),
    config: Path = CONFIG_OPTION,
    write_config: Path = _WRITE_CONFIG_OPTION,
    repeats: int = typer.Option(1, "--repeats", min=1, help="free-motion runs per mode (each with its own noise)"),
    backend: str = typer.Option(None, "--backend", help="sim or hardware (default: the config's, else sim)"),
    out: Path = _OUT_OPTION,
    yes: bool = typer.Option(False, "--yes", help="hardware: do not ask for confirmation"),
    json_out: bool = JSON_OPTION,
) -> None:
    """Free-motion approaches on the configured bench; per period, the fastest observer whose
    estimate stays within ±free_motion_limit_n with the margin ([observer] tune_margin)."""
    from ..experiments.tune import tune_observer, write_tuned

    periods = parse_float_list(period_ms, "--period-ms")
    for p in periods:
        if not 0 < p <= 20:
            raise UserError(f"--period-ms: must be in (0, 20], got {p:g}")
    over: dict[str, Any] = {"experiment": {}, "backend": {}}
    if backend is not None:
        if backend not in ("sim", "hardware"):
            raise UserError(f"--backend: must be sim or hardware, got {backend!r}")
        over["backend"]["kind"] = backend
    if out is not None:
        over["experiment"]["out_dir"] = str(out)
    cfg = get_config(config, over)
    if cfg.backend.kind == "hardware" and not yes:
        if not sys.stdin.isatty():
            raise UserError("hardware backend: pass --yes to run without a confirmation prompt")
        typer.confirm(
            "Free-motion approaches on the REAL bench: remove the PRMS target from the link's path. "
            "The link will move at the trial speed. Area clear?",
            abort=True,
        )

    def progress(text: str) -> None:
        if not json_out:
            typer.echo(text, err=True)

    results, folder = rt.run(
        tune_observer(
            cfg, [p * 1e-3 for p in periods], Path(cfg.experiment.out_dir), repeats=repeats, progress=progress
        )
    )
    tuned = [t for t in (r.tuned() for r in results) if t is not None]
    if write_config is not None and tuned:
        write_tuned(write_config, tuned)
        get_config(write_config)  # what was written must load
    if json_out:
        echo_json(
            {
                "periods": [r.as_dict() for r in results],
                "run_dir": str(folder),
                "written_to": str(write_config) if write_config is not None and tuned else None,
            }
        )
    else:
        _print(results, folder, write_config if tuned else None)
    if len(tuned) < len(results):
        raise typer.Exit(1)


def _print(results: list[Any], folder: Path, written: Path | None) -> None:
    for r in results:
        typer.echo(
            f"T = {r.period_ms:g} ms: free-motion |estimate| must stay within ±{r.limit_n:g} N; "
            f"tuned below {r.threshold_n:g} N ({r.margin:.0%} margin)"
        )
        typer.echo("  time constant (cycles)  K (1/s)   worst band N  worst run")
        for tc, band in r.bands_n.items():
            mark = "  <- picked" if tc == r.time_constant_cycles else ""
            typer.echo(f"  {tc:>22g}  {1.0 / (tc * r.period_ms * 1e-3):>7.0f}   {band:>12.2f}  {r.worst_run[tc]}{mark}")
        if r.time_constant_cycles is None:
            typer.echo(f"  no candidate keeps the free-motion estimate below {r.threshold_n:g} N")
        else:
            typer.echo(
                f"  picked: {r.time_constant_cycles:g} cycles "
                f"({r.time_constant_cycles * r.period_ms:g} ms), free-motion band ±{r.free_motion_band_n:.2f} N"
            )
    typer.echo(f"run folder: {folder}")
    if written is not None:
        typer.echo(f"written to: {written} ([[observer.tuned]])")
