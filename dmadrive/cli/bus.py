"""``dmadrive bus scan`` and ``dmadrive timing``: the CAN bus from the command line.

``bus scan`` listens for HEARTBEATs and lists the controllers it hears. Without
``--interface`` it starts the two simulated controllers on an in-process python-can
``virtual`` bus (the real-time runner of ``sim_backend``), so that a new user sees sun
and ring at once.

``timing`` runs the real cycle loop (:class:`~dmadrive.actuator.Actuator` over
:class:`~dmadrive.canbus.CanLink`) against the simulated controllers (``--bench process``,
the default: the bench in its own process over the bench pipe, as the simulated backend
runs it in real time; ``--bench thread``: a thread of this process on python-can's
``virtual`` bus) and reports, measured in the same run, two baselines of what this
machine can do at all:
a bare python-can echo round trip and the lateness of a bare precise timer thread.
Definitions (issue 3, §4–5):

- ``cycles``: cycles whose SYNC and both FEEDBACKs reached the host during the run;
- ``missed``: cycles whose COMMAND reached the controllers after the next SYNC, or never
  (counted by the simulated controllers' side, on its receive timestamps);
- ``latency_*``: from the last FEEDBACK of a cycle reaching the host to that cycle's
  COMMAND reaching the controllers;
- ``bus_load``: wire bits (stuffing included) of every frame over the run / bit rate;
- ``baseline_latency_p99_s``: p99 of a bare echo round trip (send a frame, a
  Notifier-based responder echoes it) on the same kind of bus: a bench pipe to another
  process for ``--bench process``, python-can ``virtual`` in this process for ``thread``;
- ``baseline_late_ticks``: ticks at which a bare precise timer thread woke more than half
  a period late, over the same duration and period.

The measuring functions are importable (``scripts/benchmarks/cycle_timing.py`` uses them).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import threading
import time
import uuid
from collections import Counter
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import can
import typer

from .. import protocol
from ..actuator import Actuator, CycleResult
from ..canbus import CanLink
from ..config import Config
from ..errors import UserError
from ..rt import fifo_scheduling, gc_paused
from . import app
from .common import CONFIG_OPTION, JSON_OPTION, echo_json, get_config

bus_app = typer.Typer(help="The CAN bus: find the motor controllers.", no_args_is_help=True)
app.add_typer(bus_app, name="bus")

_HEARTBEAT_CODE = int(protocol.FunctionCode.HEARTBEAT)


# --------------------------------------------------------------------------- buses


@contextlib.contextmanager
def simulated_bus(cfg: Config, period_s: float) -> Iterator[tuple[can.BusABC, Any]]:
    """The two simulated controllers (free shafts) on a fresh in-process virtual bus,
    run by the real-time runner; yields the host's end of the bus and the runner."""
    from sim_backend.bench import make_sim_controllers
    from sim_backend.runner import RealtimeRunner

    channel = f"dmadrive-sim-{uuid.uuid4().hex[:8]}"
    bench_bus = can.Bus(interface="virtual", channel=channel)
    host_bus = can.Bus(interface="virtual", channel=channel)
    sun, ring, plant = make_sim_controllers(cfg)
    runner = RealtimeRunner(bench_bus, [sun, ring], period_s, plant)
    runner.start()
    try:
        yield host_bus, runner
    finally:
        runner.stop()
        host_bus.shutdown()
        bench_bus.shutdown()


