"""An asyncio link over any python-can ``Bus``: the frame stream, send, bus events, counters.

:class:`CanLink` knows CAN, not our protocol: it moves frames, timestamps them on its
:class:`~dmadrive.clock.Clock`, turns error frames and bus-state changes into typed
events, counts what passes and measures the bus load. Decoding is the business of
whoever reads the frames (``motor.py``, ``actuator.py``); they report what did not decode
into ``link.stats.decode_errors`` so that every counter of the wire lives in one place.

Two kinds of bus:

* a normal python-can bus (socketcan, pcan, kvaser, slcan, socketcand, virtual, ...):
  frames arrive through a :class:`can.Notifier` bound to the running loop, which watches
  the bus's file descriptor with ``loop.add_reader`` where the bus has one (socketcan) and
  otherwise runs python-can's single reader thread. No other thread, no polling loop.
  A bus that says ``drains_on_readable`` (python-can's socketcand client as
  :mod:`dmadrive.socketcand_bus` opens it, which buffers every frame of one TCP read) is
  watched by the link itself and read until empty on each readiness.
* a *stepped* bus (``bus.stepped is True``, e.g. the simulated bench's lock-step bus): no
  Notifier and no thread. ``recv`` calls ``bus.recv(timeout)`` directly; the bus advances
  its virtual time by at most ``timeout`` while it has nothing to deliver, and the link's
  clock is ``bus.clock``. Everything is deterministic and runs faster than real time.

Every received data frame goes, in order, through (1) the link's clock: its ``timestamp``
is overwritten with the link-clock time of arrival, so all timing in the driver is on one
clock; (2) the counters; (3) the *listeners* (:meth:`CanLink.add_listener`), called
synchronously on arrival, which is where controller proxies pick up heartbeats and
parameter replies without anybody consuming the stream; (4) the receive queue read by
:meth:`CanLink.recv` / ``async for``. Error frames do not enter the queue: they become
:class:`ErrorFrameEvent` in :meth:`CanLink.take_events`.

One consumer reads the queue at a time (the actuator's cycle, or a scan). The queue is
bounded; when nobody reads, the oldest frames are dropped and counted.
"""

from __future__ import annotations

import asyncio
import errno
import logging
import math
import operator
import select
import struct
import sys
import types
from collections import deque
from collections.abc import Callable, Generator, Iterable
from dataclasses import dataclass
from typing import Any

import can

from .clock import Clock, FunctionClock, MonotonicClock
from .errors import DmadriveError
from .protocol import data_frame_bits, frame_bits

log = logging.getLogger(__name__)

DEFAULT_BITRATE_BIT_S = 1_000_000

FrameListener = Callable[[can.Message], None]
#: ``tap(frame, outgoing)``: every frame on the wire, sent ones and error frames included
FrameTap = Callable[[can.Message, bool], None]

#: a stepped receive with no other callback ready yields to the loop at least this often
_YIELD_IDLE_EVERY = 16

#: LinkStats sizes its noted frames at the latest after this many (see LinkStats)
SETTLE_EVERY = 256
#: the same on a stepped link: 16384 frames (~3.7 s of a 1 ms cycle, about 5 MB of frames
#: held) bound the memory; a lockstep trial (~4 700 frames) then sizes none unless asked
STEPPED_SETTLE_EVERY = 16384

#: one frame noted but not yet sized, as LinkStats.release_frames packs it: time, outgoing,
#: bits if already known (-1: to size), id, extended, remote, dlc, data length, data
_RELEASED = struct.Struct("<d?iI??BB8s")
#: what release_frames reads of each frame, in one call
_SIZING_FIELDS = operator.attrgetter(
    "is_error_frame", "is_fd", "arbitration_id", "is_extended_id", "is_remote_frame", "dlc", "data"
)


class LinkError(DmadriveError):
    """The link cannot deliver what was asked (closed, or its receiver failed)."""


class LinkClosed(LinkError):
    """The link was closed; no more frames will arrive."""


# --------------------------------------------------------------------------- events


@dataclass(frozen=True, slots=True)
class ErrorFrameEvent:
    """A CAN error frame reported by the interface.

    ``bus_off`` / ``error_passive`` are decoded from the SocketCAN error-frame layout
    (``linux/can/error.h``: class bits in the arbitration id, controller state in
    ``data[1]``); interfaces with another layout report ``False`` for both and the raw
    frame is kept for whoever knows better.
    """

    timestamp_s: float
    frame: can.Message
    bus_off: bool
    error_passive: bool
    description: str


@dataclass(frozen=True, slots=True)
class BusStateEvent:
    """The interface's bus state changed (polled from ``bus.state``).

    python-can has three states: ACTIVE, PASSIVE (error passive; some interfaces also use
    it for listen-only mode) and ERROR (bus-off or a comparable controller error).
    """

    timestamp_s: float
    previous: can.BusState | None
    state: can.BusState

    @property
    def bus_off(self) -> bool:
        return self.state is can.BusState.ERROR

    @property
    def error_passive(self) -> bool:
        return self.state is can.BusState.PASSIVE


