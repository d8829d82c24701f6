"""The simulated benches the driver tests run on (helpers only; the tests are in the
test_canbus / test_motor / test_actuator / test_cli_bus files).

Three kinds of bus, the same driver code on each:

- ``lockstep``: :class:`sim_backend.lockstep.LockstepBus`, virtual time, deterministic;
- ``virtual``: the real-time runner's thread on python-can's in-process ``virtual`` bus;
- ``vcan0``: the real-time runner on SocketCAN vcan0 (skipped, with the reason, where the
  kernel has no vcan0 or no AF_CAN, as on the project's CI machine).
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import socket
import uuid
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field

import can
import pytest

from dmadrive import protocol
from dmadrive.actuator import Actuator
from dmadrive.canbus import CanLink
from dmadrive.config import Config
from sim_backend.bench import make_sim_controllers
from sim_backend.controller import SimController
from sim_backend.core import BenchCore
from sim_backend.faults import WireFaults
from sim_backend.lockstep import LockstepBus
from sim_backend.runner import RealtimeRunner

BUS_KINDS = ("lockstep", "virtual", "vcan0")
REALTIME_PERIOD_S = 0.002
"""The real-time benches run at 500 Hz: the tests check behaviour, not speed, on a shared
machine where 1 kHz is the benchmark's business."""


def vcan0_unavailable() -> str | None:
    """Why vcan0 cannot be used here, or None if it can."""
    if not os.path.exists("/sys/class/net/vcan0"):
        return "no vcan0 interface (/sys/class/net/vcan0 missing; `ip link add vcan0 type vcan`)"
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)  # type: ignore[attr-defined]
        s.close()
    except (AttributeError, OSError) as exc:
        return f"kernel has no AF_CAN raw sockets: {exc}"
    return None


@dataclass
class Bench:
    """One simulated bench and the host link to it."""

    kind: str
    cfg: Config
    link: CanLink
    sun: SimController
    ring: SimController
    core: BenchCore
    period_s: float
    runner: RealtimeRunner | None = None
    sent: list[can.Message] = field(default_factory=list)

    @property
    def realtime(self) -> bool:
        return self.runner is not None

    def actuator(self, **kwargs: object) -> Actuator:
        return Actuator.from_config(self.link, self.cfg, period_s=self.period_s, **kwargs)  # type: ignore[arg-type]

    async def eventually(self, predicate: Callable[[], bool], what: str, bound_s: float = 3.0) -> None:
        """Wait until the bench side shows ``predicate`` (the runner thread works at its own
        pace; in lockstep everything has already happened). A bound, not a timing check."""
        if self.runner is None:
            assert predicate(), what
            return
        loop = asyncio.get_running_loop()
        end = loop.time() + bound_s
        while not predicate():
            if loop.time() > end:
                raise AssertionError(f"not within {bound_s} s: {what}")
            await asyncio.sleep(0.005)

    def sent_messages(self) -> list[protocol.Message]:
        return [protocol.decode(f) for f in self.sent]


def record_sends(link: CanLink, into: list[can.Message]) -> None:
    """Keep a copy of every frame the host sends (the driver calls ``link.send``)."""
    original = link.send

    def send(frame: can.Message) -> bool:
        into.append(frame)
        return original(frame)

    link.send = send  # type: ignore[method-assign]


@contextlib.asynccontextmanager
async def open_bench(
    kind: str,
    cfg: Config | None = None,
    *,
    period_s: float | None = None,
    faults: WireFaults | None = None,
) -> AsyncIterator[Bench]:
    """The bench of ``kind`` with both controllers on free shafts, and a host link."""
    cfg = cfg or Config()
    faults = faults or WireFaults()
    sun, ring, plant = make_sim_controllers(cfg)
    runner = None
    buses: list[can.BusABC] = []
    if kind == "lockstep":
        period = period_s or 0.001
        core = BenchCore([sun, ring], period, plant, faults=faults)
        host_bus: can.BusABC = LockstepBus(core)
        buses.append(host_bus)
    elif kind in ("virtual", "vcan0"):
        period = period_s or REALTIME_PERIOD_S
        if kind == "virtual":
            channel = f"dmadrive-test-{uuid.uuid4().hex[:8]}"
            bench_bus = can.Bus(interface="virtual", channel=channel)
            host_bus = can.Bus(interface="virtual", channel=channel)
        else:
            reason = vcan0_unavailable()
            if reason:
                pytest.skip(f"vcan0: {reason}")
            bench_bus = can.Bus(interface="socketcan", channel="vcan0")
            host_bus = can.Bus(interface="socketcan", channel="vcan0")
        buses += [bench_bus, host_bus]
        runner = RealtimeRunner(bench_bus, [sun, ring], period, plant, faults=faults)
        core = runner.core
    else:
        raise ValueError(f"unknown bus kind {kind!r}")
    link = CanLink(host_bus)
    bench = Bench(kind, cfg, link, sun, ring, core, period, runner)
    record_sends(link, bench.sent)
    try:
        if runner is not None:
            runner.start()
        link.start()
        yield bench
    finally:
        link.close()
        if runner is not None:
            runner.stop()
        for b in buses:
            b.shutdown()
        if runner is not None and runner.error is not None:
            raise AssertionError(f"the bench runner failed: {runner.error!r}")


bus_kind = pytest.mark.parametrize("kind", BUS_KINDS)
