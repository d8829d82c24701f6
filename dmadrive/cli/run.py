"""``dmadrive run sda-sun|sda-ring|dma|sampling-rate|all``: the experiments of the study."""

from __future__ import annotations

import asyncio
import sys
from enum import Enum
from pathlib import Path
from typing import Any

import typer

from ..errors import UserError
from ..model.params import Mode
from . import app
from .common import CONFIG_OPTION, JSON_OPTION, echo_json, get_config, parse_float_list


class Kind(str, Enum):
    sda_sun = "sda-sun"
    sda_ring = "sda-ring"
    dma = "dma"
    sampling_rate = "sampling-rate"
    all = "all"


def _gammas(values: list[str] | None) -> list[float] | None:
    if not values:
        return None
    out: list[float] = []
    for v in values:
        out += parse_float_list(v, "--gamma")
    for g in out:
        if not 0.0 <= g <= 1.0:
            raise UserError(f"--gamma: must be in [0, 1], got {g:g}")
    return out


@app.command("run")
def run(
    kind: Kind = typer.Argument(..., help="sda-sun, sda-ring, dma, sampling-rate, or all (the campaign)"),
    backend: str = typer.Option(None, "--backend", help="sim or hardware (default: the config's, else sim)"),
    config: Path = CONFIG_OPTION,
    speed: float = typer.Option(None, "--speed", help="tip speed at contact, m/s (default 0.4)"),
    gamma: list[str] = typer.Option(None, "--gamma", help="γ for dma; repeat or give a list: --gamma 0,0.2,0.5"),
    period_ms: float = typer.Option(None, "--period-ms", help="control period, ms (1, 2, 5)"),
    k_h: float = typer.Option(None, "--k-h", help="PRMS spring stiffness, N/m (default 10 000)"),
    repeats: int = typer.Option(1, "--repeats", min=1, help="trials per setting"),
    clock: str = typer.Option(None, "--clock", help="sim: lockstep (default) or realtime"),
    out: Path = typer.Option(None, "--out", help="parent folder of the run folders (default ./runs)"),
    yes: bool = typer.Option(False, "--yes", help="hardware: do not ask for confirmation"),
    no_plots: bool = typer.Option(False, "--no-plots", help="skip the PNG plots"),
    telemetry: str = typer.Option(None, "--telemetry", help="live telemetry (127.0.0.1): auto, on, off"),
    json_out: bool = JSON_OPTION,
) -> None:
    """Run an experiment and print its table (or --json). Without a config: the simulated bench."""
    over: dict[str, Any] = {"experiment": {}, "target": {}, "sim": {}, "backend": {}}
    if telemetry is not None:
        if telemetry not in ("auto", "on", "off"):
            raise UserError(f"--telemetry: must be auto, on or off, got {telemetry!r}")
        over["telemetry"] = {"mode": telemetry}
    if speed is not None:
        over["experiment"]["speed_m_s"] = speed
    if period_ms is not None:
        over["experiment"]["period_ms"] = period_ms
    if k_h is not None:
        over["target"]["k_h_n_per_m"] = k_h
    if clock is not None:
        if clock not in ("lockstep", "realtime"):
            raise UserError(f"--clock: must be lockstep or realtime, got {clock!r}")
        over["sim"]["clock"] = clock
    if backend is not None:
        if backend not in ("sim", "hardware"):
            raise UserError(f"--backend: must be sim or hardware, got {backend!r}")
        over["backend"]["kind"] = backend
    if out is not None:
        over["experiment"]["out_dir"] = str(out)
    cfg = get_config(config, over)
    gammas = _gammas(gamma)
    if gammas is not None and kind is not Kind.dma:
        raise UserError("--gamma: only for `dmadrive run dma`")
    if cfg.backend.kind == "hardware" and not yes:
        if not sys.stdin.isatty():
            raise UserError("hardware backend: pass --yes to run without a confirmation prompt")
        typer.confirm(
            f"Run {kind.value} on the REAL bench ({cfg.can.interface}:{cfg.can.channel}); the link will move "
            f"and hit the target at {cfg.experiment.speed_m_s} m/s. Area clear?", abort=True,
        )
    result = _run(kind, cfg, gammas, repeats, quiet=json_out)
    plots = [] if no_plots else _plots(result)
    result.plots = plots
    if json_out:
        echo_json({"trials": [t.as_dict() for t in result.trials], "run_dir": str(result.run_dir),
                   "plots": [str(p) for p in plots]})
        return
    from ..experiments.report import trials_table

    typer.echo("")
    typer.echo(trials_table(result.trials))
    typer.echo(f"\nrun folder: {result.run_dir}")
    for p in plots:
        typer.echo(f"plot: {p}")


def _plots(result: Any) -> list[Path]:
    from ..experiments.report import plot_experiment

    return plot_experiment(result.trials, result.run_dir)


def _run(kind: Kind, cfg: Any, gammas: list[float] | None, repeats: int, *, quiet: bool) -> Any:
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from .. import experiments as ex

    out_dir = Path(cfg.experiment.out_dir)
    bar = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                   transient=False, disable=quiet, console=Console(stderr=True))
    task = bar.add_task(kind.value, total=None)

    def progress(done: int, total: int, spec: Any, trial: Any) -> None:
        desc = f"{kind.value}: {spec.name}" if trial is None else f"{kind.value}: {trial.mode} {trial.status}"
        bar.update(task, completed=done, total=total, description=desc)

    async def main() -> Any:
        if kind is Kind.all:
            return await ex.run_campaign(cfg, out_dir, repeats=repeats, progress=progress)
        if kind is Kind.sampling_rate:
            return await ex.run_sampling_rate(cfg, out_dir, repeats=repeats, progress=progress)
        if kind is Kind.dma:
            return await ex.run_dma(cfg, gammas or [cfg.experiment.gamma], out_dir, repeats=repeats, progress=progress)
        return await ex.run_sda(cfg, Mode(kind.value), out_dir, repeats=repeats, progress=progress)

    with bar:
        return asyncio.run(main())
