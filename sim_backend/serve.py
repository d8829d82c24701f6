"""``dmadrive sim serve``: the simulated bench as its own process, reachable without kernel CAN.

The CAN side speaks socketcand (python-can's stock ``socketcand`` interface connects,
channel ``can0``), served by the bench's own thread (:mod:`.socketcand_bridge`: no hand-over
to another thread between a COMMAND's arrival and the controllers), or attaches to a real
python-can channel (``--interface socketcan --channel vcan0``). The PRMS side is a TCP
byte stream on 127.0.0.1 (pyserial ``socket://``). The controllers send heartbeats from
boot whether or not a host is there.

Clocks: ``realtime`` runs the bench's precise-clock thread; ``lockstep`` ticks as soon as
the host's COMMAND for the current cycle arrives (virtual time advances one period), and
otherwise after one period of wall time, so that a bench without a host beats at its
real rate.

One host after another (socketcand only): when the connection that drove the bus closes
(the end of a trial, or a crash), the bench is reset: a fresh plant with the link at its
start angle, controllers booting afresh (a watchdog fault the last host left behind is
gone; on the lockstep clock they are on and booted already, see ``[sim] cold_start``).
Listeners that send nothing (``bus scan``) neither start nor end a session.

The bench a host expects: the served bench is one mode, one period and one start angle,
and a host that assumes another would plan its approach for a bench that is not there.
A dmadrive host asks first (``< dmadrive_bench mode=... period_ms=... start_angle_rad=... >``
on a connection of its own, see :mod:`.socketcand`); the server answers ``< ok >`` or
refuses with the reason, which the host reports as a set-up error (exit 2).
"""

from __future__ import annotations

import asyncio
import contextlib
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import can

from dmadrive import protocol
from dmadrive.config import Config
from dmadrive.model.params import Mode
from dmadrive.rt import fifo_scheduling

from .bench import SimBench, TickedPrmsTcp
from .prms_device import PrmsTcpDevice
from .runner import RealtimeRunner
from .serve_latency import LatencySummary
from .socketcand_bridge import SocketcandBridge


@dataclass
class ServeOptions:
    host: str = "127.0.0.1"
    can_port: int = 29536
    prms_port: int = 29537
    clock: str = "realtime"
    interface: str | None = None  # None = socketcand server; else a python-can interface
    channel: str = "can0"
    mode: Mode = Mode.DMA
    #: lockstep: tick after this much wall time without the cycle's COMMAND (None = one
    #: period, so that a bench without a host beats at its real rate)
    idle_tick_s: float | None = None


class LockstepServeRunner:
    """Lockstep over a real transport: tick when the cycle's COMMAND is in, or after
    ``idle_tick_s`` of wall time without one."""

    def __init__(self, bench: SimBench, bus: can.BusABC, idle_tick_s: float) -> None:
        self.bench, self.bus = bench, bus
        self.idle_tick_s = idle_tick_s
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.virtual_s = 0.0

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="dmadrive-sim-lockstep", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)

    def _run(self) -> None:
        core = self.bench.core
        period = core.period_s
        for f in core.poll(0.0):
            self.bus.send(f)
        k = 0
        while not self._stop.is_set():
            k += 1
            self.virtual_s = k * period
            for f in core.tick(self.virtual_s):
                self.bus.send(f)
            waiting_for = (core.cycle - 1) % protocol.CYCLE_MODULUS
            deadline = time.monotonic() + self.idle_tick_s
            while not self._stop.is_set():
                msg = self.bus.recv(timeout=max(0.0, deadline - time.monotonic()))
                if msg is None:
                    break
                for f in core.deliver(msg, self.virtual_s):
                    self.bus.send(f)
                decoded = protocol.Decoder().decode(msg)
                if isinstance(decoded, protocol.Command) and decoded.cycle == waiting_for:
                    break


def bench_mismatch(cfg: Config, mode: Mode, expected: dict[str, str]) -> str | None:
    """Why the bench ``cfg``/``mode`` is not the bench a host ``expected``, or None.

    ``expected`` holds text values for ``mode``, ``period_ms`` and ``start_angle_rad``
    (any may be absent; an unknown key is ignored, so a newer host can ask for more)."""
    ours = {
        "mode": Mode(mode).value,
        "period_ms": cfg.experiment.period_ms,
        "start_angle_rad": cfg.bench.start_angle_rad,
    }
    differs = []
    if "mode" in expected and expected["mode"] != ours["mode"]:
        differs.append(f"mode {expected['mode']} (served: {ours['mode']})")
    for key, tol, unit in (("period_ms", 1e-6, " ms"), ("start_angle_rad", 1e-4, " rad")):
        if key not in expected:
            continue
        try:
            value = float(expected[key])
        except ValueError:
            return f"{key}: not a number: {expected[key]!r}"
        if not abs(value - float(ours[key])) <= tol:
            differs.append(f"{key} {value:g}{unit} (served: {float(ours[key]):g}{unit})")
    if not differs:
        return None
    return (
        f"the host expects {', '.join(differs)}: start `dmadrive sim serve --mode {expected.get('mode', 'dma')} "
        f"--period-ms {expected.get('period_ms', '1')}` with the host's [bench] config"
    )


