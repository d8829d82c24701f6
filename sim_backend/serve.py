"""``dmadrive sim serve``: the simulated bench as its own process, reachable without kernel CAN.

The CAN side speaks socketcand (python-can's stock ``socketcand`` interface connects,
channel ``can0``), or attaches to a real python-can channel (``--interface socketcan
--channel vcan0``). The PRMS side is a TCP byte stream on 127.0.0.1 (pyserial
``socket://``). The controllers send heartbeats from boot whether or not a host is there.

Clocks: ``realtime`` runs the bench's precise-clock thread; ``lockstep`` ticks as soon as
the host's COMMAND for the current cycle arrives (virtual time advances one period), and
otherwise after one period of wall time, so that a bench without a host beats at its
real rate.
"""

from __future__ import annotations

import asyncio
import queue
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

from .bench import SimBench, TickedPrmsTcp
from .prms_device import PrmsTcpDevice
from .runner import RealtimeRunner
from .socketcand import SocketcandServer


class BridgeBus(can.BusABC):
    """A python-can bus whose other side is the socketcand server's clients.

    ``send`` broadcasts to every client (thread-safe); frames clients send arrive through
    :meth:`push` (called on the server's loop) and are read with ``recv``."""

    def __init__(self, server: SocketcandServer, channel: str = "can0", **kwargs: Any) -> None:
        self.server = server
        self.channel_info = f"socketcand bridge {channel}"
        self._q: queue.Queue[can.Message] = queue.Queue()
        super().__init__(channel=channel, **kwargs)

    def push(self, frame: can.Message) -> None:
        self._q.put(frame)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.server.broadcast(msg)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        try:
            return self._q.get(timeout=timeout), False
        except queue.Empty:
            return None, False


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


async def serve(cfg: Config, opts: ServeOptions, ready: Callable[[dict[str, Any]], None] | None = None,
                stop_event: asyncio.Event | None = None) -> None:
    """Run the bench until ``stop_event`` is set (or SIGINT/SIGTERM)."""
    cfg = cfg.model_copy(deep=True)
    cfg.sim.clock = "lockstep" if opts.clock == "lockstep" else "realtime"
    bench = SimBench(cfg, opts.mode)
    stop_event = stop_event or asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            loop.add_signal_handler(sig, stop_event.set)
        except (NotImplementedError, RuntimeError, ValueError):
            pass  # not the main thread (tests): the caller sets stop_event

    server: SocketcandServer | None = None
    if opts.interface is None:
        server = SocketcandServer(opts.host, opts.can_port, opts.channel)
        bus: can.BusABC = BridgeBus(server, opts.channel)
        server.on_frame = bus.push  # type: ignore[attr-defined]
        await server.start()
        can_url = f"socketcand://{opts.host}:{server.port}/{opts.channel}"
    else:
        bus = can.Bus(interface=opts.interface, channel=opts.channel)
        can_url = f"{opts.interface}:{opts.channel}"
    # The PRMS frames are written by the bench's thread as the plant produces them.
    device = TickedPrmsTcp(PrmsTcpDevice(bench.prms_source, port=opts.prms_port))
    bench.prms_sink.on_bytes = device.push
    device.start()
    runner: Any
    if opts.clock == "lockstep":
        runner = LockstepServeRunner(bench, bus, opts.idle_tick_s or cfg.experiment.period_s)
    else:
        runner = RealtimeRunner(bus, core=bench.core)
    runner.start()
    info = {"can": can_url, "can_port": server.port if server else None, "prms_url": device.url,
            "prms_port": device.port, "clock": opts.clock, "mode": Mode(opts.mode).value}
    if ready:
        ready(info)
    try:
        await stop_event.wait()
    finally:
        runner.stop()
        device.stop()
        if server is not None:
            await server.stop()
        bus.shutdown()