@dataclass(frozen=True, slots=True)
class SendFailed:
    """python-can refused a frame (transmit buffer full, interface down, link closed)."""

    timestamp_s: float
    arbitration_id: int
    error: str


@dataclass(frozen=True, slots=True)
class TxOverflow:
    """The interface's transmit queue was full: the frame was dropped, not waited for.

    A send never blocks the cycle (a blocking send inside the event loop, while the far
    side is itself blocked sending to us, is a deadlock); the frame is lost and counted in
    ``stats.tx_overflows``, and the cycle goes on to its deadline."""

    timestamp_s: float
    arbitration_id: int


@dataclass(frozen=True, slots=True)
class ReceiveFailed:
    """The receive side stopped with an exception; no more frames will arrive."""

    timestamp_s: float
    error: str


LinkEvent = ErrorFrameEvent | BusStateEvent | SendFailed | TxOverflow | ReceiveFailed

# errno values with which interfaces report a full transmit queue (SocketCAN: ENOBUFS)
_TX_FULL_ERRNOS = frozenset({errno.ENOBUFS, errno.EAGAIN, errno.EWOULDBLOCK})

# SocketCAN error classes (linux/can/error.h), the layout python-can passes through.
_CAN_ERR_TX_TIMEOUT = 0x001
_CAN_ERR_LOSTARB = 0x002
_CAN_ERR_CRTL = 0x004
_CAN_ERR_PROT = 0x008
_CAN_ERR_TRX = 0x010
_CAN_ERR_ACK = 0x020
_CAN_ERR_BUSOFF = 0x040
_CAN_ERR_BUSERROR = 0x080
_CAN_ERR_RESTARTED = 0x100
_CAN_ERR_CRTL_PASSIVE = 0x10 | 0x20  # RX_PASSIVE | TX_PASSIVE in data[1]
_ERROR_CLASS_NAMES = (
    (_CAN_ERR_TX_TIMEOUT, "tx timeout"),
    (_CAN_ERR_LOSTARB, "lost arbitration"),
    (_CAN_ERR_CRTL, "controller problem"),
    (_CAN_ERR_PROT, "protocol violation"),
    (_CAN_ERR_TRX, "transceiver status"),
    (_CAN_ERR_ACK, "no ack"),
    (_CAN_ERR_BUSOFF, "bus-off"),
    (_CAN_ERR_BUSERROR, "bus error"),
    (_CAN_ERR_RESTARTED, "controller restarted"),
)


def classify_error_frame(frame: can.Message, timestamp_s: float) -> ErrorFrameEvent:
    """Turn a python-can error frame into an :class:`ErrorFrameEvent`."""
    cls = frame.arbitration_id
    data = frame.data or b""
    bus_off = bool(cls & _CAN_ERR_BUSOFF)
    passive = bool(cls & _CAN_ERR_CRTL) and len(data) > 1 and bool(data[1] & _CAN_ERR_CRTL_PASSIVE)
    names = [name for bit, name in _ERROR_CLASS_NAMES if cls & bit]
    if passive:
        names.append("error passive")
    description = ", ".join(names) if names else f"error frame 0x{cls:X}"
    return ErrorFrameEvent(timestamp_s, frame, bus_off, passive, description)


# --------------------------------------------------------------------------- stats


def _frame_bits_or_0(frame: can.Message) -> int:
    try:
        return frame_bits(frame)
    except ValueError:  # a frame python-can accepted but CAN cannot size (CAN FD)
        return 0