@contextlib.contextmanager
def process_bus(cfg: Config) -> Iterator[tuple[can.BusABC, Any]]:
    """The simulated bench in its own process (as ``SimBackend`` runs it in real time);
    yields the host's end of the bench pipe and the :class:`~sim_backend.process.ProcessBench`,
    whose ``final_report`` is there once the block has ended."""
    from sim_backend.process import ProcessBench

    bench = ProcessBench(cfg, cfg.experiment.mode.value).start()
    host_bus = bench.host_bus
    assert host_bus is not None
    try:
        yield host_bus, bench
    finally:
        # Stop the bench before closing its pipe: a bench that finds its pipe closed
        # under it reports that as its error.
        bench.stop()
        host_bus.shutdown()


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
    interface: str = typer.Option(None, "--interface", help="python-can interface (socketcan, pcan, socketcand, ...); default: the simulated controllers"),
    channel: str = typer.Option(None, "--channel", help="python-can channel (default from the config's [can])"),
    bitrate: int = typer.Option(None, "--bitrate", help="bit rate, bit/s (interfaces that set it)"),
    host: str = typer.Option(None, "--host", help="host of a network interface (socketcand)"),
    port: int = typer.Option(None, "--port", help="port of a network interface (socketcand)"),
    listen: float = typer.Option(None, "--listen", help="how long to listen, s (default 1.5 heartbeat periods + 50 ms)"),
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

    if interface is None:
        where = {"interface": "virtual (simulated controllers)", "channel": None}
        with simulated_bus(cfg, cfg.experiment.period_s) as (bus, _):
            controllers = asyncio.run(run(bus))
    else:
        where = {"interface": interface, "channel": channel if channel is not None else cfg.can.channel}
        bus = open_bus(interface, channel, bitrate, host, port, cfg)
        try:
            controllers = asyncio.run(run(bus))
        finally:
            bus.shutdown()
    if json_out:
        echo_json({"controllers": controllers, **where, "listened_s": listen_s})
        return
    typer.echo(f"{where['interface']}" + (f" {where['channel']}" if where["channel"] else "") + f": listened {listen_s:g} s")
    if not controllers:
        typer.echo("no controller heard (no HEARTBEAT frames)")
    for c in controllers:
        faults = f"  faults {'|'.join(c['faults'])}" if c["faults"] else ""
        typer.echo(f"  node {c['node_id']:2d}  {c['role']:<7s} {c['state']:<8s} protocol v{c['protocol_version']}{faults}")


# --------------------------------------------------------------------------- timing


@dataclass
class TimingReport:
    """What ``dmadrive timing`` reports (see the module docstring)."""

    cycles: int
    missed: int
    rate_hz: float
    latency_p50_s: float
    latency_p99_s: float
    latency_max_s: float
    bus_load: float
    baseline_latency_p99_s: float
    baseline_late_ticks: int
    period_s: float
    duration_s: float
    baseline_latency_p50_s: float
    bench_overruns: int
    scheduling: str
    gc_paused: bool
    events: dict[str, int]
    #: where the simulated controllers ran: "process" or "thread"
    bench: str = "process"

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class LoopRun:
    """The cycle loop's own figures (before the baselines are added)."""

    cycles: int
    missed: int
    duration_s: float
    latencies_s: list[float]
    bus_load: float
    bench_overruns: int
    scheduling: str
    events: dict[str, int]


def percentile(values: list[float], q: float) -> float:
    """The ``q``-quantile (0..1) by nearest rank; NaN for no values."""
    if not values:
        return math.nan
    s = sorted(values)
    return s[min(len(s) - 1, max(0, math.ceil(q * len(s)) - 1))]


@dataclass
class _HostRun:
    """The host's side of a timing run, before the bench's log is matched to it."""

    results: list[CycleResult]
    t0_s: float
    t1_s: float
    bits: int
    scheduling: str


async def _cycle_loop(
    host_bus: can.BusABC, cfg: Config, period_s: float, duration_s: float, fifo: bool, gc_pause: bool, warmup_s: float
) -> _HostRun:
    results: list[CycleResult] = []
    two_pi_f = 2 * math.pi * 5.0  # a 5 Hz torque wave: the loop computes something
    # SCHED_FIFO first: python-can's reader thread, started with the link, inherits it.
    with fifo_scheduling(enabled=fifo) as status:
        link = CanLink(host_bus, bitrate_bit_s=cfg.can.bitrate)
        act = Actuator.from_config(link, cfg, period_s=period_s)
        now = link.clock.now
        try:
            async with act:
                end = now() + warmup_s
                while now() < end:
                    await act.cycle(0.0, 0.0)
                with gc_paused(enabled=gc_pause):
                    stats = link.stats
                    bits0 = stats.bits_in + stats.bits_out
                    t0 = now()
                    t_end = t0 + duration_s
                    while (t := now()) < t_end:
                        tau = 0.01 * math.sin(two_pi_f * t)
                        results.append(await act.cycle(tau, -tau))
                    t1 = now()
                bits1 = stats.bits_in + stats.bits_out
        finally:
            link.close()
    return _HostRun(results, t0, t1, bits1 - bits0, status.message)


