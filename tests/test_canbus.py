"""CanLink: the frame stream, send, error frames and bus state as events, counters, bus load.

Fake buses stand in where the behaviour needed is the bus's (error frames, bus states,
failures); python-can's virtual bus where it is a real round trip.
"""

from __future__ import annotations

import asyncio
import queue
import time
import uuid
from collections import deque

import can
import pytest

from dmadrive import protocol
from dmadrive.canbus import (
    BusStateEvent,
    CanLink,
    ErrorFrameEvent,
    LinkClosed,
    LinkError,
    ReceiveFailed,
    SendFailed,
    TxOverflow,
)
from sim_backend.faults import CAN_ERR_BUSOFF, CAN_ERR_CRTL, CAN_ERR_PROT

CAN_ERR_CRTL_TX_PASSIVE = 0x20


class FakeBus(can.BusABC):
    """A bus fed from the test: frames pushed with :meth:`push`, a settable ``state``,
    sends recorded or refused."""

    def __init__(self, **kwargs: object) -> None:
        self.channel_info = "fake bus"
        self._q: queue.Queue[can.Message | BaseException] = queue.Queue()
        self._state = can.BusState.ACTIVE
        self.sent: list[can.Message] = []
        self.refuse_sends = False
        self.refusal = "Transmit buffer full"
        super().__init__(channel="fake", **kwargs)

    def push(self, item: can.Message | BaseException) -> None:
        self._q.put(item)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        try:
            item = self._q.get(timeout=timeout)
        except queue.Empty:
            return None, False
        if isinstance(item, BaseException):
            raise item
        return item, False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.refuse_sends:
            raise can.CanOperationError(self.refusal)
        self.sent.append(msg)

    @property
    def state(self) -> can.BusState:
        return self._state

    @state.setter
    def state(self, value: can.BusState) -> None:
        self._state = value


class SteppedFakeBus(can.BusABC):
    """A stepped bus: frames scheduled at virtual times; recv advances time."""

    stepped = True

    def __init__(self) -> None:
        self.channel_info = "stepped fake"
        self.now_s = 0.0
        self.schedule: deque[tuple[float, can.Message]] = deque()
        super().__init__(channel="stepped")

    def clock(self) -> float:
        return self.now_s

    def at(self, t_s: float, frame: can.Message) -> None:
        self.schedule.append((t_s, frame))

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        pass

    def recv(self, timeout: float | None = None) -> can.Message | None:
        limit = self.now_s + (1e9 if timeout is None else timeout)
        if self.schedule and self.schedule[0][0] <= limit:
            t, frame = self.schedule.popleft()
            self.now_s = max(self.now_s, t)
            return frame
        self.now_s = limit
        return None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.recv(timeout), False


def sync(cycle: int) -> can.Message:
    return protocol.encode(protocol.Sync(cycle))


def error_frame(cls: int, data1: int = 0) -> can.Message:
    return can.Message(
        arbitration_id=cls, is_error_frame=True, is_extended_id=False, dlc=8, data=bytes([0, data1, 0, 0, 0, 0, 0, 0])
    )


async def until(predicate, bound_s: float = 3.0) -> None:  # type: ignore[no-untyped-def]
    """Let the Notifier thread catch up (a bound, not a timing check)."""
    end = time.monotonic() + bound_s
    while not predicate():
        assert time.monotonic() < end, "the link did not receive in time"
        await asyncio.sleep(0.002)


@pytest.fixture
def virtual_pair():  # type: ignore[no-untyped-def]
    channel = f"canbus-test-{uuid.uuid4().hex[:8]}"
    host = can.Bus(interface="virtual", channel=channel)
    other = can.Bus(interface="virtual", channel=channel)
    yield host, other
    host.shutdown()
    other.shutdown()


# --------------------------------------------------------------------------- stream


async def test_frames_arrive_in_order_stamped_on_the_link_clock(virtual_pair) -> None:  # type: ignore[no-untyped-def]
    host, other = virtual_pair
    async with CanLink(host) as link:
        t_before = link.clock.now()
        frames = [sync(c) for c in (7, 8, 9)]
        for f in frames:
            other.send(f)
        got = [await link.recv(2.0) for _ in frames]
        t_after = link.clock.now()
    assert [protocol.decode(f) for f in got] == [protocol.Sync(7), protocol.Sync(8), protocol.Sync(9)]
    stamps = [f.timestamp for f in got]
    assert stamps == sorted(stamps)
    assert t_before <= stamps[0] and stamps[-1] <= t_after
    assert link.stats.frames_in == 3
    assert link.stats.bits_in == sum(protocol.frame_bits(f) for f in frames)


