"""``dmadrive sim serve``: run the simulated bench as its own process."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import typer

from .. import rt
from ..errors import UserError
from ..model.params import Mode
from . import app
from .common import CONFIG_OPTION, get_config

sim_app = typer.Typer(help="The simulated bench.", no_args_is_help=True)
app.add_typer(sim_app, name="sim")


@sim_app.command("serve")
def serve_cmd(
    host: str = typer.Option("127.0.0.1", "--host", help="address the socketcand server binds to"),
    can_port: int = typer.Option(29536, "--can-port", help="socketcand TCP port (0 = any free port)"),
    prms_port: int = typer.Option(29537, "--prms-port", help="PRMS TCP port on 127.0.0.1 (0 = any free port)"),
    clock: str = typer.Option("realtime", "--clock", help="realtime or lockstep"),
    interface: str = typer.Option(
        None, "--interface", help="attach to a python-can interface instead of serving socketcand"
    ),
    channel: str = typer.Option("can0", "--channel", help="CAN channel (socketcand name, or e.g. vcan0)"),
    period_ms: float = typer.Option(
        None, "--period-ms", help="SYNC period of the sun controller's timer, ms (default: the config's, 1)"
    ),
    mode: str = typer.Option(
        "dma", "--mode", help="which drive train is locked: dma (none), sda-sun (ring), sda-ring (sun)"
    ),
    config: Path = CONFIG_OPTION,
    json_out: bool = typer.Option(False, "--json", help="print the endpoints as one JSON line when ready"),
) -> None:
    """Serve the bench until Ctrl-C / SIGTERM. Reach it with
    `dmadrive bus scan --interface socketcand --host 127.0.0.1 --port 29536 --channel can0` and
    `dmadrive prms stream --port socket://127.0.0.1:29537`."""
    from sim_backend.serve import ServeOptions, serve

    if clock not in ("realtime", "lockstep"):
        raise UserError(f"--clock: must be realtime or lockstep, got {clock!r}")
    try:
        mode_v = Mode(mode)
    except ValueError:
        raise UserError(f"--mode: must be one of dma, sda-sun, sda-ring, got {mode!r}") from None
    cfg = get_config(config, {"experiment": {"period_ms": period_ms}} if period_ms is not None else None)
    opts = ServeOptions(
        host=host,
        can_port=can_port,
        prms_port=prms_port,
        clock=clock,
        interface=interface,
        channel=channel,
        mode=mode_v,
    )

    def ready(info: dict[str, Any]) -> None:
        if json_out:
            typer.echo(json.dumps(info), nl=True)
        else:
            typer.echo(
                f"simulated bench ({info['clock']}, {info['mode']}): CAN {info['can']}, "
                f"PRMS {info['prms_url']} — Ctrl-C to stop"
            )

    def session(n: int, summary: Any) -> None:
        # After each host: how late its COMMANDs reached the bench (the figure that decides
        # whether the period holds over this transport).
        if json_out:
            typer.echo(json.dumps({"session": n, "latency": summary.as_dict()}), nl=True)
        else:
            typer.echo(f"session {n}: {summary.line()}\n{summary.histogram_line()}", err=True)

    try:
        rt.run(serve(cfg, opts, ready, on_session=session))
    except OSError as exc:
        raise UserError(f"sim serve: cannot bind: {exc}") from None
    typer.echo("stopped", err=True)
