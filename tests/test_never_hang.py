"""Never a hang: a send on a full queue is a counted, typed event and the cycle goes on.

The bench pipe (sim_backend/process.py) is the bus whose blocking send once hung
``dmadrive timing --rate 2000``: the host blocked in ``send`` inside its event loop while
the bench child was itself blocked sending to the host. Here the far side stops reading
and the host must keep cycling, each cycle returning by its deadline.
"""

from __future__ import annotations

import asyncio
import selectors
import socket
import time

import can
import pytest

from dmadrive import protocol, rt
from dmadrive.actuator import Actuator, DeadlineMissed, TxOverflow
from dmadrive.canbus import CanLink
from dmadrive.config import Config
from sim_backend.bench import make_sim_controllers
from sim_backend.core import BenchCore
from sim_backend.lockstep import LockstepBus
from sim_backend.process import PipeBus, TxQueueFull
from sim_backend.runner import RealtimeRunner

FRAME = can.Message(arbitration_id=0x123, data=bytes(8), is_extended_id=False)


def full_pipe() -> tuple[PipeBus, PipeBus]:
    """A pipe pair whose host -> bench direction is full (nobody reads the bench end)."""
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    host, bench = PipeBus(a), PipeBus(b)
    with pytest.raises(TxQueueFull):
        for _ in range(100_000):
            host.send(FRAME)
    return host, bench


def test_a_full_pipe_refuses_at_once_without_a_timeout() -> None:
    host, bench = full_pipe()
    try:
        t0 = time.perf_counter()
        with pytest.raises(TxQueueFull) as info:
            host.send(FRAME)
        assert time.perf_counter() - t0 < 0.5  # a bound (a hang is forever), not a speed
        assert info.value.error_code is not None and host.tx_overflows >= 2
    finally:
        host.shutdown()
        bench.shutdown()


def test_a_full_pipe_waits_for_room_at_most_the_timeout() -> None:
    host, bench = full_pipe()
    try:
        t0 = time.perf_counter()
        with pytest.raises(TxQueueFull):
            host.send(FRAME, timeout=0.05)
        waited = time.perf_counter() - t0
        assert 0.05 <= waited < 2.0
        # room again once the far side reads one packet: the next send goes through
        assert bench.recv(0.1) is not None
        host.send(FRAME, timeout=0.05)
    finally:
        host.shutdown()
        bench.shutdown()


async def test_the_link_counts_a_full_queue_as_tx_overflow_not_a_send_error() -> None:
    host, bench = full_pipe()
    link = CanLink(host)
    try:
        assert link.send(can.Message(arbitration_id=0x42, data=b"", is_extended_id=False)) is False
        events = link.take_events()
        assert [type(e) for e in events] == [TxOverflow]
        assert events[0].arbitration_id == 0x42  # type: ignore[union-attr]
        assert link.stats.tx_overflows == 1 and link.stats.send_errors == 0
    finally:
        link.close()
        host.shutdown()
        bench.shutdown()


def test_the_lockstep_bus_send_never_waits() -> None:
    cfg = Config()
    sun, ring, plant = make_sim_controllers(cfg)
    bus = LockstepBus(BenchCore([sun, ring], 0.001, plant))
    t0 = bus.clock()
    for _ in range(10_000):
        bus.send(protocol.encode(protocol.Command(0, 0.0, 0.0)), timeout=None)
    assert bus.clock() == t0  # delivered at once, virtual time unmoved


class _DeafPipe(PipeBus):
    """The bench's end of the pipe; once ``deaf`` is set it stops reading (the frames the
    host sends pile up in the pipe) but keeps sending its SYNCs and FEEDBACKs."""

    deaf = False

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self.deaf:
            time.sleep(min(timeout or 0.0, 0.01))
            return None, False
        return super()._recv_internal(timeout)


async def test_a_full_pipe_does_not_block_the_cycle_beyond_its_deadline() -> None:
    cfg = Config()
    cfg.controller.watchdog_cycles = 255  # the controllers keep answering while deaf
    period = 0.002
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    # small buffers: the pipe fills within a few dozen COMMANDs
    a.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4096)
    host_bus, bench_bus = PipeBus(a), _DeafPipe(b)
    sun, ring, plant = make_sim_controllers(cfg)
    runner = RealtimeRunner(bench_bus, [sun, ring], period, plant).start()
    link = CanLink(host_bus)
    overflows = 0
    worst_past_deadline_s = 0.0
    try:
        async with Actuator.from_config(link, cfg, period_s=period) as act:
            bench_bus.deaf = True

            async def run() -> None:
                nonlocal overflows, worst_past_deadline_s
                for _ in range(400):
                    res = await act.cycle(0.0, 0.0)
                    overflows += len(res.events_of(TxOverflow))
                    worst_past_deadline_s = max(worst_past_deadline_s, res.timing.returned_s - res.timing.deadline_s)
                    if overflows >= 20:
                        break

            # A bound on the whole run: a blocking send would hang here forever.
            await asyncio.wait_for(run(), timeout=30.0)
    finally:
        link.close()
        runner.stop()
        host_bus.shutdown()
        bench_bus.shutdown()
    assert overflows >= 20
    assert act.stats.tx_overflows >= overflows
    assert link.stats.tx_overflows >= overflows
    # Each cycle ended at its deadline, not after a blocked send (a generous bound for a
    # loaded machine's event loop; a blocked send would be unbounded).
    assert worst_past_deadline_s < 0.5
    assert runner.error is None