async def test_async_iteration_yields_frames_and_ends_when_closed(virtual_pair) -> None:  # type: ignore[no-untyped-def]
    host, other = virtual_pair
    link = CanLink(host)
    link.start()
    seen: list[protocol.Message] = []

    async def consume() -> None:
        async for frame in link:
            seen.append(protocol.decode(frame))
            if len(seen) == 2:
                link.close()

    task = asyncio.create_task(consume())
    other.send(sync(1))
    other.send(sync(2))
    await asyncio.wait_for(task, 5.0)
    assert seen == [protocol.Sync(1), protocol.Sync(2)]
    with pytest.raises(LinkClosed):
        await link.recv(0.01)


async def test_recv_times_out_with_none(virtual_pair) -> None:  # type: ignore[no-untyped-def]
    host, _ = virtual_pair
    async with CanLink(host) as link:
        assert await link.recv(0.005) is None
        assert await link.recv(0) is None
        assert link.stats.frames_in == 0


async def test_close_wakes_a_waiting_receiver(virtual_pair) -> None:  # type: ignore[no-untyped-def]
    host, _ = virtual_pair
    link = CanLink(host)
    link.start()
    task = asyncio.create_task(link.recv(None))
    await asyncio.sleep(0.01)
    link.close()
    with pytest.raises(LinkClosed):
        await asyncio.wait_for(task, 5.0)


async def test_send_reaches_the_bus_and_is_counted(virtual_pair) -> None:  # type: ignore[no-untyped-def]
    host, other = virtual_pair
    async with CanLink(host) as link:
        frame = protocol.encode(protocol.Command(3, 0.1, -0.2))
        assert link.send(frame)
        assert frame.timestamp <= link.clock.now()
        echo = other.recv(2.0)
        assert echo is not None and protocol.decode(echo) == protocol.decode(frame)
        assert link.stats.frames_out == 1
        assert link.stats.bits_out == protocol.frame_bits(frame)


async def test_listeners_see_every_frame_and_their_failures_are_counted() -> None:
    bus = FakeBus()
    async with CanLink(bus, own_bus=True) as link:
        heard: list[int] = []
        link.add_listener(lambda f: heard.append(f.arbitration_id))

        def broken(frame: can.Message) -> None:
            raise RuntimeError("listener bug")

        remove = link.add_listener(broken)
        bus.push(sync(1))
        await until(lambda: link.stats.frames_in == 1)
        remove()
        bus.push(sync(2))
        await until(lambda: link.stats.frames_in == 2)
        assert heard == [0x010, 0x010]
        assert link.stats.listener_errors == 1
        assert link.pending == 2  # the frames are still queued for the consumer


async def test_listeners_for_ids_see_only_their_frames() -> None:
    bus = FakeBus()
    async with CanLink(bus, own_bus=True) as link:
        every: list[int] = []
        some: list[int] = []
        other: list[int] = []
        link.add_listener(lambda f: every.append(f.arbitration_id))
        hb = protocol.encode(protocol.Heartbeat(1, protocol.ControllerState.IDLE, protocol.Fault(0), 1))
        h = hb.arbitration_id
        remove = link.add_listener(lambda f: some.append(f.arbitration_id), ids=(0x010, h, h))
        link.add_listener(lambda f: other.append(f.arbitration_id), ids=[h + 1])

        def broken(frame: can.Message) -> None:
            raise RuntimeError("listener bug")

        link.add_listener(broken, ids={0x010})
        for frame in (sync(1), hb, protocol.encode(protocol.Command(1, 0.0, 0.0)), sync(2)):
            bus.push(frame)
        await until(lambda: link.stats.frames_in == 4)
        remove()
        bus.push(sync(3))
        bus.push(hb)
        await until(lambda: link.stats.frames_in == 6)
    assert every == [0x010, h, 0x020, 0x010, 0x010, h]
    assert some == [0x010, h, 0x010]  # once each (a repeated id is one), nothing after remove()
    assert other == []
    assert link.stats.listener_errors == 3  # sync 1, 2, 3
    assert link.pending == 6


