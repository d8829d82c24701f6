"""``dmadrive run ball-drop``: a known mass dropped onto the PRMS, recorded by the PRMS reader only.

Called by :mod:`.run` (the ``run`` command owns the shared options); the experiment is
:mod:`dmadrive.experiments.ball_drop`.
"""

from __future__ import annotations

import math
from pathlib import Path

import typer

from .. import rt
from ..errors import UserError
from ..model.identify import drop_speed_m_s
from .common import CommandFailed, bench_overrides, echo_json, get_config


def ball_drop_command(
    *,
    config: Path | None,
    backend: str | None,
    mass: float | None,
    height: float | None,
    speed: float | None,
    k_h: float | None,
    clock: str | None,
    out: Path | None,
    timeout_s: float,
    no_plots: bool,
    json_out: bool,
) -> None:
    """Run one drop and print its figures (or one JSON object)."""
    from ..experiments.ball_drop import DropSpec, plot_drop, run_ball_drop

    if mass is None:
        raise UserError("--mass: required for ball-drop (the dropped mass, kg)")
    if not (mass > 0 and math.isfinite(mass)):
        raise UserError(f"--mass: must be > 0, got {mass}")
    if (speed is None) == (height is None):
        raise UserError("ball-drop: give one of --height (m) and --speed (m/s at contact)")
    if height is not None and not (height > 0 and math.isfinite(height)):
        raise UserError(f"--height: must be > 0, got {height}")
    if speed is not None and not (speed > 0 and math.isfinite(speed)):
        raise UserError(f"--speed: must be > 0, got {speed}")
    if not timeout_s > 0:
        raise UserError(f"--timeout: must be > 0, got {timeout_s}")
    over = bench_overrides(k_h=k_h, clock=clock, backend=backend, out=out)
    cfg = get_config(config, over)
    v0 = drop_speed_m_s(height) if height is not None else float(speed)  # type: ignore[arg-type]
    spec = DropSpec(mass, v0, timeout_s=timeout_s)
    if cfg.backend.kind == "hardware" and not json_out:
        typer.echo(
            f"recording the PRMS on {cfg.prms.url}: drop the {mass:g} kg mass from "
            f"{spec.height_m * 100:.1f} cm within {timeout_s:g} s",
            err=True,
        )
    result = rt.run(run_ball_drop(cfg, spec, Path(cfg.experiment.out_dir)))
    plots = [] if no_plots or result.samples == 0 else [plot_drop(result, Path(result.run_dir) / "force.png")]
    if json_out:
        echo_json({**result.as_dict(), "plots": [str(p) for p in plots]})
        if result.status != "completed":  # the exit-code policy: a drop not recorded is a failed trial
            raise CommandFailed()
        return
    typer.echo(
        f"drop: {mass:g} kg at {v0:.4g} m/s (height {spec.height_m * 100:.2f} cm) onto k_h = "
        f"{result.k_h_n_per_m:g} N/m: {result.status}" + (f" ({result.reason})" if result.reason else "")
    )
    if math.isfinite(result.peak_force_n):
        typer.echo(
            f"peak {result.peak_force_n:.1f} N at {result.time_to_peak_s * 1e3:.1f} ms after contact; "
            f"model {result.model_peak_force_n:.1f} N at {result.model_time_to_peak_s * 1e3:.1f} ms "
            f"(closed form {result.closed_form_peak_force_n:.1f} N)"
        )
    typer.echo(f"run folder: {result.run_dir}")
    typer.echo(f"trace: {result.trace_csv}   (fit it: dmadrive identify {result.run_dir})")
    for p in plots:
        typer.echo(f"plot: {p}")
    if result.status != "completed":
        raise CommandFailed(f"ball drop {result.status}" + (f": {result.reason}" if result.reason else ""))
