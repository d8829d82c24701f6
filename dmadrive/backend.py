"""Backends: what an experiment runs on. One interface; the hardware and the simulated bench.

A :class:`Backend` is an async context manager. Open, it gives the experiment

- :attr:`Backend.link` — the CAN link to both controllers (build the actuator with
  :meth:`Backend.actuator`),
- :attr:`Backend.force` — the PRMS force stream (:class:`~dmadrive.prms.PrmsReader`),
- :attr:`Backend.clock` — the clock the cycle runs on (the bench's virtual clock in
  lockstep, the host's monotonic clock otherwise),
- :meth:`Backend.force_time_s` — a PRMS sample's device timestamp on that clock.

:class:`HardwareBackend` opens a python-can bus from ``[can]`` (any python-can interface)
and the PRMS serial URL from ``[prms]``. :class:`SimBackend` builds the same driver
objects over the simulated bench: the driver code under test is the code that runs on
hardware. :func:`open_backend` chooses from ``[backend] kind``; this module is the only
place the driver imports ``sim_backend`` (``dmadrive sim serve`` aside, which *is* the
simulated bench). The tools that need a simulated bench without an experiment get it here
too: :func:`simulated_controllers_bus` (``bus scan``), :func:`simulated_bench_process`,
:func:`bench_pipe_bus` and :func:`precise_wait_until` (``timing``),
:func:`simulated_prms_device` (``prms stream``).
"""

from __future__ import annotations

import abc
import asyncio
import contextlib
import itertools
import logging
import os
import socket
import uuid
from collections.abc import Callable, Iterator
from typing import Any

import can

from .actuator import Actuator
from .canbus import CanLink
from .clock import Clock, MonotonicClock
from .config import CanConfig, Config
from .errors import UserError
from .model.params import Mode
from .prms import Calibration, PrmsReader, PrmsSample, reader_from_config
from .rt import fifo_scheduling

log = logging.getLogger(__name__)


class Backend(abc.ABC):
    """The bench an experiment runs on. Use ``async with``; closing it closes everything."""

    kind: str = "abstract"

    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        self.link: CanLink | None = None
        self.force: PrmsReader | None = None
        self.clock: Clock = MonotonicClock()
        self._opened = False
        self._rt = contextlib.ExitStack()  # the cycle thread's scheduling, undone on exit

    @abc.abstractmethod
    async def open(self) -> None:
        """Open the bus and the force stream."""

    async def close(self) -> None:
        """Close the force stream and the link. Safe to call twice."""
        if self.force is not None:
            await self.force.close()
        if self.link is not None:
            self.link.close()

    @property
    def realtime(self) -> bool:
        """Whether the cycle runs against the wall clock (hardware, or the simulated bench
        in real time); a lockstep bench runs in virtual time."""
        return True

    async def __aenter__(self) -> Backend:
        # SCHED_FIFO for the thread that runs the cycle (this one: the event loop's), where
        # the system grants it, before the link opens so that a reader thread inherits it;
        # never for a lockstep bench, which runs flat out and would hog a core.
        self._rt = contextlib.ExitStack()
        if self.realtime:
            status = self._rt.enter_context(fifo_scheduling())
            self.scheduling = status.message
            if not status.granted:
                log.warning("real-time scheduling: %s", status.message)
        try:
            await self.open()
        except BaseException:
            await self.close()
            self._rt.close()
            raise
        self._opened = True
        return self

    async def __aexit__(self, *exc: object) -> None:
        try:
            await self.close()
        finally:
            self._rt.close()

    #: what :meth:`__aenter__` got for the cycle's thread (one line)
    scheduling: str = "normal scheduler (not a real-time backend)"

    def push_force(self, consumer: Callable[[list[PrmsSample]], None]) -> bool:
        """Hand the force samples to ``consumer`` as they arrive, synchronously, where this
        backend can: returns whether it does. Otherwise (False, the default: a serial port,
        a TCP stream) iterate ``force.sample_batches()`` in a task.

        Call it before the bench moves (before the actuator starts). ``consumer`` gets each
        chunk's samples, as the batches would give them, when a reading task would have; it
        must be cheap; should it raise, the error is logged and no more samples are handed
        over (as a reading task would have ended)."""
        return False

    def actuator(self, **kwargs: Any) -> Actuator:
        """The DMA on this backend's link (``async with`` it to enable both motors)."""
        if self.link is None:
            raise RuntimeError("open the backend first")
        return Actuator.from_config(self.link, self.cfg, **kwargs)

    def force_time_s(self, sample: PrmsSample) -> float:
        """The sample's instant on :attr:`clock`, called as the sample arrives.

        Default (a device with its own clock): the device timestamp plus the smallest
        arrival-minus-timestamp seen so far. Every sample arrives late by the serial and OS
        delay, so the least delayed one gives the best offset; :meth:`final_force_times`
        re-maps a whole trace with the offset reached at its end."""
        candidate = self.clock.now() - sample.timestamp_us * 1e-6
        if candidate < self._force_offset:
            self._force_offset = candidate
        return sample.timestamp_us * 1e-6 + self._force_offset

    def final_force_times(self, device_s: Any, mapped_s: Any) -> Any:
        """The trace's times on :attr:`clock` once it is complete (numpy arrays in, out)."""
        return device_s + self._force_offset

    _force_offset: float = float("inf")

    def ground_truth(self) -> dict[str, Any] | None:
        """The simulated plant's true state (None on hardware)."""
        return None

    def describe(self) -> dict[str, Any]:
        return {"kind": self.kind}


