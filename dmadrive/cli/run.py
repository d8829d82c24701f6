"""``dmadrive run sda-sun|sda-ring|dma|sampling-rate|all``: the experiments of the study.

Exit code (the policy of :mod:`.common`): 0 when every trial completed, 1 when one did
not (aborted, invalid, failed), 2 for bad input or a start-up error, 130/143/129 when
stopped by SIGINT/SIGTERM/SIGHUP (the running trial stops through its safe stop and its
``status.json`` says "aborted", reason "interrupted" or "terminated").
"""

from __future__ import annotations

import sys
import time
from enum import Enum
from pathlib import Path
from typing import Any

import typer

from .. import rt
from ..errors import UserError
from ..model.params import Mode
from . import app
from .common import (
    CONFIG_OPTION,
    JSON_OPTION,
    CommandFailed,
    Interrupted,
    bench_overrides,
    echo_json,
    file_names,
    get_config,
    parse_float_list,
    writable_dir,
)


class Kind(str, Enum):
    sda_sun = "sda-sun"
    sda_ring = "sda-ring"
    dma = "dma"
    sampling_rate = "sampling-rate"
    all = "all"
    ball_drop = "ball-drop"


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


def bus_named_but_unused(config: Path | None, backend_opt: str | None, kind: str) -> str | None:
    """Why a config that names a bus must not run on the in-process simulated bench, or None.

    A file that sets ``[can]`` or ``[prms] url`` means a bench on a wire (the real one, or
    ``dmadrive sim serve``); running it on the in-process bench instead would report
    results of a bench the user did not point at. So with such a file the backend must be
    chosen: ``[backend] kind`` in the file or ``--backend``."""
    if config is None or backend_opt is not None or kind != "sim" or file_names(config, "backend", "kind"):
        return None
    named = [
        name
        for name, present in (("[can]", file_names(config, "can")), ("[prms] url", file_names(config, "prms", "url")))
        if present
    ]
    if not named:
        return None
    return (
        f'{config} names a bus ({" and ".join(named)}) but no backend: add [backend] kind = "hardware" '
        f"(or --backend hardware) to run on it, or --backend sim to run on the in-process simulated bench"
    )


@app.command("run")
def run(
    kind: Kind = typer.Argument(..., help="sda-sun, sda-ring, dma, sampling-rate, all (the campaign), or ball-drop"),
    backend: str = typer.Option(
        None, "--backend", help="sim or hardware (default: the config's [backend] kind, else sim)"
    ),
    config: Path = CONFIG_OPTION,
    speed: float = typer.Option(
        None,
        "--speed",
        help="tip speed at contact, m/s (default 0.4, the bench's; `predict` defaults to 0.5, "
        "the falling-mass study's)",
    ),
    gamma: list[str] = typer.Option(
        None, "--gamma", help="γ for dma; repeat or give a list: --gamma 0,0.2,0.5 (default γ_opt)"
    ),
    period_ms: float = typer.Option(None, "--period-ms", help="control period, ms: 1, 2, 5 (default 1)"),
    k_h: float = typer.Option(
        None, "--k-h", help="PRMS spring stiffness, N/m (default 10 000, the bench's; `predict` defaults to 50 000)"
    ),
    repeats: int = typer.Option(
        1, "--repeats", min=1, help="trials per setting; repeat r runs with seed [sim] seed + r"
    ),
    clock: str = typer.Option(None, "--clock", help="sim: lockstep (default) or realtime"),
    reaction: str = typer.Option(
        None,
        "--reaction",
        help="cutoff (torque zero just before contact) or "
        "on-detection (track through contact, zero once detected); default: "
        "on-detection for sampling-rate, cutoff otherwise",
    ),
    out: Path = typer.Option(None, "--out", help="parent folder of the run folders (default ./runs)"),
    yes: bool = typer.Option(False, "--yes", help="hardware: do not ask for confirmation"),
    no_plots: bool = typer.Option(False, "--no-plots", help="skip the PNG plots"),
    mass: float = typer.Option(None, "--mass", help="ball-drop: the dropped mass, kg"),
    height: float = typer.Option(None, "--height", help="ball-drop: drop height, m (or --speed at contact)"),
    timeout: float = typer.Option(10.0, "--timeout", help="ball-drop: how long to wait for the drop, s"),
    jobs: int = typer.Option(None, "--jobs", help="all: lockstep trials in N processes (default: the core count)"),
    telemetry: str = typer.Option(None, "--telemetry", help="live telemetry (127.0.0.1): auto, on, off"),
    json_out: bool = JSON_OPTION,
) -> None:
    """Run an experiment and print its table (or --json). Without a config: the simulated bench.

    Exit 0 when every trial completed, 1 when one did not, 2 for bad input or set-up."""
    if kind is Kind.ball_drop:  # the PRMS alone, no motors: its own options and output
        from .ball_drop import ball_drop_command

        ball_drop_command(
            config=config,
            backend=backend,
            mass=mass,
            height=height,
            speed=speed,
            k_h=k_h,
            clock=clock,
            out=out,
            timeout_s=timeout,
            no_plots=no_plots,
            json_out=json_out,
        )
        return
    if mass is not None or height is not None:
        raise UserError("--mass, --height: only for `dmadrive run ball-drop`")
    over = bench_overrides(k_h=k_h, clock=clock, backend=backend, out=out)
    if telemetry is not None:
        if telemetry not in ("auto", "on", "off"):
            raise UserError(f"--telemetry: must be auto, on or off, got {telemetry!r}")
        over["telemetry"] = {"mode": telemetry}
    if speed is not None:
        over["experiment"]["speed_m_s"] = speed
    if period_ms is not None:
        over["experiment"]["period_ms"] = period_ms
    if reaction is not None:
        if reaction not in ("cutoff", "on-detection"):
            raise UserError(f"--reaction: must be cutoff or on-detection, got {reaction!r}")
        over["experiment"]["reaction"] = reaction
    cfg = get_config(config, over)
    why = bus_named_but_unused(config, backend, cfg.backend.kind)
    if why:
        raise UserError(why, field="backend.kind")
    writable_dir(Path(cfg.experiment.out_dir), "--out" if out is not None else "experiment.out_dir")
    gammas = _gammas(gamma)
    if gammas is not None and kind is not Kind.dma:
        raise UserError("--gamma: only for `dmadrive run dma`")
    if cfg.backend.kind == "hardware" and not yes:
        if not sys.stdin.isatty():
            raise UserError("hardware backend: pass --yes to run without a confirmation prompt", field="--yes")
        typer.confirm(
            f"Run {kind.value} on the REAL bench ({cfg.can.interface}:{cfg.can.channel}); the link will move "
            f"and hit the target at {cfg.experiment.speed_m_s} m/s. Area clear?",
            abort=True,
        )
    folder: list[Path] = []
    try:
        result = _run(
            kind,
            cfg,
            gammas,
            repeats,
            json_out=json_out,
            on_folder=folder.append,
            jobs=_jobs(kind, cfg, jobs, quiet=json_out),
        )
    except KeyboardInterrupt:  # Ctrl-C, or SIGTERM/SIGHUP routed to it: the trial has stopped safely
        raise Interrupted(folder[0] if folder else None) from None
    plots = [] if no_plots else _plots(result)
    result.plots = plots
    failed = [t for t in result.trials if t.status != "completed"]
    if json_out:
        echo_json(
            {
                "status": "completed" if not failed else "aborted",
                "trials": [t.as_dict() for t in result.trials],
                "run_dir": str(result.run_dir),
                "plots": [str(p) for p in plots],
            }
        )
    else:
        from ..experiments.report import repeats_table, trials_table

        typer.echo("")
        typer.echo(trials_table(result.trials))
        if repeats > 1:
            typer.echo("")
            typer.echo(repeats_table(result.trials))
        typer.echo(f"\nrun folder: {result.run_dir}")
        for p in plots:
            typer.echo(f"plot: {p}")
    if failed:
        raise CommandFailed("" if json_out else f"{len(failed)} of {len(result.trials)} trials not completed")


