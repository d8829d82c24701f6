"""``dmadrive identify TRACE``: fit the target's k_d, c_d, m_h and the contact instant to a drop.

TRACE is a CSV with columns ``t_s`` and ``force_n`` (any rate; other columns are ignored),
or a run folder (its ``trace.csv``, else ``force.csv``). A ball-drop run folder also gives
the mass, the speed and k_h from its summary; options override them. The physics is
:mod:`dmadrive.model.identify`; this module reads the file, reports, plots, and writes
the result as a config's ``[target]``.
"""

from __future__ import annotations

import csv
import json
import math
import time
from pathlib import Path
from typing import Annotated, Any

import typer

from ..config import load_config
from ..errors import UserError
from ..model.identify import DropSetup, FitOptions, Identification, TraceError, drop_speed_m_s, identify_drop
from . import app
from .common import CONFIG_OPTION, JSON_OPTION, echo_json

TRACE_COLUMNS = ("t_s", "force_n")


def load_trace(path: Path) -> tuple[Any, Any, int, dict[str, Any]]:
    """(t_s, force_n, rows dropped, what a run folder says of the drop) from a CSV or a
    run folder. Rows that do not parse (a truncated last line, a stray text) are dropped
    and counted; a file without the two columns is refused."""
    import numpy as np

    info: dict[str, Any] = {}
    if path.is_dir():
        summary = path / "summary.json"
        if summary.is_file():
            try:
                info = json.loads(summary.read_text(encoding="utf-8"))
            except json.JSONDecodeError:
                info = {}
        for name in ("trace.csv", "force.csv"):
            if (path / name).is_file():
                path = path / name
                break
        else:
            raise UserError(f"TRACE: run folder {path} has no trace.csv or force.csv")
    elif not path.is_file():
        raise UserError(f"TRACE: no such file or run folder: {path}")
    try:
        with path.open(encoding="utf-8", newline="") as fh:
            rows = list(csv.reader(fh))
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"TRACE: cannot read {path}: {exc}") from None
    if not rows:
        raise UserError(f"TRACE: {path} is empty")
    header = [h.strip() for h in rows[0]]
    missing = [c for c in TRACE_COLUMNS if c not in header]
    if missing:
        raise UserError(f"TRACE: {path} needs columns t_s and force_n, its header is {','.join(header)!r}")
    it, jf = header.index("t_s"), header.index("force_n")
    t, f, dropped = [], [], 0
    for row in rows[1:]:
        try:
            a, b = float(row[it]), float(row[jf])
        except (IndexError, ValueError):
            dropped += 1
            continue
        t.append(a)
        f.append(b)
    return np.asarray(t, dtype=float), np.asarray(f, dtype=float), dropped, info


def _speed(speed: float | None, height: float | None, info: dict[str, Any]) -> float:
    if speed is not None and height is not None:
        raise UserError("--speed and --height: give one of them")
    if height is not None:
        if not (height > 0 and math.isfinite(height)):
            raise UserError(f"--height: must be > 0, got {height}")
        return drop_speed_m_s(height)
    if speed is None:
        speed = info.get("speed_m_s")
        if speed is None:
            raise UserError("--speed or --height: required (the mass's speed at contact, or its drop height)")
    if not (speed > 0 and math.isfinite(speed)):
        raise UserError(f"--speed: must be > 0, got {speed}")
    return float(speed)


def _positive(value: float | None, name: str, fallback: Any, what: str) -> float:
    value = fallback if value is None else value
    if value is None:
        raise UserError(f"{name}: required ({what})")
    if not (value > 0 and math.isfinite(value)):
        raise UserError(f"{name}: must be > 0, got {value}")
    return float(value)


def write_target_config(path: Path, fit: Identification) -> None:
    """Store the fit as ``[target]`` of the TOML config at ``path`` (created, or updated
    keeping its other sections, its comments and its order: tomlkit). Checked before writing."""
    import tomlkit

    doc = tomlkit.document()
    if path.exists():
        try:
            doc = tomlkit.parse(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, tomlkit.exceptions.ParseError) as exc:
            raise UserError(f"--write-config: {path} is not a TOML config: {exc}") from None
    if "target" not in doc:
        doc["target"] = tomlkit.table()
    target = doc["target"]
    target["k_h_n_per_m"] = fit.k_h_n_per_m
    target["k_d_n_per_m"] = round(fit.k_d_n_per_m, 1)
    target["c_d_n_s_per_m"] = round(fit.c_d_n_s_per_m, 3)
    target["m_h_kg"] = round(fit.m_h_kg, 5)
    load_config(None, doc.unwrap())  # a config that would not load is not written
    try:
        path.write_text(tomlkit.dumps(doc), encoding="utf-8")
    except OSError as exc:
        raise UserError(f"--write-config: cannot write {path}: {exc}") from None