def open_bus(c: CanConfig) -> can.BusABC:
    """The python-can bus ``[can]`` names, with ``[can] options`` as keyword arguments.

    socketcand (a remote bus, or ``dmadrive sim serve``) is python-can's own client as
    :class:`~dmadrive.socketcand_bus.SocketcandBus` opens it: read from the event loop
    instead of a reader thread, and ``tcp_tune = true`` unless the options say otherwise
    (TCP_NODELAY, and TCP_QUICKACK after each read and write: without them a small frame
    can wait for the ACK of the previous one, Nagle's algorithm against delayed ACKs).
    ``bitrate`` is not passed to it: the daemon's bus has its own."""
    if c.interface == "socketcand":
        from .socketcand_bus import SocketcandBus

        options = dict(c.options)
        options.setdefault("tcp_tune", True)
        return SocketcandBus(channel=c.channel, **options)
    return can.Bus(interface=c.interface, channel=c.channel, bitrate=c.bitrate, **c.options)


class HardwareBackend(Backend):
    """The real bench: a python-can bus from ``[can]``, the PRMS on ``[prms] url``."""

    kind = "hardware"

    async def open(self) -> None:
        c = self.cfg.can
        try:
            bus = open_bus(c)
        except (can.CanError, OSError, ValueError, ImportError, TypeError) as exc:
            raise UserError(f"can: cannot open interface {c.interface!r} channel {c.channel!r}: {exc}") from None
        self.link = CanLink(bus, bitrate_bit_s=c.bitrate, own_bus=True)
        self.force = reader_from_config(self.cfg.prms)
        await self.force.open()

    def describe(self) -> dict[str, Any]:
        return {"kind": self.kind, "can": self.cfg.can.model_dump(), "prms_url": self.cfg.prms.url}


_channel_ids = itertools.count()