async def test_queue_is_bounded_and_drops_the_oldest() -> None:
    bus = FakeBus()
    async with CanLink(bus, queue_size=2, own_bus=True) as link:
        for c in range(5):
            bus.push(sync(c))
        await until(lambda: link.stats.frames_in == 5)
        assert link.stats.dropped_frames == 3
        got = [protocol.decode(await link.recv(0)) for _ in range(2)]  # type: ignore[arg-type]
        assert got == [protocol.Sync(3), protocol.Sync(4)]


# --------------------------------------------------------------------------- events


async def test_error_frames_become_typed_events_not_frames() -> None:
    bus = FakeBus()
    async with CanLink(bus, own_bus=True) as link:
        bus.push(error_frame(CAN_ERR_BUSOFF))
        bus.push(error_frame(CAN_ERR_CRTL, CAN_ERR_CRTL_TX_PASSIVE))
        bus.push(error_frame(CAN_ERR_PROT))
        bus.push(sync(5))
        frame = await link.recv(2.0)
        assert frame is not None and protocol.decode(frame) == protocol.Sync(5)
        events = link.take_events()
    assert [type(e) for e in events] == [ErrorFrameEvent] * 3
    bus_off, passive, prot = events
    assert bus_off.bus_off and not bus_off.error_passive and "bus-off" in bus_off.description
    assert passive.error_passive and not passive.bus_off and "error passive" in passive.description
    assert not prot.bus_off and not prot.error_passive and "protocol violation" in prot.description
    assert link.stats.error_frames == 3
    assert link.stats.frames_in == 1
    assert link.take_events() == []


async def test_bus_state_changes_become_events() -> None:
    bus = FakeBus()
    async with CanLink(bus, state_poll_s=0.0, own_bus=True) as link:
        assert await link.recv(0) is None  # polls: ACTIVE at first is no event
        assert link.take_events() == []
        bus.state = can.BusState.PASSIVE
        await link.recv(0)
        bus.state = can.BusState.ERROR
        await link.recv(0)
        await link.recv(0)  # unchanged: no second event
        events = link.take_events()
    assert [type(e) for e in events] == [BusStateEvent, BusStateEvent]
    assert events[0].error_passive and events[0].previous is can.BusState.ACTIVE
    assert events[1].bus_off and events[1].previous is can.BusState.PASSIVE


async def test_a_bus_without_state_is_not_asked_again() -> None:
    class NoState(FakeBus):
        asked = 0

        @property
        def state(self) -> can.BusState:
            NoState.asked += 1
            raise NotImplementedError

    bus = NoState()
    async with CanLink(bus, state_poll_s=0.0, own_bus=True) as link:
        assert link.poll_state() is None
        await link.recv(0)
        await link.recv(0)
    assert NoState.asked == 1
    assert link.take_events() == []


async def test_a_refused_send_is_an_event_not_an_exception() -> None:
    bus = FakeBus()
    bus.refusal = "interface down"
    async with CanLink(bus, own_bus=True) as link:
        bus.refuse_sends = True
        assert link.send(sync(1)) is False
        bus.refuse_sends = False
        assert link.send(sync(2)) is True
        events = link.take_events()
    assert len(events) == 1 and isinstance(events[0], SendFailed)
    assert events[0].arbitration_id == 0x010 and "interface down" in events[0].error
    assert link.stats.send_errors == 1 and link.stats.frames_out == 1


async def test_a_full_transmit_queue_is_a_tx_overflow() -> None:
    # SocketCAN's wording after its poll timed out; the errno form is in test_never_hang
    bus = FakeBus()
    async with CanLink(bus, own_bus=True) as link:
        bus.refuse_sends = True
        assert link.send(sync(1)) is False
        events = link.take_events()
    assert len(events) == 1 and isinstance(events[0], TxOverflow) and events[0].arbitration_id == 0x010
    assert link.stats.tx_overflows == 1 and link.stats.send_errors == 0