def _loop_run(host: _HostRun, timing_log: Any, overruns: int, cfg: Config, period_s: float) -> LoopRun:
    """The host's results matched with the bench's log of when each COMMAND arrived."""
    t0, t1, results = host.t0_s, host.t1_s, host.results
    log = [r for r in list(timing_log) if t0 <= r.sync_s < t1 - period_s]
    missed = sum(not r.on_time for r in log)
    events: Counter[str] = Counter(type(e).__name__ for r in results for e in r.events)
    return LoopRun(
        cycles=sum(r.sun is not None and r.ring is not None for r in results),
        missed=missed,
        duration_s=t1 - t0,
        latencies_s=_latencies(results, log),
        bus_load=host.bits / (cfg.can.bitrate * (t1 - t0)),
        bench_overruns=overruns,
        scheduling=host.scheduling,
        events=dict(events),
    )


def _latencies(results: list[CycleResult], log: list[Any]) -> list[float]:
    """Last FEEDBACK at the host -> COMMAND at the controllers, per cycle.

    The controllers' log (one record per SYNC, chronological, ``received_s`` of the
    COMMAND answering it) and the host's results are both on ``time.perf_counter``; a
    record is matched to the host result of the same cycle counter whose feedback came
    after that SYNC (the counter wraps every 256 cycles, far longer than any delay).
    """
    host = [r for r in results if r.timing.feedback_s == r.timing.feedback_s]
    out: list[float] = []
    j = 0
    for rec in log:
        if rec.received_s is None:
            continue
        while j < len(host) and host[j].timing.feedback_s < rec.sync_s:
            j += 1
        for r in host[j : j + 4]:
            if r.cycle == rec.cycle:
                out.append(rec.received_s - r.timing.feedback_s)
                break
    return out