def _plots(result: Any) -> list[Path]:
    from ..experiments.report import plot_experiment

    return plot_experiment(result.trials, result.run_dir)


def _jobs(kind: Kind, cfg: Any, jobs: int | None, *, quiet: bool) -> int:
    """Trials at a time: ``--jobs`` (default the core count) for the lockstep campaign, else 1."""
    from ..experiments.campaign import default_jobs, serial_reason

    if jobs is not None and jobs < 1:
        raise UserError(f"--jobs: must be >= 1, got {jobs}")
    if kind is not Kind.all:
        if jobs is not None and jobs > 1:
            raise UserError("--jobs: only for `dmadrive run all`")
        return 1
    reason = serial_reason(cfg)
    if reason is not None:
        if jobs is not None and jobs > 1 and not quiet:
            typer.echo(f"note: --jobs {jobs} ignored, one trial at a time: {reason}", err=True)
        return 1
    return default_jobs() if jobs is None else jobs


class _LineProgress:
    """One line on stderr per finished trial, for output that is not a terminal (a log,
    a CI job): a progress bar there is either invisible or a mess of carriage returns."""

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self.t0 = time.monotonic()

    def __call__(self, done: int, total: int, spec: Any, trial: Any) -> None:
        if trial is None:
            return
        peak = f", peak {trial.peak_force_n:.1f} N" if trial.peak_force_n == trial.peak_force_n else ""
        why = f" ({trial.reason})" if trial.reason else ""
        sys.stderr.write(
            f"[{done}/{total}] {spec.name}: {trial.status}{why}{peak}  {time.monotonic() - self.t0:.1f} s\n"
        )
        sys.stderr.flush()


def _run(
    kind: Kind, cfg: Any, gammas: list[float] | None, repeats: int, *, json_out: bool, on_folder: Any, jobs: int = 1
) -> Any:
    from .. import experiments as ex

    out_dir = Path(cfg.experiment.out_dir)

    async def main(progress: Any) -> Any:
        kw = {"repeats": repeats, "progress": progress, "on_folder": on_folder}
        if kind is Kind.all:
            return await ex.run_campaign(cfg, out_dir, jobs=jobs, **kw)
        if kind is Kind.sampling_rate:
            return await ex.run_sampling_rate(cfg, out_dir, **kw)
        if kind is Kind.dma:
            return await ex.run_dma(cfg, gammas or [cfg.experiment.gamma], out_dir, **kw)
        return await ex.run_sda(cfg, Mode(kind.value), out_dir, **kw)

    if not sys.stderr.isatty():
        return rt.run(main(_LineProgress(kind.value)))
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    bar = Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        transient=False,
        disable=json_out,
        console=Console(stderr=True),
    )
    task = bar.add_task(kind.value, total=None)

    def progress(done: int, total: int, spec: Any, trial: Any) -> None:
        desc = f"{kind.value}: {spec.name}" if trial is None else f"{kind.value}: {trial.mode} {trial.status}"
        bar.update(task, completed=done, total=total, description=desc)

    with bar:
        return rt.run(main(progress))