# python-can's reader thread re-raises after reporting; that thread's end is the point here.
@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")
async def test_a_failed_receiver_is_reported_and_recv_does_not_hang() -> None:
    bus = FakeBus()
    async with CanLink(bus, own_bus=True) as link:
        bus.push(can.CanOperationError("adapter unplugged"))
        await until(lambda: bool(link._events))
        events = link.take_events()
        assert isinstance(events[0], ReceiveFailed) and "adapter unplugged" in events[0].error
        assert await link.recv(0.01) is None
        with pytest.raises(LinkError, match="adapter unplugged"):
            await link.recv(None)


# --------------------------------------------------------------------------- stepped


async def test_stepped_link_uses_the_bus_clock_and_refuses_another() -> None:
    bus = SteppedFakeBus()
    with pytest.raises(ValueError, match="own clock"):
        CanLink(bus, clock=object())  # type: ignore[arg-type]
    link = CanLink(bus, own_bus=True)
    bus.at(0.004, sync(1))
    assert await link.recv(0.001) is None
    assert bus.now_s == pytest.approx(0.001)  # advanced by exactly the timeout
    frame = await link.recv(0.010)
    assert frame is not None and frame.timestamp == pytest.approx(0.004)
    assert link.clock.now() == pytest.approx(0.004)
    link.close()


async def test_stepped_wait_drives_the_bus_when_nobody_reads() -> None:
    bus = SteppedFakeBus()
    link = CanLink(bus, own_bus=True)
    fut: asyncio.Future[int] = asyncio.get_running_loop().create_future()
    link.add_listener(lambda f: fut.done() or fut.set_result(protocol.decode(f).cycle))  # type: ignore[union-attr]
    bus.at(0.003, sync(42))
    assert await link.wait(fut, 0.010) is True
    assert fut.result() == 42
    assert link.pending == 1  # the frame stays queued for the stream's consumer
    never: asyncio.Future[None] = asyncio.get_running_loop().create_future()
    assert await link.wait(never, 0.005) is False
    assert bus.now_s == pytest.approx(0.008)
    link.close()


async def test_stepped_recv_lets_a_task_woken_by_a_frame_run_before_the_next_frame() -> None:
    # A task a listener wakes (as the PRMS stream wakes the force reader) runs at the very
    # next stepped receive, before it hands out the next frame: the yields skipped when the
    # loop has nothing ready must not delay it.
    bus = SteppedFakeBus()
    link = CanLink(bus, own_bus=True)
    loop = asyncio.get_running_loop()
    seen: list[str] = []
    woken: list[asyncio.Future[None]] = []

    def on_frame(f: can.Message) -> None:
        if woken and not woken[-1].done():
            woken[-1].set_result(None)

    async def waiter() -> None:
        for _ in range(3):
            woken.append(loop.create_future())
            await woken[-1]
            seen.append("woken")

    link.add_listener(on_frame)
    task = asyncio.create_task(waiter())
    await asyncio.sleep(0)  # the waiter is waiting on its first future
    for k in range(3):
        bus.at(0.001 * (k + 1), sync(k))
    for k in range(3):
        frame = await link.recv(0.010)
        assert frame is not None
        seen.append(f"frame {k}")
    await link.recv(0.0)  # one more receive: the third wake-up runs inside it
    assert seen == ["frame 0", "woken", "frame 1", "woken", "frame 2", "woken"]
    await task
    link.close()


async def test_stepped_recv_with_nothing_ready_still_yields_now_and_then() -> None:
    # A wall-clock timer is not in the loop's ready queue until the loop runs a pass:
    # stepped receives that skip their yield must not starve it, nor a cancellation.
    bus = SteppedFakeBus()
    link = CanLink(bus, own_bus=True)
    fired: list[int] = []
    receives = 0
    asyncio.get_running_loop().call_later(0.0, lambda: fired.append(receives))
    while not fired:
        await link.recv(0.001)
        receives += 1
        assert receives <= 64, "a due timer never ran across stepped receives"

    async def reader() -> None:
        while True:
            await link.recv(0.001)

    task = asyncio.create_task(reader())
    await asyncio.sleep(0)
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await asyncio.wait_for(task, 1.0)
    link.close()