class LinkStats:
    """Counters of one link, and the bus load measured from the frames it saw.

    Bits are counted with :func:`dmadrive.protocol.frame_bits` (stuff bits included, so
    a frame costs what it costs on the wire). The link sees the frames it receives and the
    ones it sends; on a bus shared only with our controllers that is all the traffic.

    Sizing a frame costs 1-3 µs, too much to spend between the last FEEDBACK's
    arrival and the COMMAND it triggers, so frames are sized lazily: on
    :meth:`settle` (the actuator calls it while it waits for the next SYNC), on any
    read of the bit counters or the bus load, and every ``settle_every`` frames at the
    latest (default 256). Every figure is the same whenever it is read: only when the
    sizing work is done moves. A stepped link (:class:`CanLink`) passes
    :data:`STEPPED_SETTLE_EVERY`: nothing waits on it, and a lockstep trial never reads
    its bus load, so its frames are sized only if somebody asks.
    """

    __slots__ = (
        "_bits_in",
        "_bits_out",
        "_clock",
        "_history",
        "_history_s",
        "_released",
        "_settle_every",
        "_t_start",
        "_unsized",
        "bitrate_bit_s",
        "decode_errors",
        "dropped_frames",
        "error_frames",
        "frames_in",
        "frames_out",
        "listener_errors",
        "send_errors",
        "tx_overflows",
    )

    def __init__(
        self, bitrate_bit_s: int, clock: Clock, history_s: float = 2.0, *, settle_every: int = SETTLE_EVERY
    ) -> None:
        if bitrate_bit_s <= 0:
            raise ValueError(f"bitrate_bit_s must be > 0, got {bitrate_bit_s}")
        if settle_every < 1:
            raise ValueError(f"settle_every must be >= 1, got {settle_every}")
        self._settle_every = settle_every
        self.bitrate_bit_s = bitrate_bit_s
        self.frames_in = 0
        self.frames_out = 0
        self.error_frames = 0
        self.decode_errors = 0
        self.send_errors = 0
        self.tx_overflows = 0
        self.dropped_frames = 0
        self.listener_errors = 0
        self._bits_in = 0
        self._bits_out = 0
        self._clock = clock
        self._t_start = clock.now()
        self._unsized: list[tuple[float, can.Message, bool]] = []
        self._released = bytearray()  # frames noted before release_frames, packed (_RELEASED)
        # (time, bits) of recent frames, oldest first, at most history_s old
        self._history: deque[tuple[float, int]] = deque()
        self._history_s = history_s

    def _note(self, t: float, frame: can.Message, outgoing: bool) -> None:
        # CanLink._intake and send do this inline (once per frame); keep them in step.
        unsized = self._unsized
        unsized.append((t, frame, outgoing))
        if len(unsized) >= self._settle_every:
            self.settle()

    def settle(self) -> None:
        """Size the frames noted since the last call (see the class docstring)."""
        if self._released:
            released, self._released = self._released, bytearray()
            self._account(
                (t, bits if bits >= 0 else data_frame_bits(aid, ext, rtr, dlc, data[:n]), outgoing)
                for t, outgoing, bits, aid, ext, rtr, dlc, n, data in _RELEASED.iter_unpack(released)
            )
        unsized = self._unsized
        if not unsized:
            return
        self._account((t, _frame_bits_or_0(frame), outgoing) for t, frame, outgoing in unsized)
        unsized.clear()

    def _account(self, sized: Iterable[tuple[float, int, bool]]) -> None:
        h = self._history
        for t, bits, outgoing in sized:
            if outgoing:
                self._bits_out += bits
            else:
                self._bits_in += bits
            h.append((t, bits))
        if not h:
            return
        horizon = h[-1][0] - self._history_s
        while h and h[0][0] < horizon:
            h.popleft()

    def release_frames(self) -> None:
        """Let go of the frames noted and not yet sized, keeping what sizing them needs (packed
        in one buffer): the figures stay the same whenever they are read. For a closing link:
        a stepped one holds every frame of its run (nobody asked for its bus load), and as
        thousands of live objects in the trial's reference cycles they cost the garbage
        collector more than the trial's own work does."""
        unsized = self._unsized
        if not unsized:
            return
        pack, fields = _RELEASED.pack, _SIZING_FIELDS
        parts: list[bytes] = []  # joined once: cheaper than growing the buffer frame by frame
        add = parts.append
        for t, frame, outgoing in unsized:
            error, fd, aid, ext, rtr, dlc, data = fields(frame)
            if error or fd or not 0 <= dlc <= 15 or not 0 <= aid <= 0xFFFFFFFF:  # (sized now, as settle would)
                add(pack(t, outgoing, _frame_bits_or_0(frame), 0, False, False, 0, 0, b""))
            else:
                n = dlc if dlc < 8 else 8  # the bytes sent: min(dlc, 8, len(data))
                if len(data) < n:
                    n = len(data)
                add(pack(t, outgoing, -1, aid, ext, rtr, dlc, n, data))  # ("8s" takes the first 8)
        self._released += b"".join(parts)
        unsized.clear()

    @property
    def bits_in(self) -> int:
        """Wire bits of the received data frames (stuffing and intermission included)."""
        self.settle()
        return self._bits_in

    @property
    def bits_out(self) -> int:
        """Wire bits of the sent frames."""
        self.settle()
        return self._bits_out

    def bus_load(self, window_s: float | None = None) -> float:
        """Fraction of the bit rate used, 0..1 (can exceed 1 on a simulated bus).

        ``window_s=None``: since the link started. Otherwise over the last ``window_s``
        seconds (at most the 2 s of history kept), or since start if that is shorter.
        """
        self.settle()
        now = self._clock.now()
        if window_s is None:
            elapsed = now - self._t_start
            return (self._bits_in + self._bits_out) / (self.bitrate_bit_s * elapsed) if elapsed > 0 else 0.0
        if not window_s > 0:
            raise ValueError(f"window_s must be > 0, got {window_s}")
        if window_s > self._history_s:
            raise ValueError(f"window_s must be <= {self._history_s} s of kept history, got {window_s}")
        start = now - window_s
        bits = 0
        for t, b in reversed(self._history):
            if t <= start:  # the window is (now - window_s, now]
                break
            bits += b
        span = min(window_s, now - self._t_start)
        return bits / (self.bitrate_bit_s * span) if span > 0 else 0.0

    def as_dict(self) -> dict[str, float | int]:
        return {
            "frames_in": self.frames_in,
            "frames_out": self.frames_out,
            "bits_in": self.bits_in,
            "bits_out": self.bits_out,
            "error_frames": self.error_frames,
            "decode_errors": self.decode_errors,
            "send_errors": self.send_errors,
            "tx_overflows": self.tx_overflows,
            "dropped_frames": self.dropped_frames,
            "listener_errors": self.listener_errors,
            "bus_load": self.bus_load(),
        }