async def test_after_a_pause_the_host_answers_the_newest_sync_not_the_backlog() -> None:
    """On a bus read through its file descriptor (the bench pipe, SocketCAN) the Notifier
    takes one frame per loop turn; after a pause the backlog is still in the interface.
    The cycle must drain it and answer the newest SYNC."""
    cfg = Config()
    cfg.controller.watchdog_cycles = 255
    period = 0.002
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    host_bus, bench_bus = PipeBus(a), PipeBus(b)
    sun, ring, plant = make_sim_controllers(cfg)
    runner = RealtimeRunner(bench_bus, [sun, ring], period, plant).start()
    link = CanLink(host_bus)
    try:
        async with Actuator.from_config(link, cfg, period_s=period) as act:
            for _ in range(5):
                await act.cycle(0.0, 0.0)
            time.sleep(25 * period)  # the host stalls (the event loop with it)
            res = await act.cycle(0.0, 0.0)
            bench_next = runner.core.cycle  # the counter of the next SYNC the bench sends
            missed = res.events_of(DeadlineMissed)
    finally:
        link.close()
        runner.stop()
        host_bus.shutdown()
        bench_bus.shutdown()
    assert runner.error is None
    # ~25 cycles queued up: skipped in one event, the newest one answered (the bench may
    # have sent one or two more SYNCs since, on this busy machine)
    assert missed and missed[0].skipped >= 10
    behind = (bench_next - 1 - res.cycle) % protocol.CYCLE_MODULUS
    assert behind <= 3, f"answered cycle {res.cycle}, the bench is at {bench_next - 1}"


async def test_a_host_that_wakes_late_with_a_controller_silent_does_not_chain_cycles() -> None:
    """The ring is silent, so no cycle completes and every wait ends at its deadline; the
    host wakes half a period late each time, so at every deadline the next SYNC has
    already arrived. Without a bound one ``cycle()`` moved on to it, waited for its
    deadline, woke late again, and so on: the call never returned (5 s seen). Now it looks
    once at what has arrived past the deadline, moves on at most to the newest cycle in
    it, and finishes that one by its own deadline."""
    cfg = Config()
    cfg.controller.watchdog_cycles = 255
    period = 0.004
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    host_bus, bench_bus = PipeBus(a), PipeBus(b)
    sun, ring, plant = make_sim_controllers(cfg)
    runner = RealtimeRunner(bench_bus, [sun, ring], period, plant).start()
    link = CanLink(host_bus)
    late_s = 0.5 * period
    recv = link.recv

    async def wakes_late(timeout_s: float | None = None) -> can.Message | None:
        frame = await recv(timeout_s)
        if frame is None and timeout_s:
            time.sleep(late_s)  # the whole host (its event loop) is late
        return frame

    elapsed: list[float] = []
    results = []
    try:
        async with Actuator.from_config(link, cfg, period_s=period) as act:
            ring.set_silent(True)
            link.recv = wakes_late  # type: ignore[method-assign]
            for _ in range(8):
                t0 = time.perf_counter()
                results.append(await asyncio.wait_for(act.cycle(0.0, 0.0), 2.0))  # a hang guard only
                elapsed.append(time.perf_counter() - t0)
            link.recv = recv  # type: ignore[method-assign]
            bound_s = act.sync_timeout_s + 2 * (period + act.feedback_timeout_s + late_s)
    finally:
        link.close()
        runner.stop()
        host_bus.shutdown()
        bench_bus.shutdown()
    assert runner.error is None
    assert all(r.ring is None for r in results[1:])
    # the bound plus scheduling slack on a busy machine (a chain is unbounded)
    assert max(elapsed) < bound_s + 0.1, [round(e * 1e3, 1) for e in elapsed]
    # and the chain is cut: a call moves on by the one SYNC that had arrived, no more
    skipped = [e.skipped for r in results for e in r.events_of(DeadlineMissed)]
    assert max(skipped, default=0) <= 2, skipped


def test_the_loop_dmadrive_runs_on_waits_in_microseconds_not_milliseconds() -> None:
    """asyncio's default loop on Linux waits in whole milliseconds (epoll), rounded up;
    dmadrive.rt's waits in microseconds, and the Actuator can tell the two apart."""
    loop = rt.new_event_loop()
    try:
        assert rt.timer_resolution_s(loop) == 1e-6
    finally:
        loop.close()
    default = asyncio.new_event_loop()
    try:
        if isinstance(getattr(default, "_selector", None), selectors.EpollSelector):
            assert rt.timer_resolution_s(default) == 1e-3
    finally:
        default.close()


async def test_the_tests_run_on_that_loop() -> None:
    assert rt.timer_resolution_s(asyncio.get_running_loop()) == 1e-6


def test_rt_run_runs_a_coroutine_to_completion() -> None:
    async def answer() -> int:
        await asyncio.sleep(0.0005)
        return 42

    assert rt.run(answer()) == 42