async def test_bus_load_counts_stuffed_bits_over_a_window() -> None:
    bus = SteppedFakeBus()
    link = CanLink(bus, bitrate_bit_s=1_000_000, own_bus=True)
    frames = [
        protocol.encode(protocol.Feedback(1, c, 0.5 * c, 10.0, 1.0, protocol.FeedbackStatus.ENABLED)) for c in range(10)
    ]
    for i, f in enumerate(frames):
        bus.at(0.001 * (i + 1), f)
    for _ in frames:
        assert await link.recv(1.0) is not None
    bits = [protocol.frame_bits(f) for f in frames]
    # the last 5 ms: frames at 6..10 ms
    assert link.stats.bus_load(0.005) == pytest.approx(sum(bits[5:]) / (1e6 * 0.005))
    assert link.stats.bus_load() == pytest.approx(sum(bits) / (1e6 * 0.010))
    with pytest.raises(ValueError, match="window_s"):
        link.stats.bus_load(10.0)
    link.close()


def test_bus_load_figures_do_not_depend_on_when_the_frames_are_sized() -> None:
    # A stepped link sizes its frames only when asked (every 16384 at the latest); every
    # figure read must be the one a link sizing each frame at once reports, the 2 s history
    # window included.
    import random

    from dmadrive.canbus import STEPPED_SETTLE_EVERY, LinkStats
    from dmadrive.clock import FunctionClock

    rng = random.Random(7)
    now = [0.0]
    clock = FunctionClock(lambda: now[0])
    eager = LinkStats(1_000_000, clock, settle_every=1)
    lazy = LinkStats(1_000_000, clock, settle_every=STEPPED_SETTLE_EVERY)
    batched = LinkStats(1_000_000, clock, settle_every=7)
    for i in range(6000):
        now[0] += rng.choice((0.0, 1e-4, 1e-3, 0.3))
        frame = protocol.encode(
            protocol.Feedback(1, i % 256, rng.uniform(-3, 3), rng.uniform(-50, 50), rng.uniform(-5, 5), 0)
        )
        outgoing = rng.random() < 0.3
        for stats in (eager, lazy, batched):
            stats._note(now[0], frame, outgoing)
        if rng.random() < 0.01:
            window = rng.choice((None, 0.001, 0.5, 2.0))
            figures = {(s.bits_in, s.bits_out, s.bus_load(window)) for s in (lazy, batched, eager)}
            assert len(figures) == 1, figures
    assert lazy.bits_in + lazy.bits_out == eager.bits_in + eager.bits_out > 0
    with pytest.raises(ValueError, match="settle_every"):
        LinkStats(1_000_000, clock, settle_every=0)