# --------------------------------------------------------------------------- link


class _Intake(can.Listener):
    """The Notifier's listener: hands frames and receiver failures to the link."""

    def __init__(self, link: CanLink) -> None:
        self._link = link

    def on_message_received(self, msg: can.Message) -> None:
        self._link._intake(msg)

    def on_error(self, exc: Exception) -> None:
        self._link._receiver_failed(exc)

    def stop(self) -> None:
        pass


class CanLink:
    """Async frame stream over one python-can bus. See the module docstring.

    :param bus: any python-can bus; a bus with ``stepped = True`` is driven directly.
        The link does not own it unless ``own_bus`` is set (then :meth:`close` shuts it
        down).
    :param clock: the clock for timestamps; default the host's monotonic clock, or
        ``bus.clock`` for a stepped bus (which brings its own time and refuses another).
    :param bitrate_bit_s: nominal bit rate for the bus-load figure (python-can buses do
        not report theirs).
    :param queue_size: receive queue bound; beyond it the oldest frame is dropped.
    :param state_poll_s: how often ``bus.state`` is read (on receive calls), s.
    """

    def __init__(
        self,
        bus: can.BusABC,
        *,
        clock: Clock | None = None,
        bitrate_bit_s: int = DEFAULT_BITRATE_BIT_S,
        queue_size: int = 4096,
        state_poll_s: float = 0.05,
        own_bus: bool = False,
        notifier_timeout_s: float = 0.05,
    ) -> None:
        self.bus = bus
        self.stepped: bool = bool(getattr(bus, "stepped", False))
        if self.stepped:
            if clock is not None:
                raise ValueError("a stepped bus brings its own clock (bus.clock); do not pass clock=")
            clock = FunctionClock(bus.clock)  # type: ignore[attr-defined]
        self.clock: Clock = clock if clock is not None else MonotonicClock()
        if queue_size < 1:
            raise ValueError(f"queue_size must be >= 1, got {queue_size}")
        self.stats = LinkStats(
            bitrate_bit_s, self.clock, settle_every=STEPPED_SETTLE_EVERY if self.stepped else SETTLE_EVERY
        )
        self._queue: deque[can.Message] = deque()
        self._queue_size = queue_size
        self._events: deque[LinkEvent] = deque(maxlen=1024)
        self._listeners: list[FrameListener] = []
        self._id_listeners: dict[int, list[FrameListener]] = {}  # arbitration id -> its listeners
        self._taps: list[FrameTap] = []
        self._waiter: asyncio.Future[None] | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._notifier: can.Notifier | None = None
        self._notifier_timeout_s = notifier_timeout_s
        self._own_bus = own_bus
        self._started = False
        self._closed = False
        self._failure: str | None = None
        self._state_poll_s = state_poll_s
        self._next_state_poll = -math.inf
        self._last_state: can.BusState | None = None
        self._state_readable = True
        self._stalls = 0
        self._receivers = 0  # tasks inside a stepped recv
        self._loop_ready: deque[Any] | None = None  # the loop's ready callbacks (see _recv_stepped)
        self._idle_receives = 0  # stepped receives since the last yield
        self._soon: asyncio.Handle | None = None  # the latest call_soon handle (see call_soon)
        self._reads_fd = False  # the Notifier watches the bus's file descriptor from the loop
        self._ready_poll: Any = None  # select.poll on that descriptor, where the OS has it
        self._reader_fd: int | None = None  # watched by the loop itself (drains_on_readable)

    # ---------------------------------------------------------------- lifecycle

    def start(self) -> None:
        """Start receiving. Needs a running event loop; :meth:`recv` calls it if needed."""
        if self._started:
            return
        if self._closed:
            raise LinkClosed("the link is closed")
        self._loop = asyncio.get_running_loop()
        # CPython's asyncio keeps its ready callbacks in BaseEventLoop._ready (a deque); a
        # stepped receive reads it to skip yields that would resume only itself.
        ready = getattr(self._loop, "_ready", None)
        self._loop_ready = ready if isinstance(ready, deque) else None
        if not self.stepped:
            try:
                fd = self.bus.fileno()
            except (NotImplementedError, OSError, ValueError):
                fd = -1
            if fd >= 0 and getattr(self.bus, "drains_on_readable", False):
                # A bus that buffers what one read brought (python-can's socketcand client,
                # through dmadrive.socketcand_bus): the loop reads it until empty on each
                # readiness, in this thread; no reader thread, no hand-over per frame.
                self._loop.add_reader(fd, self._read_until_empty)
                self._reader_fd = fd
            else:
                self._notifier = can.Notifier(
                    self.bus, [_Intake(self)], timeout=self._notifier_timeout_s, loop=self._loop
                )
            # Otherwise python-can's rule (Notifier.add_bus): a bus with a file descriptor is
            # read by loop.add_reader, in this thread, one frame per readiness callback.
            self._reads_fd = fd >= 0
            if self._reads_fd and hasattr(select, "poll"):
                # One poll(0) per cycle says "nothing waiting" for ~1 µs, where a bus.recv(0)
                # costs python-can's whole receive path (~15 µs measured per cycle).
                self._ready_poll = select.poll()
                self._ready_poll.register(fd, select.POLLIN)
        self._started = True

    def close(self) -> None:
        """Stop receiving (and shut the bus down if the link owns it). Idempotent.

        A pending :meth:`recv` wakes and raises :class:`LinkClosed`.
        """
        if self._closed:
            return
        self._closed = True
        if self._notifier is not None:
            self._notifier.stop(timeout=self._notifier_timeout_s + 1.0)
            self._notifier = None
        self._stop_reading()
        self._wake()
        try:
            self.stats.release_frames()
        finally:
            if self._own_bus:
                self.bus.shutdown()

    @property
    def closed(self) -> bool:
        return self._closed

    async def __aenter__(self) -> CanLink:
        self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        kind = "stepped" if self.stepped else "notifier"
        return f"CanLink({self.bus.channel_info!r}, {kind}, closed={self._closed})"

    # ---------------------------------------------------------------- receive side

    def add_listener(self, listener: FrameListener, ids: Iterable[int] | None = None) -> Callable[[], None]:
        """Call ``listener(frame)`` for every received data frame, on arrival; with ``ids``,
        only for the frames with one of these arbitration ids.

        Listeners run in the event loop's thread (or inside ``recv`` on a stepped bus)
        before the frame is queued, those for every frame first, then those for its id,
        each group in the order added. They must be cheap and must not block; an exception
        is logged and counted in ``stats.listener_errors``, never propagated. Returns a
        function that removes the listener.

        ``ids`` is for the controller proxies, each of which wants three ids of the bus's
        traffic: the link looks their frames up once instead of calling every proxy for
        every SYNC and FEEDBACK.
        """
        if ids is None:
            lists = [self._listeners]
        else:
            lists = [self._id_listeners.setdefault(i, []) for i in dict.fromkeys(ids)]
        for group in lists:
            group.append(listener)

        def remove() -> None:
            for group in lists:
                if listener in group:
                    group.remove(listener)

        return remove

    def add_tap(self, tap: FrameTap) -> Callable[[], None]:
        """Call ``tap(frame, outgoing)`` for every frame this link sees: each received
        frame (error frames too) on arrival, and each frame python-can accepted for sending
        (``outgoing=True``), with its link-clock timestamp. For recorders (a candump log
        holds both directions); same rules as :meth:`add_listener`. Returns a remover.
        """
        self._taps.append(tap)

        def remove() -> None:
            if tap in self._taps:
                self._taps.remove(tap)

        return remove

    def _tap_failed(self, tap: FrameTap) -> None:
        self.stats.listener_errors += 1
        log.exception("CAN frame tap %r failed", tap)

    def _intake(self, frame: can.Message) -> None:
        # Called once per received frame: on the loop by the Notifier, or by the stepped
        # receive path. Keep it short; it runs for every frame on the bus.
        if self._closed:
            return
        t = self.clock.now()
        frame.timestamp = t
        stats = self.stats
        # The taps' loop inline here and in send (every frame on the wire passes one of them).
        for tap in self._taps:
            try:
                tap(frame, False)
            except Exception:
                self._tap_failed(tap)
        if frame.is_error_frame:
            stats.error_frames += 1
            self._events.append(classify_error_frame(frame, t))
            return
        stats.frames_in += 1
        # LinkStats._note, inline (as in send)
        unsized = stats._unsized
        unsized.append((t, frame, False))
        if len(unsized) >= stats._settle_every:
            stats.settle()
        for listener in self._listeners:
            try:
                listener(frame)
            except Exception:
                self._listener_failed(listener)
        if self._id_listeners:
            for listener in self._id_listeners.get(frame.arbitration_id, ()):
                try:
                    listener(frame)
                except Exception:
                    self._listener_failed(listener)
        queue = self._queue
        if len(queue) >= self._queue_size:
            queue.popleft()
            stats.dropped_frames += 1
        queue.append(frame)
        if self._waiter is not None:
            self._wake()

    def _listener_failed(self, listener: FrameListener) -> None:
        self.stats.listener_errors += 1
        log.exception("CAN frame listener %r failed", listener)

    def _wake(self) -> None:
        w = self._waiter
        if w is not None and not w.done():
            w.set_result(None)

    def _receiver_failed(self, exc: BaseException) -> None:
        self._failure = f"{type(exc).__name__}: {exc}"
        self._events.append(ReceiveFailed(self.clock.now(), self._failure))
        log.error("CAN receive stopped: %s", self._failure)
        self._wake()

    async def recv(self, timeout_s: float | None = None) -> can.Message | None:
        """The next received data frame, or ``None`` after ``timeout_s`` (link-clock s).

        ``timeout_s=None`` waits indefinitely, and raises :class:`LinkError` if the
        receiver has failed (nothing can arrive). Raises :class:`LinkClosed` once the
        link is closed and the queue is empty. ``timeout_s=0`` never waits.
        """
        queue = self._queue
        # _poll_state's test inline: this runs for every frame the cycle reads
        now_s = self.clock.now() if self._state_readable else None
        poll = now_s is not None and now_s >= self._next_state_poll
        if queue:
            if poll:
                self._poll_state()
            return queue.popleft()
        if not self._started:
            self.start()
        if self._closed:
            raise LinkClosed("the link is closed")
        if poll:
            self._poll_state()
        if self.stepped:
            # The stepped receive, inline (a coroutine of its own was one more level for
            # every await of the cycle to pass through). Its one await: a cancellation
            # point, and a chance for the other tasks (parameter waits, consumers of
            # subscribers) to run. While a receiver is here, it alone drives the bus
            # (see `wait`).
            #
            # A yield with nothing else ready is a whole event-loop pass (selector poll, timer
            # heap, the coroutine chain unwound and resumed) that only resumes this task, and
            # it came on every receive (7.4 per cycle). So yield when the loop has a callback
            # ready (a task woken by a frame, the PRMS stream, a cancellation, a signal's
            # wake-up), or when this task has a cancellation pending (a task that cancels
            # itself, or a signal handler that cancels it while it runs, puts nothing in the
            # ready queue: the CancelledError comes at its next yield, which must stay this
            # receive). Then the other tasks run at exactly the receive where they ran before,
            # in the same order, and the run is the same frame for frame. Every
            # _YIELD_IDLE_EVERY receives it yields anyway, so that a due wall-clock timer or
            # I/O callback (which `_ready` does not show) is not starved. A loop without
            # `_ready` (not CPython's asyncio) yields every time, as before.
            ready = self._loop_ready
            soon = self._soon
            # asyncio.current_task(loop).cancelling(), read once (it decides both branches)
            task = _running_task(self._loop)
            cancelling = task is not None and task.cancelling() > 0
            if not cancelling and soon is not None and ready is not None and len(ready) == 1 and ready[0] is soon:
                # The loop's next pass would run just this callback (see call_soon): run
                # it here, as the pass would, and go on as after the pass.
                self._soon = None
                ready.popleft()
                if not soon.cancelled():
                    soon._run()
                self._idle_receives = 0
            elif cancelling or ready is None or ready or self._idle_receives >= _YIELD_IDLE_EVERY:
                self._idle_receives = 0
                self._receivers += 1
                try:
                    await _yield_now()
                finally:
                    self._receivers -= 1
            else:
                # No yield, nothing run: the clock is where it was read above (a stepped
                # bus's time moves only inside bus.recv), so the receive reuses the reading.
                self._idle_receives += 1
                return self._recv_stepped(timeout_s, now_s)
            return self._recv_stepped(timeout_s)
        if timeout_s is None:
            if self._failure is not None:
                raise LinkError(f"CAN receive failed: {self._failure}")
        elif timeout_s <= 0:
            return None
        loop = self._loop
        assert loop is not None
        fut: asyncio.Future[None] = loop.create_future()
        self._waiter = fut
        timer = loop.call_later(timeout_s, _resolve, fut) if timeout_s is not None else None
        try:
            await fut
        finally:
            self._waiter = None
            if timer is not None:
                timer.cancel()
        if queue:
            return queue.popleft()
        if self._closed:
            raise LinkClosed("the link is closed")
        return None

    def _recv_stepped(self, timeout_s: float | None, now_s: float | None = None) -> can.Message | None:
        """Stepped bus, after recv's yield: the next frame, pulling from the bus (which
        advances virtual time) until one is queued or ``timeout_s`` has passed. ``now_s``:
        the clock's reading, if the caller has one since the bus last moved.

        What `_pull` does, in the loop: the clock is read once per step and reused, since
        it moves only inside ``bus.recv`` (each figure is the one a fresh read gives)."""
        queue = self._queue
        if queue:
            return queue.popleft()
        if self._closed:
            raise LinkClosed("the link is closed")
        now = self.clock.now
        bus_recv = self.bus.recv
        t = now() if now_s is None else now_s
        # ``x if x > 0.0 else 0.0`` is ``max(0.0, x)`` without the call (twice per frame):
        # the same float for every x, NaN and -0.0 included (both give 0.0).
        deadline = None if timeout_s is None else t + (timeout_s if timeout_s > 0.0 else 0.0)
        while True:
            if deadline is None:
                remaining = None
            else:
                left = deadline - t
                remaining = left if left > 0.0 else 0.0
            frame = bus_recv(remaining)
            if frame is not None:
                self._stalls = 0
                self._intake(frame)
                if queue:
                    return queue.popleft()
                t = now()
            else:
                before, t = t, now()
                if remaining != 0.0 and t == before:
                    # A stepped bus must advance its time when it has nothing to deliver;
                    # otherwise every waiter here would spin forever. (A few stalls are
                    # float rounding on a tiny remaining timeout.)
                    self._stall()
            if remaining is not None and (remaining == 0.0 or t >= deadline):  # type: ignore[operator]
                return None

    def _pull(self, timeout_s: float | None) -> None:
        """Stepped bus: take one frame from the bus (advancing virtual time) into intake."""
        before = self.clock.now()
        frame = self.bus.recv(timeout_s)
        if frame is not None:
            self._stalls = 0
            self._intake(frame)
        elif timeout_s != 0.0 and self.clock.now() == before:
            # A stepped bus must advance its time when it has nothing to deliver;
            # otherwise every waiter here would spin forever. (A few stalls are float
            # rounding on a tiny remaining timeout.)
            self._stall()

    def _stall(self) -> None:
        self._stalls += 1
        if self._stalls > 1000:
            raise LinkError(f"{self.bus.channel_info}: stepped bus returns nothing without advancing time")

    async def wait(self, fut: asyncio.Future[Any], timeout_s: float) -> bool:
        """Wait until ``fut`` is done or ``timeout_s`` passes on the link clock.

        Frames keep flowing meanwhile: on a normal bus they arrive by themselves (and
        listeners resolve what they resolve); on a stepped bus this call drives the bus,
        putting the frames into the queue for the stream's consumer. Returns whether
        ``fut`` is done; never cancels it.
        """
        if fut.done():
            return True
        if not self._started:
            self.start()
        if not self.stepped:
            done, _ = await asyncio.wait([fut], timeout=timeout_s)
            return bool(done)
        # A stepped bus has no time of its own: whoever waits moves it. If the stream's
        # consumer is inside `recv`, it moves it (one frame per turn, so it sends its
        # COMMAND before the next SYNC); this waiter only yields to it. Otherwise (nobody
        # reads the stream now) this waiter pulls frames into the queue itself.
        now = self.clock.now
        deadline = now() + timeout_s
        while not fut.done():
            await asyncio.sleep(0)
            if fut.done():
                break
            remaining = deadline - now()
            if remaining <= 0 or self._closed:
                return False
            if not self._receivers:
                self._pull(remaining)
        return True

    def unread(self, frame: can.Message) -> None:
        """Put ``frame`` back at the head of the queue: the next :meth:`recv` returns it.

        For the cycle, which stops at a frame of a newer cycle than the one it finishes
        (the frame was counted and recorded on arrival; it is not again)."""
        self._queue.appendleft(frame)

    def call_soon(self, callback: Callable[..., object], *args: Any) -> asyncio.Handle:
        """``loop.call_soon(callback, *args)``: run it at the event loop's next pass, where a
        task woken now would run, among the other callbacks in the order they came.

        On a stepped link, when that pass would run this callback and nothing else, the
        next stepped receive runs it itself (before it pulls anything, as the pass would
        have) instead of yielding to the loop for it: the same moment and order, without the
        pass. For work the bench hands to the host from inside a receive, once a cycle (the
        PRMS samples: :meth:`dmadrive.backend.Backend.push_force`)."""
        loop = self._loop if self._loop is not None else asyncio.get_running_loop()
        handle = loop.call_soon(callback, *args)
        if self.stepped:
            self._soon = handle
        return handle

    def take_ready(self, limit: int = 4096) -> int:
        """Move the frames the interface holds right now into the queue; returns how many.

        A Notifier reading a file descriptor takes one frame per event-loop turn, so after
        a pause a backlog sits in the interface while the queue looks empty; the cycle
        calls this before deciding it has the newest cycle. Only for such buses (on the
        loop's thread, where the Notifier reads them too); 0 for a stepped bus or a
        reader-thread bus, whose frames reach the queue by themselves."""
        if not self._reads_fd or self._closed:
            return 0
        poller = self._ready_poll
        if poller is not None and not poller.poll(0):
            return 0
        return self._drain(limit)

    def _drain(self, limit: int) -> int:
        bus = self.bus
        n = 0
        while n < limit:
            try:
                frame = bus.recv(0)
            except can.CanError as exc:
                self._receiver_failed(exc)
                self._stop_reading()
                break
            if frame is None:
                break
            self._intake(frame)
            n += 1
        return n

    def _read_until_empty(self) -> None:
        """The loop's readiness callback for a ``drains_on_readable`` bus."""
        if self._closed:
            return
        if self._drain(4096) == 0 and getattr(self.bus, "peer_closed", lambda: False)():
            # Readable with nothing to parse: a partial message, or the far end closed.
            # At end of file the socket stays readable and the loop would spin on it.
            self._receiver_failed(LinkError(f"{self.bus.channel_info}: the far end closed the connection"))
            self._stop_reading()

    def _stop_reading(self) -> None:
        fd, self._reader_fd = self._reader_fd, None
        if fd is not None and self._loop is not None and not self._loop.is_closed():
            self._loop.remove_reader(fd)

    def flush(self) -> int:
        """Drop every queued frame (stale ones before a fresh start); returns how many."""
        n = len(self._queue)
        self._queue.clear()
        return n

    @property
    def pending(self) -> int:
        """Frames queued for :meth:`recv`."""
        return len(self._queue)

    def __aiter__(self) -> CanLink:
        return self

    async def __anext__(self) -> can.Message:
        try:
            frame = await self.recv(None)
        except LinkClosed:
            raise StopAsyncIteration from None
        assert frame is not None
        return frame

    # ---------------------------------------------------------------- send side

    def send(self, frame: can.Message) -> bool:
        """Send one frame now; synchronous, so it works from a ``finally`` during
        cancellation. Returns ``False`` (and records a :class:`SendFailed` event, counted
        in ``stats.send_errors``) instead of raising if python-can refuses it; a full
        transmit queue is a :class:`TxOverflow` (``stats.tx_overflows``) instead. It never
        waits for room: ``bus.send`` is called with python-can's default timeout, which the
        project's own buses (bench pipe, lockstep, sim-serve bridge) treat as "do not
        block", and SocketCAN as "poll once".
        ``frame.timestamp`` is set to the link-clock time of sending.
        """
        t = self.clock.now()
        frame.timestamp = t
        if self._closed and self._own_bus:
            return self._send_failed(t, frame, "link closed")
        try:
            self.bus.send(frame)
        except (can.CanError, OSError, ValueError) as exc:
            if _tx_queue_full(exc):
                self.stats.tx_overflows += 1
                self._events.append(TxOverflow(t, frame.arbitration_id))
                return False
            return self._send_failed(t, frame, f"{type(exc).__name__}: {exc}")
        stats = self.stats
        stats.frames_out += 1
        unsized = stats._unsized  # LinkStats._note, inline
        unsized.append((t, frame, True))
        if len(unsized) >= stats._settle_every:
            stats.settle()
        for tap in self._taps:
            try:
                tap(frame, True)
            except Exception:
                self._tap_failed(tap)
        return True

    def _send_failed(self, t: float, frame: can.Message, why: str) -> bool:
        self.stats.send_errors += 1
        self._events.append(SendFailed(t, frame.arbitration_id, why))
        return False

    # ---------------------------------------------------------------- events

    def _poll_state(self) -> None:
        if not self._state_readable:
            return
        now = self.clock.now()
        if now < self._next_state_poll:
            return
        self._next_state_poll = now + self._state_poll_s
        self.poll_state()

    def poll_state(self) -> can.BusState | None:
        """Read ``bus.state`` now; a change becomes a :class:`BusStateEvent`.

        Returns the state, or ``None`` if the interface cannot report it (then it is
        not asked again).
        """
        try:
            state = self.bus.state
        except Exception:  # NotImplementedError, or a driver call that failed
            self._state_readable = False
            return None
        if state is not self._last_state:
            # The first reading is an event only if the bus is not healthy.
            if self._last_state is not None or state is not can.BusState.ACTIVE:
                self._events.append(BusStateEvent(self.clock.now(), self._last_state, state))
            self._last_state = state
        return state

    def take_events(self) -> list[LinkEvent]:
        """Every event since the last call, oldest first (at most the last 1024)."""
        if not self._events:
            return []
        out = list(self._events)
        self._events.clear()
        return out