class SimBackend(Backend):
    """The simulated bench behind the same driver objects.

    ``[sim] clock = "lockstep"``: the bench is a stepped python-can bus in virtual time and
    the PRMS bytes reach the reader through an in-memory stream. ``"realtime"``: the bench
    runs in its own thread on python-can's in-process ``virtual`` interface (or on
    ``[sim] can_interface``/``can_channel``, e.g. socketcan on vcan0) and serves the PRMS
    stream on a 127.0.0.1 TCP port that the reader opens as ``socket://``. By default
    (``[sim] realtime_process``) that bench runs in a child process, wired by a local
    packet socket, so that it never competes with the host's cycle for the interpreter.
    """

    kind = "sim"

    def __init__(self, cfg: Config, mode: Mode | str | None = None) -> None:
        super().__init__(cfg)
        self.mode = Mode(mode or cfg.experiment.mode)
        self.bench: Any = None
        self._handle: Any = None
        self._process: Any = None
        self._host_bus: can.BusABC | None = None

    async def open(self) -> None:
        from sim_backend.bench import SimBench  # this module is the simulated bench's one door

        cfg = self.cfg
        if cfg.sim.clock == "lockstep":
            self.bench = SimBench(cfg, self.mode)
            bus = self.bench.lockstep_bus()
            self.link = CanLink(bus, bitrate_bit_s=cfg.can.bitrate, own_bus=True)
            self.clock = self.link.clock
            self.force = PrmsReader.from_stream(
                self.bench.lockstep_prms_stream(),
                calibration=_calibration(cfg),
                stall_timeout_s=None,
            )
        elif cfg.sim.realtime_process:
            from sim_backend.process import ProcessBench

            # Spawned from the loop's thread (the child dies with the thread that spawned
            # it, on Linux), its warm-up awaited in a worker thread.
            self._process = ProcessBench(cfg, self.mode.value).spawn()
            await asyncio.to_thread(self._process.wait_ready)
            self.link = CanLink(self._process.host_bus, bitrate_bit_s=cfg.can.bitrate, own_bus=True)
            # Receive from now on, so frames do not pile up in the socket while the bench
            # starts (a backlog read in one gulp looks like a bus running too fast).
            self.link.start()
            self.clock = self.link.clock
            self.force = reader_from_config(cfg.prms, url=self._process.prms_url)
        else:
            interface = cfg.sim.can_interface or "virtual"
            channel = cfg.sim.can_channel or f"dmadrive-sim-{os.getpid()}-{next(_channel_ids)}"
            kwargs: dict[str, Any] = {}
            if interface != "virtual":
                kwargs["bitrate"] = cfg.can.bitrate
            try:
                bench_bus = can.Bus(interface=interface, channel=channel, **kwargs)
                self._host_bus = can.Bus(interface=interface, channel=channel, **kwargs)
            except (can.CanError, OSError, ValueError, ImportError) as exc:
                raise UserError(f"sim.can_interface: cannot open {interface!r} channel {channel!r}: {exc}") from None
            self.bench = SimBench(cfg, self.mode)
            self._handle = self.bench.start_realtime(bench_bus)
            self._bench_bus = bench_bus
            self.link = CanLink(self._host_bus, bitrate_bit_s=cfg.can.bitrate, own_bus=True)
            self.link.start()
            self.clock = self.link.clock
            self.force = reader_from_config(cfg.prms, url=self._handle.prms_url)
            await self._wait_booted()
        await self.force.open()

    async def _wait_booted(self, timeout_s: float = 5.0) -> None:
        """Like powering the bench on before the experiment: the simulated controllers
        ignore the bus while they boot, so wait until both have."""
        from .protocol import ControllerState

        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while any(c.state is ControllerState.BOOT for c in (self.bench.sun, self.bench.ring)):
            if loop.time() > deadline:
                raise UserError("sim: the simulated controllers did not boot within 5 s")
            await asyncio.sleep(0.005)

    async def close(self) -> None:
        await super().close()
        if self._process is not None:
            await asyncio.to_thread(self._process.stop)
            self._process = None
        if self._handle is not None:
            self._handle.stop()
            self._handle = None
            self._bench_bus.shutdown()

    def push_force(self, consumer: Callable[[list[PrmsSample]], None]) -> bool:
        """Lockstep: yes. The bench produces the PRMS bytes inside the host's receive (its
        plant steps there, once a cycle); they woke a reading task, which ran at the next
        pass of the event loop to take them from the stream, parse them and hand them on:
        the task's step through four coroutine frames, a stream read and a new future every
        cycle, for two samples. Now they are parsed as they are produced, and the consumer
        is called back at that same next pass of the loop (``call_soon`` where the stream
        woke the task; :meth:`CanLink.call_soon`, which spares the pass itself when it would
        run nothing else): the samples reach the trace and the record at the very moment the
        task gave them, among the same other callbacks, so the lockstep run folders are
        byte-identical (trial.mcap's order of records included). Call it from the loop."""
        reader, bench = self.force, self.bench
        if self.cfg.sim.clock != "lockstep" or reader is None or bench is None:
            return False
        link = self.link
        assert link is not None
        call_soon = link.call_soon  # the loop's, without its pass when nothing else is ready
        failed = False

        def on_bytes(data: bytes) -> None:
            if failed:
                return
            batch = reader.feed_samples(data)  # never raises on input (PrmsParser's contract)
            if batch:
                call_soon(hand_over, batch)

        def hand_over(batch: list[PrmsSample]) -> None:
            nonlocal failed
            if failed:
                return
            try:
                consumer(batch)
            except Exception:
                failed = True
                log.exception("the force samples' consumer failed; no more samples are handed over")

        bench.prms_sink.on_bytes = on_bytes  # instead of the stream's feed_data
        return True

    def force_time_s(self, sample: PrmsSample) -> float:
        if self.cfg.sim.clock == "lockstep":
            # The simulated device's clock is the plant's, which is the bus's virtual time.
            return sample.timestamp_us * 1e-6
        # Real time: the device stamps plant time; the runner knows when plant time 0 was
        # on the perf_counter clock (CLOCK_MONOTONIC, system-wide: the link's clock too).
        epoch = self._process.plant_epoch_s if self._process is not None else self._handle.runner.plant_epoch_s
        return sample.timestamp_us * 1e-6 + epoch

    def final_force_times(self, device_s: Any, mapped_s: Any) -> Any:
        # The simulated device stamps plant time and the bench knows the plant's epoch at
        # each arrival: the times mapped on arrival are already right.
        return mapped_s

    def ground_truth(self) -> dict[str, Any] | None:
        """The plant's true state; None when the bench runs in another process."""
        return None if self.bench is None else self.bench.plant.truth()

    @property
    def realtime(self) -> bool:
        return self.cfg.sim.clock != "lockstep"

    def describe(self) -> dict[str, Any]:
        return {"kind": self.kind, "clock": self.cfg.sim.clock, "seed": self.cfg.sim.seed, "mode": self.mode.value}