def test_released_frames_give_the_same_figures_and_are_no_longer_held() -> None:
    # A closing link lets go of the frames it has not sized (release_frames packs what sizing
    # needs): every figure read afterwards is the one of a link that kept them, for every kind
    # of frame (standard, extended, remote, short data, data past the dlc, error, CAN FD,
    # a dlc CAN cannot have), and the frames themselves are free.
    import copy
    import gc
    import random
    import weakref

    from dmadrive.canbus import STEPPED_SETTLE_EVERY, LinkStats
    from dmadrive.clock import FunctionClock

    rng = random.Random(11)
    now = [0.0]
    clock = FunctionClock(lambda: now[0])
    kept = LinkStats(500_000, clock, settle_every=STEPPED_SETTLE_EVERY)
    released = LinkStats(500_000, clock, settle_every=STEPPED_SETTLE_EVERY)

    def a_frame() -> can.Message:
        kind = rng.randrange(9)
        if kind == 7:  # ids python-can accepts unchecked and CAN has not: sized as a kept frame is
            return can.Message(arbitration_id=-rng.randrange(1, 5), data=b"\x01")
        if kind == 8:
            return can.Message(arbitration_id=(1 << 32) + rng.randrange(9), data=b"\x02", is_extended_id=False)
        data = bytes(rng.randrange(256) for _ in range(rng.randrange(9)))
        if kind == 0:
            return can.Message(arbitration_id=rng.randrange(0x800), data=data, is_extended_id=False)
        if kind == 1:
            return can.Message(arbitration_id=rng.randrange(1 << 29), data=data, is_extended_id=True)
        if kind == 2:
            return can.Message(arbitration_id=0x123, is_remote_frame=True, dlc=rng.randrange(9), is_extended_id=False)
        if kind == 3:
            return can.Message(arbitration_id=0x55, data=data[:2], dlc=8, is_extended_id=False)  # dlc past the data
        if kind == 4:
            return can.Message(is_error_frame=True, arbitration_id=0x20000004, data=bytes(8))
        if kind == 5:
            return can.Message(arbitration_id=0x66, data=bytes(12), is_fd=True, is_extended_id=False)
        frame = can.Message(arbitration_id=0x77, data=data, is_extended_id=False)
        frame.dlc = rng.choice((9, 20))  # an FD length on a classical frame, and a dlc no frame can have
        return frame

    frames = []

    def note(n: int) -> None:
        for _ in range(n):
            now[0] += rng.choice((1e-4, 1e-3, 0.01))
            frame, outgoing = a_frame(), rng.random() < 0.4
            twin = copy.copy(frame)
            frames.append(weakref.ref(twin))
            kept._note(now[0], frame, outgoing)
            released._note(now[0], twin, outgoing)

    note(1000)
    assert kept.bits_in == released.bits_in  # some sized before, the rest released
    note(1500)
    released.release_frames()
    note(400)
    released.release_frames()  # a second release (the actuator's, then the link's close)

    def same_figures() -> None:
        for window in (None, 0.001, 0.5, 2.0):
            assert (released.bits_in, released.bits_out, released.bus_load(window)) == (
                kept.bits_in,
                kept.bits_out,
                kept.bus_load(window),
            )

    note(100)  # and some noted after it, still unsized: read now, sized after the released ones
    assert len(released._unsized) == 100
    same_figures()
    note(50)
    released.release_frames()
    assert not released._unsized
    gc.collect()
    assert all(ref() is None for ref in frames)  # the released stats hold none of them
    same_figures()


async def test_a_stepped_link_sizes_its_frames_only_when_asked() -> None:
    bus = SteppedFakeBus()
    link = CanLink(bus, own_bus=True)
    frames = [protocol.encode(protocol.Sync(c % 256)) for c in range(300)]  # more than a real-time link's 256
    for i, f in enumerate(frames):
        bus.at(0.001 * (i + 1), f)
    for _ in frames:
        assert await link.recv(1.0) is not None
    assert len(link.stats._unsized) == 300  # nothing sized yet: nobody asked
    assert link.stats.bits_in == sum(protocol.frame_bits(f) for f in frames)
    assert not link.stats._unsized
    link.close()


async def test_call_soon_runs_where_the_loop_would_and_spares_a_pass_only_when_alone() -> None:
    # A stepped link runs its own call_soon callback at the next receive when the loop's next
    # pass would run nothing else; with another callback ready, the loop runs both, in order.
    bus = SteppedFakeBus()
    link = CanLink(bus, own_bus=True)
    order: list[str] = []
    for i in range(4):
        bus.at(0.001 * (i + 1), protocol.encode(protocol.Sync(i)))
    link.start()
    link.call_soon(order.append, "alone")
    passes = [0]
    loop = asyncio.get_running_loop()
    select = loop._selector.select  # type: ignore[attr-defined]

    def counted(timeout: float | None = None) -> object:
        passes[0] += 1
        return select(timeout)

    loop._selector.select = counted  # type: ignore[attr-defined]
    try:
        frame = await link.recv(1.0)
        assert frame is not None and order == ["alone"] and passes[0] == 0  # run inline, no pass
        link.call_soon(order.append, "mine")
        loop.call_soon(order.append, "other")
        assert await link.recv(1.0) is not None
        assert order == ["alone", "mine", "other"] and passes[0] == 1  # the loop ran both, in order
        link.call_soon(order.append, "cancelled").cancel()
        assert await link.recv(1.0) is not None and order == ["alone", "mine", "other"]
    finally:
        loop._selector.select = select  # type: ignore[attr-defined]
    link.close()
    assert passes[0] == 1


async def test_call_soon_on_a_notifier_link_is_the_loops() -> None:
    bus = FakeBus()
    async with CanLink(bus, own_bus=True) as link:
        got: list[int] = []
        link.call_soon(got.append, 1)
        assert got == []
        await asyncio.sleep(0)
        assert got == [1]