def plot_fit(path: Path, t_s: Any, force_n: Any, fit: Identification) -> Path:
    """The trace, the fitted model and the residuals, as a PNG."""
    import matplotlib
    import numpy as np

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lo, hi = fit.window_start_s, fit.window_end_s
    shown = (t_s >= lo - 0.2 * (hi - lo)) & (t_s <= hi + 0.2 * (hi - lo))
    fig, (ax, res) = plt.subplots(2, 1, figsize=(8, 6), sharex=True, height_ratios=(3, 1))
    ax.plot(t_s[shown], force_n[shown], ".", ms=2.5, color="0.35", label="trace")
    ax.plot(fit.t_s, fit.model_force_n, color="C3", lw=1.2, label="fitted model")
    ax.axvline(fit.contact_time_s, color="C0", ls="--", lw=0.8, label=f"contact {fit.contact_time_s:.4f} s")
    ax.axvspan(lo, hi, color="C1", alpha=0.06, label="fitted window")
    ax.set_ylabel("force F_s, N")
    ax.set_title(
        f"k_d = {fit.k_d_n_per_m:.4g} N/m, c_d = {fit.c_d_n_s_per_m:.3g} N·s/m, m_h = {fit.m_h_kg:.3g} kg"
        f"  (rms {fit.rms_error_n:.2g} N)"
    )
    ax.legend(loc="upper right", fontsize=8)
    trace_in_window = np.interp(fit.t_s, t_s, force_n)
    res.plot(fit.t_s, trace_in_window - fit.model_force_n, lw=0.8, color="0.3")
    res.axhline(0.0, color="C3", lw=0.8)
    res.set_xlabel("time, s")
    res.set_ylabel("residual, N")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _format(fit: Identification, seconds: float) -> list[str]:
    return [
        f"k_d = {fit.k_d_n_per_m:,.0f} ± {fit.k_d_sigma_n_per_m:,.0f} N/m".replace(",", " "),
        f"c_d = {fit.c_d_n_s_per_m:.2f} ± {fit.c_d_sigma_n_s_per_m:.2f} N·s/m",
        f"m_h = {fit.m_h_kg:.4f} ± {fit.m_h_sigma_kg:.4f} kg",
        f"contact at {fit.contact_time_s:.5f} ± {fit.contact_time_sigma_s:.5f} s",
        f"rms error {fit.rms_error_n:.3g} N (noise before contact {fit.noise_n:.3g} N), peak {fit.peak_force_n:.1f} N",
        f"fitted {fit.samples} samples in [{fit.window_start_s:.4f}, {fit.window_end_s:.4f}] s "
        f"in {seconds:.1f} s ({fit.generations} generations, {fit.model_calls} model calls)",
    ]


@app.command("identify")
def identify(
    trace: Annotated[Path, typer.Argument(help="CSV with t_s,force_n (any rate), or a run folder")],
    mass: Annotated[
        float | None, typer.Option("--mass", help="the dropped mass, kg (a ball-drop run folder gives it)")
    ] = None,
    speed: Annotated[float | None, typer.Option("--speed", help="its speed at contact, m/s (or --height)")] = None,
    height: Annotated[float | None, typer.Option("--height", help="its free-fall height above the target, m")] = None,
    k_h: Annotated[
        float | None, typer.Option("--k-h", help="PRMS spring stiffness k_h, N/m (default: the run's, or --config's)")
    ] = None,
    config: Path = CONFIG_OPTION,
    plot: Annotated[Path | None, typer.Option("--plot", help="write the trace and the fit to this PNG")] = None,
    write_config: Annotated[
        Path | None, typer.Option("--write-config", help="store the result as the target section of this TOML config")
    ] = None,
    popsize: Annotated[
        int, typer.Option("--popsize", min=4, help="differential evolution: population per parameter")
    ] = FitOptions.popsize,
    maxiter: Annotated[
        int, typer.Option("--maxiter", min=1, help="differential evolution: generations at most")
    ] = FitOptions.maxiter,
    seed: Annotated[int, typer.Option("--seed", help="differential evolution: random seed")] = 0,
    json_out: bool = JSON_OPTION,
) -> None:
    """Fit k_d, c_d, m_h and the contact instant to a drop's force trace (the switching contact model)."""
    t, f, dropped, info = load_trace(trace)
    k_h_default = info.get("k_h_n_per_m")
    if k_h_default is None and config is not None:
        k_h_default = load_config(config).target.k_h_n_per_m
    setup = DropSetup(
        _positive(mass, "--mass", info.get("mass_kg"), "the dropped mass, kg"),
        _speed(speed, height, info),
        _positive(k_h, "--k-h", k_h_default, "the PRMS spring stiffness, N/m"),
    )
    options = FitOptions(popsize=popsize, maxiter=maxiter, seed=seed)
    start = time.perf_counter()
    try:
        fit = _fit(t, f, setup, options, quiet=json_out)
    except TraceError as exc:
        raise UserError(f"{trace}: {exc}") from None
    seconds = time.perf_counter() - start
    if plot is not None:
        plot_fit(plot, t, f, fit)
    if write_config is not None:
        write_target_config(write_config, fit)
    if json_out:
        echo_json(
            {
                **fit.as_dict(),
                "fit_time_s": seconds,
                "trace": str(trace),
                "rows_dropped": dropped,
                "plot": None if plot is None else str(plot),
                "config_written": None if write_config is None else str(write_config),
            }
        )
        return
    typer.echo(f"trace: {trace} ({t.size} samples" + (f", {dropped} malformed rows dropped)" if dropped else ")"))
    typer.echo(f"drop: {setup.mass_kg:g} kg at {setup.speed_m_s:.4g} m/s onto k_h = {setup.k_h_n_per_m:g} N/m")
    for line in _format(fit, seconds):
        typer.echo(line)
    if plot is not None:
        typer.echo(f"plot: {plot}")
    if write_config is not None:
        typer.echo(f"config: {write_config} ([target] written)")


def _fit(t: Any, f: Any, setup: DropSetup, options: FitOptions, *, quiet: bool) -> Identification:
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    bar = Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        transient=True,
        disable=quiet,
        console=Console(stderr=True),
    )
    task = bar.add_task("identify: global search", total=options.maxiter)
    with bar:
        return identify_drop(
            t, f, setup, options=options, progress=lambda done, total: bar.update(task, completed=done, total=total)
        )
