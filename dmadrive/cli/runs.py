"""``dmadrive runs list|show|recover|compare|export``: past runs, from their folders."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import typer

from .. import runs as runs_lib
from . import app
from .common import JSON_OPTION, echo_json

runs_app = typer.Typer(help="Past runs: list, show, compare, recover, export.", no_args_is_help=True)
app.add_typer(runs_app, name="runs")

OUT_OPTION = typer.Option(Path("runs"), "--out", help="Folder the runs are in.")
RUN_ARGUMENT = typer.Argument(..., help="A trial folder (path or name under --out).")
RUNS_ARGUMENT = typer.Argument(..., help="Trial or experiment folders (paths or names under --out).")
PARQUET_OPTION = typer.Option(False, "--parquet", help="One Parquet file per channel.")
DEST_OPTION = typer.Option(None, "--dest", help="Where to write (default <run>/parquet).")


def _fmt(x: Any, spec: str, scale: float = 1.0) -> str:
    if isinstance(x, (int, float)) and not isinstance(x, bool):
        return "-" if not math.isfinite(x) else format(x * scale, spec)
    return "-" if x is None else str(x)


def _table(rows: list[dict[str, Any]]) -> None:
    head = ("when", "run", "mode", "γ", "T ms", "status", "peak N", "model N", "delay ms")
    lines = [head] + [
        (
            (r["when"] or "-")[:19].replace("T", " "),
            r["run"],
            _fmt(r["mode"], ""),
            _fmt(r["gamma"], "g"),
            _fmt(r["period_ms"], "g"),
            r["status"],
            _fmt(r["peak_force_n"], ".1f"),
            _fmt(r["model_peak_force_n"], ".1f"),
            _fmt(r["detection_delay_s"], ".1f", 1e3),
        )
        for r in rows
    ]
    widths = [max(len(str(line[i])) for line in lines) for i in range(len(head))]
    for line in lines:
        typer.echo("  ".join(str(c).ljust(w) for c, w in zip(line, widths, strict=True)).rstrip())


@runs_app.command("list")
def list_cmd(out: Path = OUT_OPTION, json_out: bool = JSON_OPTION) -> None:
    """Every trial under --out: when, mode, γ, T, status, peak force, detection delay."""
    rows = [runs_lib.run_row(p) for p in runs_lib.find_runs(out)]
    if json_out:
        echo_json({"out": str(out), "runs": rows})
        return
    if not rows:
        typer.echo(f"no runs under {out}")
        return
    _table(rows)


@runs_app.command("show")
def show_cmd(run: str = RUN_ARGUMENT, out: Path = OUT_OPTION, json_out: bool = JSON_OPTION) -> None:
    """One trial: its figures beside the model's prediction, its recording, its plots."""
    paths = runs_lib.resolve_runs([run], out)
    info = [runs_lib.show_run(p) for p in paths]
    if json_out:
        echo_json(info[0] if len(info) == 1 else {"runs": info})
        return
    for r in info:
        s = r["summary"]
        typer.echo(f"{r['run']}  ({r['path']})")
        typer.echo(f"  status      {r['status']}" + (f": {r['reason']}" if r["reason"] else ""))
        typer.echo(f"  mode        {_fmt(r['mode'], '')}  γ {_fmt(r['gamma'], 'g')}  T {_fmt(r['period_ms'], 'g')} ms")
        model = r["model"]
        typer.echo(
            f"  peak force  {_fmt(r['peak_force_n'], '.1f')} N   model {_fmt(model['peak_force_n'], '.1f')} N"
            f"   ({_fmt(model['peak_error'], '+.1%')})"
        )
        typer.echo(
            f"  time to peak {_fmt(s.get('time_to_peak_s'), '.1f', 1e3)} ms   model "
            f"{_fmt(model['time_to_peak_s'], '.1f', 1e3)} ms"
        )
        typer.echo(
            f"  detection   {_fmt(s.get('detection_delay_s'), '.1f', 1e3)} ms after contact, at "
            f"{_fmt(s.get('force_at_detection_n'), '.1f')} N"
        )
        m = r["mcap"]
        if m is not None:
            state = "whole" if m["complete"] else f"TRUNCATED ({m['error']}): run `dmadrive runs recover {r['path']}`"
            typer.echo(f"  trial.mcap  {m['messages']} messages, {state}")
        for p in r["plots"]:
            typer.echo(f"  plot        {p}")


@runs_app.command("compare")
def compare_cmd(runs: list[str] = RUNS_ARGUMENT, out: Path = OUT_OPTION, json_out: bool = JSON_OPTION) -> None:
    """Peaks and detection delays of several trials side by side."""
    rows = runs_lib.compare_runs(runs_lib.resolve_runs(runs, out))
    if json_out:
        echo_json({"runs": rows})
        return
    _table(rows)


@runs_app.command("recover")
def recover_cmd(run: str = RUN_ARGUMENT, out: Path = OUT_OPTION, json_out: bool = JSON_OPTION) -> None:
    """Make a killed trial's recording whole (MCAP summary and index, cut half lines);
    marks it `recovered` in status.json."""
    reports = [runs_lib.recover_run(p) for p in runs_lib.resolve_runs([run], out)]
    if json_out:
        echo_json(reports[0] if len(reports) == 1 else {"runs": reports})
        return
    for r in reports:
        if not r["changed"]:
            typer.echo(f"{r['run']}: nothing to recover (status {r['status']})")
            continue
        m = r["mcap"]
        mcap_text = (
            ""
            if m is None
            else (
                f"trial.mcap already whole, {m['messages']} messages"
                if m["was_complete"]
                else f"trial.mcap rewritten whole with {m['messages']} messages (original: {m['backup']})"
            )
        )
        trimmed = ", ".join(f"{k} -{v} B" for k, v in r["trimmed_bytes"].items())
        typer.echo(f"{r['run']}: recovered; {mcap_text}" + (f"; cut half lines: {trimmed}" if trimmed else ""))


@runs_app.command("export")
def export_cmd(
    run: str = RUN_ARGUMENT,
    parquet: bool = PARQUET_OPTION,
    dest: Path = DEST_OPTION,
    out: Path = OUT_OPTION,
    json_out: bool = JSON_OPTION,
) -> None:
    """Export a trial's channels (needs pandas and pyarrow: pip install 'dmadrive[export]')."""
    from ..errors import UserError

    if not parquet:
        raise UserError("runs export: choose a format: --parquet")
    reports = [runs_lib.export_run(p, dest) for p in runs_lib.resolve_runs([run], out)]
    if json_out:
        echo_json(reports[0] if len(reports) == 1 else {"runs": reports})
        return
    for r in reports:
        for f in r["files"]:
            typer.echo(f"{f['path']}  ({f['rows']} rows)")
