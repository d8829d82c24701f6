"""``dmadrive bus scan`` and ``dmadrive timing``: the CAN bus from the command line.

``bus scan`` listens for HEARTBEATs and lists the controllers it hears. Without
``--interface`` it starts the two simulated controllers on an in-process python-can
``virtual`` bus (from :mod:`dmadrive.backend`, the one door to the simulated bench), so
that a new user sees sun and ring at once.

``timing`` runs the real cycle loop against the simulated controllers and reports its
timing next to this machine's baselines; the harness and the definitions of what it
reports are in :mod:`dmadrive.timing` (its names are re-exported here for older imports).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import can
import typer

from .. import backend, protocol, rt
from ..canbus import CanLink
from ..config import Config
from ..errors import UserError
from ..timing import (  # noqa: F401  (re-exported: scripts and tests import them from here)
    BENCH_KINDS,
    LoopRun,
    TimingReport,
    _latencies,
    check_options,
    check_rate,
    echo_round_trips,
    human_lines,
    measure_timing,
    percentile,
    run_cycle_loop,
    timer_late_ticks,
)
from . import app
from .common import CONFIG_OPTION, JSON_OPTION, CommandFailed, echo_json, file_names, get_config
from .verdicts import scan_verdict, timing_verdict

bus_app = typer.Typer(help="The CAN bus: find the motor controllers.", no_args_is_help=True)
app.add_typer(bus_app, name="bus")

_HEARTBEAT_CODE = int(protocol.FunctionCode.HEARTBEAT)


# --------------------------------------------------------------------------- scan


def open_bus(
    interface: str, channel: str | None, bitrate: int | None, host: str | None, port: int | None, cfg: Config
) -> can.BusABC:
    """A python-can bus from the command-line options (config ``[can]`` fills the gaps)."""
    kwargs: dict[str, Any] = dict(cfg.can.options) if interface == cfg.can.interface else {}
    kwargs["channel"] = channel if channel is not None else cfg.can.channel
    if bitrate is not None:
        kwargs["bitrate"] = bitrate
    if host is not None:
        kwargs["host"] = host
    if port is not None:
        kwargs["port"] = port
    try:
        return can.Bus(interface=interface, **kwargs)
    except (can.CanError, OSError, ValueError, ImportError, TypeError) as exc:
        shown = ", ".join(f"{k}={v!r}" for k, v in kwargs.items())
        raise UserError(f"cannot open CAN interface {interface!r} ({shown}): {exc}") from None


# --------------------------------------------------------------------------- scan


async def scan_link(link: CanLink, cfg: Config, listen_s: float) -> list[dict[str, Any]]:
    """Listen ``listen_s`` on ``link`` and return one entry per controller heard:
    ``node_id``, ``role`` (from the config's node ids; "unknown" otherwise), ``state``,
    ``protocol_version`` (and, for people, ``faults``)."""
    heard: dict[int, protocol.Heartbeat] = {}

    def on_frame(frame: can.Message) -> None:
        if frame.arbitration_id >> 4 != _HEARTBEAT_CODE:
            return
        try:
            msg = protocol.decode(frame)
        except protocol.DecodeError:
            link.stats.decode_errors += 1
            return
        if isinstance(msg, protocol.Heartbeat):
            heard[msg.node_id] = msg

    remove = link.add_listener(on_frame)
    now = link.clock.now
    end = now() + listen_s
    try:
        while (remaining := end - now()) > 0:
            await link.recv(remaining)  # keep the stream flowing; the listener does the work
    finally:
        remove()
    roles = {cfg.actuator.sun.node_id: "sun", cfg.actuator.ring.node_id: "ring"}
    return [
        {
            "node_id": n,
            "role": roles.get(n, "unknown"),
            "state": hb.state.name,
            "protocol_version": hb.protocol_version,
            "faults": [f.name for f in protocol.Fault if f & hb.faults],
        }
        for n, hb in sorted(heard.items())
    ]


@bus_app.command("scan")
def scan_cmd(
    interface: str = typer.Option(
        None,
        "--interface",
        help="python-can interface (socketcan, pcan, socketcand, ...); default: the config's [can] if the file "
        "has one, else the simulated controllers",
    ),
    channel: str = typer.Option(None, "--channel", help="python-can channel (default from the config's [can])"),
    bitrate: int = typer.Option(None, "--bitrate", help="bit rate, bit/s (interfaces that set it)"),
    host: str = typer.Option(None, "--host", help="host of a network interface (socketcand)"),
    port: int = typer.Option(None, "--port", help="port of a network interface (socketcand)"),
    listen: float = typer.Option(
        None, "--listen", help="how long to listen, s (default 1.5 heartbeat periods + 50 ms)"
    ),
    config: Path = CONFIG_OPTION,
    json_out: bool = JSON_OPTION,
) -> None:
    """List the motor controllers on the bus, from their heartbeats."""
    cfg = get_config(config)
    listen_s = 1.5 * cfg.controller.heartbeat_period_s + 0.05 if listen is None else listen
    if not listen_s > 0:
        raise UserError(f"--listen: must be > 0, got {listen_s}")
    bitrate_bit_s = bitrate or cfg.can.bitrate

    async def run(bus: can.BusABC) -> list[dict[str, Any]]:
        async with CanLink(bus, bitrate_bit_s=bitrate_bit_s) as link:
            return await scan_link(link, cfg, listen_s)

    if interface is None and file_names(config, "can"):
        interface = cfg.can.interface  # the config names the bench's bus: scan that one
    if interface is None:
        where = {"interface": "virtual (simulated controllers)", "channel": None}
        with backend.simulated_controllers_bus(cfg, cfg.experiment.period_s) as (bus, _):
            controllers = rt.run(run(bus))
    else:
        where = {"interface": interface, "channel": channel if channel is not None else cfg.can.channel}
        bus = open_bus(interface, channel, bitrate, host, port, cfg)
        try:
            controllers = rt.run(run(bus))
        finally:
            bus.shutdown()
    verdict = scan_verdict(controllers)
    if json_out:
        echo_json(
            {"controllers": controllers, **where, "listened_s": listen_s, "ok": verdict.ok, "verdict": verdict.text}
        )
    else:
        typer.echo(
            f"{where['interface']}"
            + (f" {where['channel']}" if where["channel"] else "")
            + f": listened {listen_s:g} s"
        )
        if not controllers:
            typer.echo("no controller heard (no HEARTBEAT frames)")
        for c in controllers:
            faults = f"  faults {'|'.join(c['faults'])}" if c["faults"] else ""
            typer.echo(
                f"  node {c['node_id']:2d}  {c['role']:<7s} {c['state']:<8s} protocol v{c['protocol_version']}{faults}"
            )
        typer.echo(verdict.text)
    if not verdict.ok:
        raise CommandFailed()


# --------------------------------------------------------------------------- timing


@app.command("timing")
def timing_cmd(
    rate: float = typer.Option(1000.0, "--rate", help="cycle rate, Hz"),
    duration: float = typer.Option(
        10.0, "--duration", help="how long to run the loop, s (each baseline takes about as long again)"
    ),
    fifo: bool = typer.Option(
        True,
        "--fifo/--no-fifo",
        help="request SCHED_FIFO for the host loop (the bench process always asks for it; "
        "the output says what each got)",
    ),
    gc_pause: bool = typer.Option(True, "--gc-pause/--no-gc-pause", help="keep garbage collection out of the loop"),
    bench: str = typer.Option(
        "process",
        "--bench",
        help="where the simulated controllers run: 'process' (their own, as the sim backend runs them) "
        "or 'thread' (a thread of this process)",
    ),
    config: Path = CONFIG_OPTION,
    json_out: bool = JSON_OPTION,
) -> None:
    """Run the real cycle loop against the simulated controllers and report its timing."""
    check_options(rate, duration, bench)
    cfg = get_config(config)
    if not json_out:
        typer.echo(f"cycle loop at {rate:g} Hz for {duration:g} s, then the baselines ...", err=True)
    report = measure_timing(rate, duration, cfg=cfg, fifo=fifo, gc_pause=gc_pause, bench=bench)
    verdict = timing_verdict(report)
    if json_out:
        echo_json({**report.as_dict(), "ok": verdict.ok, "verdict": verdict.text})
        if not verdict.ok:
            raise CommandFailed()
        return
    for line in human_lines(report, cfg.can.bitrate):
        typer.echo(line if not line.startswith("verdict ") else f"verdict           {verdict.text}")
    if not verdict.ok:
        raise CommandFailed()