def _calibration(cfg: Config) -> Calibration:
    return Calibration.from_config(cfg.prms)


#: the simulated bench's modules a lockstep trial imports: what a worker process may import
#: ahead of its first trial (the campaign's fork server), named here with the bench's other door
SIM_PRELOAD_MODULES: tuple[str, ...] = ("sim_backend.bench",)


def open_backend(cfg: Config, kind: str | None = None, *, mode: Mode | str | None = None) -> Backend:
    """The backend ``kind`` ("sim" or "hardware"; default ``[backend] kind``)."""
    kind = kind or cfg.backend.kind
    if kind == "hardware":
        return HardwareBackend(cfg)
    if kind == "sim":
        return SimBackend(cfg, mode)
    raise UserError(f"backend.kind: must be 'sim' or 'hardware', got {kind!r}")


class ForceOnlyBackend:
    """The PRMS force stream alone, for a drop test: no CAN bus, no motors.

    ``kind`` "hardware" (default ``[backend] kind``): the reader on ``[prms] url``, which
    records whatever the target sees. "sim": :class:`sim_backend.drop.DropBench`, a mass of
    ``mass_kg`` reaching the target at ``speed_m_s`` is the simulated target's plant, on
    the ``[sim] clock``; its device has frames for ``record_s`` (device time). Use
    ``async with``; :attr:`force` is the :class:`~dmadrive.prms.PrmsReader`.
    """

    def __init__(
        self,
        cfg: Config,
        kind: str | None = None,
        *,
        mass_kg: float,
        speed_m_s: float,
        record_s: float,
        noise_n: float = 0.0,
    ) -> None:
        self.cfg = cfg
        self.kind = kind or cfg.backend.kind
        if self.kind not in ("sim", "hardware"):
            raise UserError(f"backend.kind: must be 'sim' or 'hardware', got {self.kind!r}")
        self._drop = (mass_kg, speed_m_s, record_s, noise_n)
        self.force: PrmsReader | None = None
        self.bench: Any = None
        self._feeder: asyncio.Task[None] | None = None

    async def __aenter__(self) -> ForceOnlyBackend:
        cfg = self.cfg
        if self.kind == "hardware":
            self.force = reader_from_config(cfg.prms)
        else:
            from sim_backend.drop import DropBench

            mass, speed, record, noise = self._drop
            self.bench = DropBench(cfg, mass, speed, record_s=record, noise_n=noise)
            if cfg.sim.clock == "lockstep":
                stream, self._feeder = self.bench.lockstep_stream()
                self.force = PrmsReader.from_stream(stream, calibration=_calibration(cfg), stall_timeout_s=None)
            else:
                self.force = reader_from_config(cfg.prms, url=self.bench.start_realtime())
        try:
            await self.force.open()
        except BaseException:
            await self.__aexit__()
            raise
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self.force is not None:
            await self.force.close()
        if self._feeder is not None:
            self._feeder.cancel()
            await asyncio.gather(self._feeder, return_exceptions=True)
        if self.bench is not None:
            self.bench.stop()

    def ground_truth(self) -> dict[str, Any] | None:
        """The simulated drop as it really was (None on hardware)."""
        return None if self.bench is None else self.bench.truth()

    def describe(self) -> dict[str, Any]:
        if self.kind == "hardware":
            return {"kind": self.kind, "prms_url": self.cfg.prms.url}
        return {"kind": self.kind, "clock": self.cfg.sim.clock, "seed": self.cfg.sim.seed}


