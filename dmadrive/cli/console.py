"""``dmadrive console [RUN] [--url ws://...] [--demo]``: the live monitoring console."""

from __future__ import annotations

from pathlib import Path

import typer

from ..errors import UserError
from . import app

URL_OPTION = typer.Option(None, "--url", help="Telemetry of a running experiment, e.g. ws://127.0.0.1:8765.")
DEMO_OPTION = typer.Option(False, "--demo", help="Start a real-time simulated campaign and watch it.")
SPEED_OPTION = typer.Option(1.0, "--speed", help="Replay speed, × real time.")
OUT_OPTION = typer.Option(Path("runs"), "--out", help="Where RUN names are looked up; --demo writes its runs here.")
RUN_ARGUMENT = typer.Argument(None, help="A recorded trial to replay (path or name under --out).")


@app.command("console")
def console_cmd(
    run: str = RUN_ARGUMENT,
    url: str = URL_OPTION,
    demo: bool = DEMO_OPTION,
    speed: float = SPEED_OPTION,
    out: Path = OUT_OPTION,
) -> None:
    """Watch an experiment: force, speeds, currents, controller states, cycle timing, events,
    the result beside the model. Read-only: it cannot command anything. Quit with q."""
    from ..console.sources import DemoSource, ReplaySource, TelemetrySource

    chosen = sum(x is not None and x is not False for x in (run, url, demo or None))
    if chosen != 1:
        raise UserError("console: give exactly one of RUN (replay), --url ws://HOST:PORT (live) or --demo")
    if run is not None:
        from ..runs import resolve_runs

        (path,) = resolve_runs([run], out)[:1]
        source = ReplaySource(path, speed)
    elif url is not None:
        source = TelemetrySource(url)
    else:
        source = DemoSource(out)
    from ..console.app import ConsoleApp

    try:
        ConsoleApp(source).run()
    finally:
        source.close()