class ServedBench:
    """The bench behind ``sim serve`` and its runner, which :meth:`reset` replaces by a
    fresh one (same config) between hosts. The bus and the PRMS port stay."""

    def __init__(self, cfg: Config, opts: ServeOptions, bus: can.BusABC, device: TickedPrmsTcp) -> None:
        self.cfg, self.opts, self.bus, self.device = cfg, opts, bus, device
        self.resets = 0
        #: called with each session's SYNC -> COMMAND latencies and its number (from 1)
        #: when the host that drove it leaves (socketcand only), on the server's loop
        self.on_session: Callable[[int, LatencySummary], None] | None = None
        self._lock = threading.Lock()
        self.bench, self.runner = self._start()

    def _start(self) -> tuple[SimBench, Any]:
        bench = SimBench(self.cfg, self.opts.mode)
        # The PRMS frames are written by the bench's thread as the plant produces them.
        self.device.device.source = bench.prms_source
        bench.prms_sink.on_bytes = self.device.push
        runner: Any
        if self.opts.clock == "lockstep":
            runner = LockstepServeRunner(bench, self.bus, self.opts.idle_tick_s or self.cfg.experiment.period_s)
        else:
            runner = RealtimeRunner(self.bus, core=bench.core)
        runner.start()
        return bench, runner

    def reset(self) -> None:
        """Stop the runner, forget what the last host sent, start a fresh bench."""
        with self._lock:
            self.runner.stop()
            summary = None
            if isinstance(self.bus, SocketcandBridge):
                self.bus.drain()
                summary = self.bus.probe.summary()
                self.bus.probe.reset()
            self.bench, self.runner = self._start()
            self.resets += 1
        if summary is not None and self.on_session is not None:
            self.on_session(self.resets, summary)

    def stop(self) -> None:
        with self._lock:
            self.runner.stop()


async def serve(
    cfg: Config,
    opts: ServeOptions,
    ready: Callable[[dict[str, Any]], None] | None = None,
    stop_event: asyncio.Event | None = None,
    on_session: Callable[[int, LatencySummary], None] | None = None,
) -> None:
    """Run the bench until ``stop_event`` is set (or SIGINT/SIGTERM/SIGHUP).

    ``on_session(n, summary)``: after each host that drove the bus leaves, its SYNC ->
    COMMAND latencies (see :mod:`.serve_latency`).

    In real time the loop's thread asks for SCHED_FIFO first (where the system grants it),
    so that every thread started after it inherits it: the bench's clock, the socketcand
    server's forwarding and the PRMS device, as the child of a real-time ``run`` has it.
    ``ready``'s ``scheduling`` says what it got."""
    with contextlib.ExitStack() as rt:
        scheduling = "normal scheduler (lockstep clock)"
        if opts.clock != "lockstep":
            scheduling = rt.enter_context(fifo_scheduling()).message
        await _serve(cfg, opts, ready, stop_event, scheduling, on_session)


async def _serve(
    cfg: Config,
    opts: ServeOptions,
    ready: Callable[[dict[str, Any]], None] | None,
    stop_event: asyncio.Event | None,
    scheduling: str,
    on_session: Callable[[int, LatencySummary], None] | None = None,
) -> None:
    cfg = cfg.model_copy(deep=True)
    cfg.sim.clock = "lockstep" if opts.clock == "lockstep" else "realtime"
    stop_event = stop_event or asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM, getattr(signal, "SIGHUP", None)):
        if sig is None:
            continue
        try:
            loop.add_signal_handler(sig, stop_event.set)
        except (NotImplementedError, RuntimeError, ValueError):
            pass  # not the main thread (tests): the caller sets stop_event

    bridge: SocketcandBridge | None = None
    if opts.interface is None:
        # The bench's own thread serves the socketcand clients (see .socketcand_bridge).
        bridge = SocketcandBridge(
            opts.host,
            opts.can_port,
            opts.channel,
            bench_check=lambda expected: bench_mismatch(cfg, opts.mode, expected),
        )
        bus: can.BusABC = bridge
        can_url = f"socketcand://{opts.host}:{bridge.port}/{opts.channel}"
    else:
        bus = can.Bus(interface=opts.interface, channel=opts.channel)
        can_url = f"{opts.interface}:{opts.channel}"
    device = TickedPrmsTcp(PrmsTcpDevice(SimBench(cfg, opts.mode).prms_source, port=opts.prms_port))
    device.start()
    served = ServedBench(cfg, opts, bus, device)
    served.on_session = on_session
    if bridge is not None:
        # Called on the bench's thread, which the reset stops and joins: hand it to the loop.
        def session_ended() -> None:
            loop.call_soon_threadsafe(served.reset)

        bridge.on_session_end = session_ended
    info = {
        "can": can_url,
        "can_port": bridge.port if bridge else None,
        "prms_url": device.url,
        "prms_port": device.port,
        "clock": opts.clock,
        "mode": Mode(opts.mode).value,
        "period_ms": cfg.experiment.period_ms,
        "start_angle_rad": cfg.bench.start_angle_rad,
        "scheduling": scheduling,
    }
    if ready:
        ready(info)
    try:
        await stop_event.wait()
    finally:
        served.stop()
        device.stop()
        bus.shutdown()