def _tx_queue_full(exc: BaseException) -> bool:
    """Whether a send failed only because the transmit queue was full (python-can raises
    ``CanOperationError`` with the errno, or SocketCAN's "Transmit buffer full" after its
    poll timed out)."""
    code = getattr(exc, "error_code", None) if isinstance(exc, can.CanError) else getattr(exc, "errno", None)
    if code in _TX_FULL_ERRNOS:
        return True
    return isinstance(exc, can.CanOperationError) and "buffer full" in str(exc).lower()


@types.coroutine
def _yield_now() -> Generator[None, None, None]:
    """One pass of the event loop for the awaiting task: what ``asyncio.sleep(0)`` does (a
    bare yield), without the two frames of ``sleep`` around it on every resumption."""
    yield


if sys.version_info < (3, 12):
    # asyncio.current_task(loop) is Python code on 3.11 (a frame on every stepped receive)
    # whose whole work is this lookup in the running tasks by loop, a dict _asyncio's C
    # tasks keep; 3.12 made current_task C, as cheap as the lookup.
    _running_task: Callable[[asyncio.AbstractEventLoop | None], asyncio.Task[Any] | None] = (
        asyncio.tasks._current_tasks.get  # type: ignore[attr-defined]
    )
else:
    _running_task = asyncio.current_task


def _resolve(fut: asyncio.Future[None]) -> None:
    if not fut.done():
        fut.set_result(None)