# --------------------------------------------------------------------------- tools


@contextlib.contextmanager
def simulated_controllers_bus(cfg: Config, period_s: float) -> Iterator[tuple[can.BusABC, Any]]:
    """The two simulated controllers (free shafts) on a fresh in-process python-can
    ``virtual`` bus, run by the real-time runner in a thread of this process; yields the
    host's end of the bus and the runner (``runner.core.timing_log``, ``overruns``,
    ``error``). For ``dmadrive bus scan`` and ``dmadrive timing --bench thread``."""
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
def simulated_bench_process(cfg: Config) -> Iterator[tuple[can.BusABC, Any]]:
    """The simulated bench in its own process, as :class:`SimBackend` runs it in real
    time; yields the host's end of the bench pipe and the ``ProcessBench``, whose
    ``final_report`` (the bench's timing log, clock slips, scheduling) is there once the
    block has ended."""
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


def simulated_prms_device(cfg: Config) -> Any:
    """A simulated PRMS serial device (the demo force signal at ``[sim] prms_rate_hz``)
    serving on 127.0.0.1, started; its ``url`` is a pyserial ``socket://`` URL for the
    reader, ``stop()`` ends it. For ``dmadrive prms stream`` without ``--port``."""
    from sim_backend.prms_device import PrmsFaults, PrmsFrameSource, PrmsTcpDevice, demo_force_n

    source = PrmsFrameSource(
        cfg.sim.prms_rate_hz,
        demo_force_n,
        gain_n_per_count=cfg.prms.gain_n_per_count,
        offset_n=cfg.prms.offset_n,
        faults=PrmsFaults(seed=cfg.sim.seed),
    )
    return PrmsTcpDevice(source).start()


def bench_pipe_bus(sock: socket.socket) -> can.BusABC:
    """A python-can bus over one end of an ``AF_UNIX``/``SOCK_SEQPACKET`` pair, the kind
    the bench process talks on (for a baseline on the same kind of bus)."""
    from sim_backend.process import PipeBus

    return PipeBus(sock)


def precise_wait_until(t_s: float) -> None:
    """Return at ``time.perf_counter() >= t_s``, the simulated bench's own timer (sleep,
    then spin): for a baseline of this machine's timer lateness."""
    from sim_backend.runner import precise_wait_until as wait

    wait(t_s)