def timer_late_ticks(period_s: float, duration_s: float) -> int:
    """Ticks at which a bare precise timer thread (the bench runner's own timer, doing
    nothing else) woke more than half a period late over ``duration_s``."""
    from sim_backend.runner import precise_wait_until

    late = 0

    def run() -> None:
        nonlocal late
        start = time.perf_counter()
        tick = start + period_s
        end = start + duration_s
        while tick < end:
            precise_wait_until(tick)
            lag = time.perf_counter() - tick
            if lag > 0.5 * period_s:
                late += 1
            tick += period_s
            if time.perf_counter() > tick:  # a pause: skip the lost ticks, as the runner does
                tick += (int((time.perf_counter() - tick) // period_s) + 1) * period_s

    t = threading.Thread(target=run, name="dmadrive-baseline-timer", daemon=True)
    t.start()
    t.join()
    return late


def _echo_responder(sock: Any) -> None:
    """Child process of the ``process`` echo baseline: a Notifier-based responder on the
    far end of a bench pipe, until the pipe closes."""
    from sim_backend.process import PipeBus

    bus = PipeBus(sock)
    echo = _Echo(bus)
    notifier = can.Notifier(bus, [echo], timeout=0.05)
    echo.done.wait()
    notifier.stop()
    bus.shutdown()


class _Echo(can.Listener):
    """Answers every frame with the next id; ``done`` is set when the bus fails (the
    parent closed the pipe)."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.done = threading.Event()

    def on_message_received(self, msg: can.Message) -> None:
        try:
            self.bus.send(can.Message(arbitration_id=msg.arbitration_id + 1, data=msg.data, is_extended_id=False))
        except can.CanOperationError as exc:
            if exc.error_code is None:  # not a full pipe (which loses the echo, like a bus)
                raise

    def on_error(self, exc: Exception) -> None:
        self.done.set()


@contextlib.contextmanager
def _echo_pair(bench: str) -> Iterator[can.BusABC]:
    """The host's end of a bus with a Notifier-based echo responder on the other end, of
    the same kind as the timing loop's bench: python-can ``virtual`` in this process
    (``thread``), or a bench pipe to another process (``process``)."""
    if bench == "thread":
        channel = f"dmadrive-echo-{uuid.uuid4().hex[:8]}"
        host = can.Bus(interface="virtual", channel=channel)
        responder = can.Bus(interface="virtual", channel=channel)
        notifier = can.Notifier(responder, [_Echo(responder)], timeout=0.05)
        try:
            yield host
        finally:
            notifier.stop()
            host.shutdown()
            responder.shutdown()
        return
    import multiprocessing as mp
    import socket

    from sim_backend.process import PipeBus

    host_sock, child_sock = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    proc = mp.get_context("spawn").Process(target=_echo_responder, args=(child_sock,), name="dmadrive-echo", daemon=True)
    proc.start()
    child_sock.close()
    host = PipeBus(host_sock)
    try:
        # Wait for the responder to answer once: a spawned interpreter takes a while.
        probe = can.Message(arbitration_id=0x7E0, data=b"", is_extended_id=False)
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline:
            with contextlib.suppress(can.CanOperationError):  # a full pipe: try again
                host.send(probe, timeout=0.2)
            if host.recv(timeout=0.2) is not None:
                break
        while host.recv(timeout=0.05) is not None:  # late answers to the probes
            pass
        yield host
    finally:
        host.shutdown()
        proc.join(5.0)
        if proc.is_alive():
            proc.kill()


def echo_round_trips(period_s: float, count: int, bench: str = "thread") -> list[float]:
    """Round trips of a bare python-can echo on the same kind of bus as the timing loop's
    (see :func:`_echo_pair`): send a frame, a Notifier-based responder sends it back; one
    per period. Seconds."""
    frame = can.Message(arbitration_id=0x020, data=bytes(5), is_extended_id=False)
    rtts: list[float] = []
    with _echo_pair(bench) as host:
        next_t = time.perf_counter()
        for _ in range(count):
            next_t += period_s
            t0 = time.perf_counter()
            try:
                host.send(frame, timeout=0.5)
            except can.CanOperationError:
                continue  # a full pipe: no round trip this period
            reply = host.recv(timeout=0.5)
            if reply is not None:
                rtts.append(time.perf_counter() - t0)
            pause = next_t - time.perf_counter()
            if pause > 0:
                time.sleep(pause)
    return rtts


def check_options(rate_hz: float, duration_s: float, bench: str = "process") -> None:
    """The timing options, each refused with its name."""
    check_rate(rate_hz, duration_s)
    if bench not in BENCH_KINDS:
        raise UserError(f"--bench: must be one of {', '.join(BENCH_KINDS)}, got {bench!r}")


def check_rate(rate_hz: float, duration_s: float) -> None:
    if not (math.isfinite(rate_hz) and 50.0 <= rate_hz <= 4000.0):
        raise UserError(f"--rate: must be in [50, 4000] Hz, got {rate_hz:g}")
    if not (math.isfinite(duration_s) and 0 < duration_s <= 3600):
        raise UserError(f"--duration: must be in (0, 3600] s, got {duration_s:g}")


def run_cycle_loop(
    rate_hz: float,
    duration_s: float,
    *,
    cfg: Config | None = None,
    fifo: bool = False,
    gc_pause: bool = True,
    warmup_s: float = 0.3,
    bench: str = "process",
) -> LoopRun:
    """The cycle loop alone against the simulated controllers (no baselines).

    ``bench="process"`` (default) runs the bench in its own process, as the simulated
    backend does in real time: the controllers keep their clock like devices across a
    wire. ``bench="thread"`` runs it on a thread of this process, on python-can's
    ``virtual`` bus; there the bench's clock and the host's loop share one interpreter
    lock, which on a loaded two-core machine costs both (see the README's figures).
    """
    check_options(rate_hz, duration_s, bench)
    period_s = 1.0 / rate_hz
    cfg = (cfg or Config()).model_copy(deep=True)
    cfg.experiment.period_ms = period_s * 1e3
    if bench == "thread":
        with simulated_bus(cfg, period_s) as (host_bus, runner):
            host = asyncio.run(_cycle_loop(host_bus, cfg, period_s, duration_s, fifo, gc_pause, warmup_s))
            if runner.error is not None:
                raise RuntimeError(f"the simulated bench failed: {runner.error!r}")
            return _loop_run(host, runner.core.timing_log, runner.overruns, cfg, period_s)
    with process_bus(cfg) as (host_bus, bench_process):
        host = asyncio.run(_cycle_loop(host_bus, cfg, period_s, duration_s, fifo, gc_pause, warmup_s))
    report = bench_process.final_report
    if report is None or report.error is not None:
        raise RuntimeError(f"the simulated bench failed: {report.error if report else 'it ended without its report'}")
    return _loop_run(host, report.timing_log, report.overruns, cfg, period_s)


#: where ``dmadrive timing`` runs the simulated controllers
BENCH_KINDS = ("process", "thread")


def measure_timing(
    rate_hz: float,
    duration_s: float,
    *,
    cfg: Config | None = None,
    fifo: bool = False,
    gc_pause: bool = True,
    echo_count: int | None = None,
    bench: str = "process",
) -> TimingReport:
    """The cycle loop, then both baselines, in this process (see the module docstring)."""
    run = run_cycle_loop(rate_hz, duration_s, cfg=cfg, fifo=fifo, gc_pause=gc_pause, bench=bench)
    period_s = 1.0 / rate_hz
    late_ticks = timer_late_ticks(period_s, duration_s)
    n_echo = echo_count if echo_count is not None else max(200, min(5000, int(rate_hz * min(duration_s, 3.0))))
    rtts = echo_round_trips(period_s, n_echo, bench)
    lat = run.latencies_s
    return TimingReport(
        cycles=run.cycles,
        missed=run.missed,
        rate_hz=run.cycles / run.duration_s,
        latency_p50_s=percentile(lat, 0.5),
        latency_p99_s=percentile(lat, 0.99),
        latency_max_s=max(lat) if lat else math.nan,
        bus_load=run.bus_load,
        baseline_latency_p99_s=percentile(rtts, 0.99),
        baseline_late_ticks=late_ticks,
        period_s=period_s,
        duration_s=run.duration_s,
        baseline_latency_p50_s=percentile(rtts, 0.5),
        bench_overruns=run.bench_overruns,
        scheduling=run.scheduling,
        gc_paused=gc_pause,
        events=run.events,
        bench=bench,
    )


@app.command("timing")
def timing_cmd(
    rate: float = typer.Option(1000.0, "--rate", help="cycle rate, Hz"),
    duration: float = typer.Option(10.0, "--duration", help="how long to run the loop, s (each baseline takes about as long again)"),
    fifo: bool = typer.Option(False, "--fifo", help="request SCHED_FIFO for the loop (reports whether it was granted)"),
    gc_pause: bool = typer.Option(True, "--gc-pause/--no-gc-pause", help="keep garbage collection out of the loop"),
    bench: str = typer.Option("process", "--bench", help="where the simulated controllers run: 'process' (their own, as the sim backend runs them) or 'thread' (a thread of this process)"),
    config: Path = CONFIG_OPTION,
    json_out: bool = JSON_OPTION,
) -> None:
    """Run the real cycle loop against the simulated controllers and report its timing."""
    check_options(rate, duration, bench)
    cfg = get_config(config)
    if not json_out:
        typer.echo(f"cycle loop at {rate:g} Hz for {duration:g} s, then the baselines ...", err=True)
    report = measure_timing(rate, duration, cfg=cfg, fifo=fifo, gc_pause=gc_pause, bench=bench)
    if json_out:
        echo_json(report.as_dict())
        return
    us = 1e6
    typer.echo(f"cycles            {report.cycles} in {report.duration_s:.2f} s ({report.rate_hz:.1f} Hz)")
    typer.echo(f"missed            {report.missed}   (baseline late ticks {report.baseline_late_ticks})")
    typer.echo(
        f"latency           p50 {report.latency_p50_s * us:.0f} µs  p99 {report.latency_p99_s * us:.0f} µs  "
        f"max {report.latency_max_s * us:.0f} µs"
    )
    typer.echo(f"baseline echo     p50 {report.baseline_latency_p50_s * us:.0f} µs  p99 {report.baseline_latency_p99_s * us:.0f} µs")
    typer.echo(f"bus load          {report.bus_load * 100:.1f} % of {cfg.can.bitrate / 1e6:g} Mbit/s")
    typer.echo(f"scheduling        {report.scheduling}; gc {'paused' if report.gc_paused else 'running'} in the loop")
    if report.events:
        typer.echo("events            " + ", ".join(f"{k} {v}" for k, v in sorted(report.events.items())))
