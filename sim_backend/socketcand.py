"""A minimal socketcand server (raw mode), so a CAN bus can be reached over TCP.

The kernel CAN stack (vcan, AF_CAN) is not always there; socketcand is the protocol
python-can's stock ``socketcand`` interface speaks, so ``dmadrive sim serve`` exposes the
simulated bench through it and the host connects with::

    can.Bus(interface="socketcand", host="127.0.0.1", port=29536, channel="can0")

Only what a raw-mode client needs is implemented (see linux-can/socketcand
``doc/protocol.md``); every message is ASCII framed by ``<`` and ``>``, with no newline:

- server greets ``< hi >``; client ``< open can0 >``, server ``< ok >`` (a wrong bus gets
  ``< error could not open bus >`` and the connection is closed, as socketcand does);
- client ``< rawmode >``, server ``< ok >`` (``< bcmmode >`` switches back, ``< echo >``
  is echoed);
- server to client: ``< frame 123 1699999999.123456 DEADBEEF >`` (id: 3 hex digits
  standard, 8 extended; data: two upper-case hex digits per byte, no separators; no data
  gives two spaces before ``>``), ``< rtr 123 1699999999.123456 4 >`` for a remote
  frame, ``< error 004 1699999999.123456 >`` for an error frame (id = error class);
- client to server: ``< send 123 2 1 f1 >`` (length decimal 0..8, one hex token per
  byte; an 8-digit id is extended) and ``< sendrtr 123 4 >``.

One extension, for ``dmadrive sim serve`` (not socketcand's; a stock client never sends
it, a stock server answers it with an error): before ``open``, a client may send
``< dmadrive_bench mode=sda-sun period_ms=5 start_angle_rad=-0.3 >``, the bench it
expects. The server answers ``< ok >`` if it simulates that bench, else
``< error dmadrive_bench: <reason> >``, and closes the connection either way. A server
without a bench check (``bench_check`` None) treats it as any unknown command.

Sessions: a connection that has sent at least one frame *drove* the bus; when it closes,
``on_session_end`` is called (``dmadrive sim serve`` resets its bench there, so the next
host finds the link at its start, its controllers as after power-on). Listeners, which send
nothing (``dmadrive bus scan``, a candump), end no session.

Anything else is *malformed*: counted in :attr:`SocketcandStats.malformed`, answered with
``< error ... >``, and the connection is kept. CAN FD is not supported (python-can's
client cannot parse ``< fdframe >``).

The bus semantics: a frame one client sends is delivered to ``on_frame`` (the bench) and
to every *other* client in raw mode, not back to its sender (SocketCAN's default, no
``RECV_OWN_MSGS``). :meth:`SocketcandServer.broadcast` is the bench transmitting.

Layout: :class:`CommandSplitter`, :func:`encode_frame` and :class:`SocketcandSession`
are sans-IO (bytes in, events out, no sockets, no clock); :class:`SocketcandServer` is
the asyncio server around them; :func:`run_in_thread` runs one in its own event loop in a
daemon thread for synchronous callers (the real-time bench).

Which to use: an asyncio program (``dmadrive sim serve``) starts a
:class:`SocketcandServer` in its loop; a thread that is not the loop's (the real-time
pacing thread) calls :meth:`SocketcandServer.broadcast`, which is thread-safe. A program
with no event loop uses :func:`run_in_thread`. ``on_frame`` is always called on the
server's event-loop thread.

A note on the python-can client: it reads the handshake replies with one ``recv(256)``
each and compares them for equality, so nothing may follow ``< ok >`` in the same read.
A client in raw mode therefore starts receiving frames only once it has sent something
after ``< rawmode >`` (proof it has read the ``< ok >``) or after ``rawmode_grace_s``
(default 50 ms); frames broadcast before that are not sent to it, as frames on a bus
before a node listens are lost to that node.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import can

__all__ = [
    "BENCH_QUERY_VERB",
    "DEFAULT_PORT",
    "BenchQuery",
    "CommandSplitter",
    "SocketcandServer",
    "SocketcandSession",
    "SocketcandStats",
    "SocketcandThread",
    "encode_frame",
    "run_in_thread",
]

log = logging.getLogger(__name__)

DEFAULT_PORT = 29536
"""socketcand's registered TCP port."""

_SFF_MASK = 0x7FF
_EFF_MASK = 0x1FFFFFFF
_MAX_DLC = 8
# The longest raw-mode command is about 50 characters; anything far longer without a
# closing '>' is garbage and is discarded rather than buffered without bound.
_MAX_COMMAND_CHARS = 512


# --------------------------------------------------------------------------- sans-IO


def _timestamp_text(timestamp_s: float) -> str:
    """``SECONDS.USECONDS`` as socketcand prints a ``struct timeval`` (µs, rounded)."""
    if timestamp_s < 0:
        raise ValueError(f"frame timestamp must be >= 0 s, got {timestamp_s!r}")
    seconds, micros = divmod(round(timestamp_s * 1_000_000), 1_000_000)
    return f"{seconds}.{micros:06d}"


def _id_text(frame: can.Message) -> str:
    if frame.is_extended_id:
        return f"{frame.arbitration_id & _EFF_MASK:08X}"
    return f"{frame.arbitration_id & _SFF_MASK:03X}"


def encode_frame(frame: can.Message, timestamp_s: float) -> bytes:
    """The raw-mode message a client receives for ``frame``, stamped ``timestamp_s``
    (seconds, the reception time socketcand would report).

    Raises ValueError for what socketcand's classic raw mode cannot carry: CAN FD frames,
    more than 8 data bytes, an id out of range.
    """
    if frame.is_fd:
        raise ValueError("socketcand raw mode here carries classic CAN only, got a CAN FD frame")
    limit = _EFF_MASK if frame.is_extended_id or frame.is_error_frame else _SFF_MASK
    if not 0 <= frame.arbitration_id <= limit:
        kind = "extended" if limit == _EFF_MASK else "standard"
        raise ValueError(f"{kind} CAN id 0x{frame.arbitration_id:X} is out of range 0..0x{limit:X}")
    stamp = _timestamp_text(timestamp_s)
    if frame.is_error_frame:
        # socketcand sends the error class (can_id without flags) and no data.
        return f"< error {frame.arbitration_id & _EFF_MASK:03X} {stamp} >".encode("ascii")
    if frame.is_remote_frame:
        if not 0 <= frame.dlc <= _MAX_DLC:
            raise ValueError(f"remote frame DLC must be 0..8, got {frame.dlc}")
        return f"< rtr {_id_text(frame)} {stamp} {frame.dlc} >".encode("ascii")
    data = bytes(frame.data)
    if len(data) > _MAX_DLC:
        raise ValueError(f"classic CAN carries at most 8 data bytes, got {len(data)}")
    return f"< frame {_id_text(frame)} {stamp} {data.hex().upper()} >".encode("ascii")


@dataclass(frozen=True, slots=True)
class Command:
    """One ``< ... >`` message, brackets included."""

    text: str


@dataclass(frozen=True, slots=True)
class Garbage:
    """Bytes outside any ``< ... >`` (or an opening ``<`` never closed in time)."""

    text: str


class CommandSplitter:
    """Splits a TCP byte stream into ``< ... >`` commands and garbage.

    socketcand messages have no line ends; a message may arrive split across reads or
    several in one read. Whitespace between messages is ignored.
    """

    def __init__(self, max_chars: int = _MAX_COMMAND_CHARS) -> None:
        self._pending = ""
        self._max_chars = max_chars

    def feed(self, data: bytes) -> list[Command | Garbage]:
        buf = self._pending + data.decode("ascii", errors="replace")
        out: list[Command | Garbage] = []
        pos = 0
        while True:
            start = buf.find("<", pos)
            if start == -1:
                self._add_garbage(out, buf[pos:])
                self._pending = ""
                return out
            self._add_garbage(out, buf[pos:start])
            end = buf.find(">", start)
            if end == -1:
                rest = buf[start:]
                if len(rest) > self._max_chars:
                    self._add_garbage(out, rest)
                    rest = ""
                self._pending = rest
                return out
            # A second '<' before the '>' means the first opening was never closed.
            last_open = buf.rfind("<", start, end)
            if last_open != start:
                self._add_garbage(out, buf[start:last_open])
                start = last_open
            out.append(Command(buf[start : end + 1]))
            pos = end + 1

    @staticmethod
    def _add_garbage(out: list[Command | Garbage], text: str) -> None:
        if text.strip():
            out.append(Garbage(text.strip()))


@dataclass(frozen=True, slots=True)
class Reply:
    """Bytes to send back to this client."""

    data: bytes


@dataclass(frozen=True, slots=True)
class FrameReceived:
    """The client put a frame on the bus."""

    frame: can.Message


@dataclass(frozen=True, slots=True)
class Malformed:
    """A command the server could not act on (an error reply is also emitted)."""

    reason: str
    text: str


@dataclass(frozen=True, slots=True)
class ModeChanged:
    """The session entered or left raw mode (``raw`` is the new state)."""

    raw: bool


@dataclass(frozen=True, slots=True)
class Close:
    """The server must close this connection (after sending the replies before it)."""

    reason: str


@dataclass(frozen=True, slots=True)
class BenchQuery:
    """The client asked, with ``< dmadrive_bench key=value ... >``, whether this server
    simulates the bench it expects; ``expected`` holds the pairs as text."""

    expected: dict[str, str]


Event = Reply | FrameReceived | Malformed | ModeChanged | Close | BenchQuery

#: the verb of the bench check (see the module docstring)
BENCH_QUERY_VERB = "dmadrive_bench"

_OK = b"< ok >"
_HI = b"< hi >"


class SocketcandSession:
    """The server side of one connection: NO_BUS -> BCM (after open) -> RAW.

    Feed it the bytes the client sent with the time they arrived; it returns events.
    """

    NO_BUS = "no_bus"
    BCM = "bcm"
    RAW = "raw"

    def __init__(self, channel: str) -> None:
        self.channel = channel
        self.state = self.NO_BUS
        self._splitter = CommandSplitter()
        self._closed = False

    @staticmethod
    def greeting() -> bytes:
        return _HI

    def receive(self, data: bytes, timestamp_s: float) -> list[Event]:
        """Events for ``data``; frames are stamped ``timestamp_s`` (seconds)."""
        events: list[Event] = []
        for item in self._splitter.feed(data):
            if self._closed:
                break
            if isinstance(item, Garbage):
                self._malformed(events, "expected < command >", item.text)
            else:
                self._command(events, item.text, timestamp_s)
        return events

    def _malformed(self, events: list[Event], reason: str, text: str) -> None:
        events.append(Malformed(reason, text))
        events.append(Reply(f"< error {reason} >".encode("ascii")))

    def _command(self, events: list[Event], text: str, timestamp_s: float) -> None:
        tokens = text[1:-1].split()
        if not tokens:
            self._malformed(events, "empty command", text)
            return
        verb, args = tokens[0], tokens[1:]
        if self.state == self.NO_BUS:
            if verb == BENCH_QUERY_VERB:
                pairs = [a.partition("=") for a in args]
                if not args or any(not k or not sep or not v for k, sep, v in pairs):
                    self._malformed(events, f"{BENCH_QUERY_VERB}: expected key=value pairs", text)
                    return
                events.append(BenchQuery({k: v for k, _, v in pairs}))
                return
            if verb != "open":
                self._malformed(events, "unknown command", text)
            elif len(args) == 1 and args[0] == self.channel:
                self.state = self.BCM
                events.append(Reply(_OK))
            else:
                # socketcand refuses and hangs up; python-can's client raises on it.
                events.append(Malformed("could not open bus", text))
                events.append(Reply(b"< error could not open bus >"))
                events.append(Close(f"client asked for bus {' '.join(args)!r}, this server has {self.channel!r}"))
                self._closed = True
            return
        if verb in ("send", "sendrtr"):
            try:
                frame = _parse_send(args, remote=verb == "sendrtr", timestamp_s=timestamp_s, channel=self.channel)
            except ValueError as exc:
                self._malformed(events, f"syntax error in {verb}: {exc}", text)
                return
            events.append(FrameReceived(frame))
        elif verb == "echo" and not args:
            events.append(Reply(b"< echo >"))
        elif verb in ("rawmode", "bcmmode") and not args:
            new_state = self.RAW if verb == "rawmode" else self.BCM
            events.append(Reply(_OK))
            if new_state != self.state:
                self.state = new_state
                events.append(ModeChanged(raw=new_state == self.RAW))
        else:
            self._malformed(events, "unknown command", text)


def _ascii(text: str) -> str:
    """``text`` fit for a socketcand message: ASCII, no ``<``/``>``, one line."""
    clean = text.encode("ascii", "replace").decode("ascii")
    return " ".join(clean.replace("<", "(").replace(">", ")").split())


def _parse_send(args: list[str], *, remote: bool, timestamp_s: float, channel: str) -> can.Message:
    """``ID LEN [DATA]*`` of ``< send >`` (or ``ID LEN`` of ``< sendrtr >``)."""
    if len(args) < 2:
        raise ValueError("expected ID LEN")
    id_text, len_text, data_tokens = args[0], args[1], args[2:]
    extended = len(id_text) == 8  # socketcand's rule: an 8-digit id is extended
    try:
        can_id = int(id_text, 16)
    except ValueError:
        raise ValueError(f"id {id_text!r} is not hex") from None
    limit = _EFF_MASK if extended else _SFF_MASK
    if not 0 <= can_id <= limit or len(id_text) > 8:
        raise ValueError(f"id {id_text} out of range 0..{limit:X}")
    if not len_text.isdigit() or int(len_text) > _MAX_DLC:
        raise ValueError(f"length {len_text!r} is not 0..8")
    dlc = int(len_text)
    if remote:
        if data_tokens:
            raise ValueError("a remote frame has no data")
        data = b""
    else:
        if len(data_tokens) != dlc:
            raise ValueError(f"length {dlc} but {len(data_tokens)} data bytes")
        try:
            if any(len(token) > 2 for token in data_tokens):
                raise ValueError
            data = bytes(int(token, 16) for token in data_tokens)
        except ValueError:
            raise ValueError(f"data {' '.join(data_tokens)!r} is not hex bytes") from None
    return can.Message(
        timestamp=timestamp_s,
        arbitration_id=can_id,
        is_extended_id=extended,
        is_remote_frame=remote,
        dlc=dlc,
        data=data,
        channel=channel,
        is_rx=True,
    )


# --------------------------------------------------------------------------- asyncio


@dataclass(slots=True)
class SocketcandStats:
    """Counters since start. ``frames_out`` counts deliveries (one frame to two clients
    is 2); ``dropped`` counts deliveries skipped because a client's send buffer was full, and
    frames broadcast from another thread while the loop's queue was full (a send never waits)."""

    frames_in: int = 0
    frames_out: int = 0
    malformed: int = 0
    dropped: int = 0
    connections: int = 0


def tune_for_latency(sock: socket.socket) -> bool:
    """TCP_NODELAY and TCP_QUICKACK on a client's socket, where the system has them: whether
    QUICKACK took (Linux clears it again by itself: call :func:`quickack` after each read).
    The one definition for both servers (this module's and :mod:`.socketcand_bridge`).

    Why both: a frame is a 30-40 byte segment, and the cycle is a ping-pong (SYNC and two
    FEEDBACKs out, one COMMAND back). With Nagle's algorithm a small segment waits for the
    ACK of the previous one, and with delayed ACKs that ACK waits for data going the other
    way or for the delayed-ACK timer (tens of ms): a FEEDBACK written just after its SYNC
    could wait for the host's next COMMAND, which waits for that FEEDBACK. NODELAY sends
    at once; QUICKACK ACKs a stock client's COMMAND at once, so that a client without
    NODELAY is not held by Nagle on its next frame either."""
    try:
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    except OSError:  # not TCP after all; nothing to tune
        return False
    return quickack(sock)


def quickack(sock: socket.socket) -> bool:
    """Set TCP_QUICKACK again (after a read); False where the system has none or the
    connection is closing (its end follows)."""
    flag = getattr(socket, "TCP_QUICKACK", None)
    if flag is None:
        return False
    try:
        sock.setsockopt(socket.IPPROTO_TCP, flag, 1)
    except OSError:
        return False
    return True


def _tune_for_latency(transport: asyncio.Transport) -> socket.socket | None:
    """:func:`tune_for_latency` on a transport's TCP socket (asyncio sets NODELAY on TCP
    transports already; set here so that it does not depend on that); the socket if it
    takes TCP_QUICKACK, else None."""
    sock = transport.get_extra_info("socket")
    if sock is None or sock.family not in (socket.AF_INET, socket.AF_INET6):
        return None
    return sock if tune_for_latency(sock) else None


class _Connection(asyncio.Protocol):
    """One TCP client: bytes to :class:`SocketcandSession`, its events to the server."""

    def __init__(self, server: SocketcandServer) -> None:
        self._server = server
        self._session = SocketcandSession(server.channel)
        self.transport: asyncio.Transport | None = None
        self.receiving = False  # raw mode and past the handshake guard
        self.drove = False  # sent at least one frame: its end ends a session
        self._armed = False  # raw mode, waiting for proof the client read "< ok >"
        self._grace: asyncio.TimerHandle | None = None
        self._sock: socket.socket | None = None  # for TCP_QUICKACK after each read (Linux)

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        assert isinstance(transport, asyncio.Transport)
        self.transport = transport
        self._sock = _tune_for_latency(transport)
        self._server._connection_made(self)
        transport.write(self._session.greeting())

    def connection_lost(self, exc: Exception | None) -> None:
        self._cancel_grace()
        self.receiving = False
        self._server._connection_lost(self)

    def data_received(self, data: bytes) -> None:
        assert self.transport is not None
        if self._sock is not None:
            quickack(self._sock)
        if self._armed:
            self._start_receiving()
        for event in self._session.receive(data, self._server._clock()):
            if isinstance(event, Reply):
                self.transport.write(event.data)
            elif isinstance(event, FrameReceived):
                self.drove = True
                self._server._frame_from_client(event.frame, self)
            elif isinstance(event, BenchQuery):
                if self._server.bench_check is None:
                    self._server._stats.malformed += 1
                    self.transport.write(b"< error unknown command >")
                    continue
                reason = self._server.bench_check(event.expected)
                refusal = f"< error {BENCH_QUERY_VERB}: {_ascii(reason)} >" if reason is not None else ""
                self.transport.write(refusal.encode("ascii") if reason is not None else _OK)
                if reason is not None:
                    log.warning("socketcand: refused a host: %s", reason)
                self.transport.close()
                return
            elif isinstance(event, Malformed):
                self._server._stats.malformed += 1
                log.debug("socketcand: %s: %r", event.reason, event.text)
            elif isinstance(event, ModeChanged):
                self._mode_changed(event.raw)
            elif isinstance(event, Close):
                log.info("socketcand: closing a connection: %s", event.reason)
                self.transport.close()
                return

    def _mode_changed(self, raw: bool) -> None:
        self._cancel_grace()
        if raw:
            self._armed = True
            self._grace = asyncio.get_running_loop().call_later(self._server.rawmode_grace_s, self._start_receiving)
        else:
            self._armed = False
            if self.receiving:
                self.receiving = False
                self._server._receivers_changed()

    def _start_receiving(self) -> None:
        self._cancel_grace()
        self._armed = False
        if not self.receiving and self._session.state == SocketcandSession.RAW:
            self.receiving = True
            self._server._receivers_changed()

    def _cancel_grace(self) -> None:
        if self._grace is not None:
            self._grace.cancel()
            self._grace = None


class SocketcandServer:
    """A socketcand server for one CAN channel, in raw mode, on the running event loop.

    ``on_frame`` receives every frame a client sends (on the loop's thread; an exception
    it raises is logged and the connection kept). ``on_session_end`` is called (on the
    loop's thread) when a connection that sent frames closes; ``bench_check(expected)``
    answers a ``dmadrive_bench`` query: None if this server simulates the expected bench,
    else the reason it does not (see the module docstring). ``clock`` stamps those frames and frames
    broadcast with timestamp 0 (seconds; default ``time.time``, a lockstep bench may pass
    its virtual clock). ``port=0`` binds a free port; read :attr:`port` after start.
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        channel: str = "can0",
        on_frame: Callable[[can.Message], None] | None = None,
        *,
        clock: Callable[[], float] = time.time,
        rawmode_grace_s: float = 0.05,
        max_buffered_bytes: int = 256 * 1024,
        max_pending_frames: int = 4096,
    ) -> None:
        if not channel or any(c.isspace() or c in "<>" for c in channel) or len(channel) > 16:
            raise ValueError(f"channel must be 1..16 characters without spaces or <>, got {channel!r}")
        if not 0 <= port <= 65535:
            raise ValueError(f"port must be 0..65535, got {port}")
        if rawmode_grace_s < 0:
            raise ValueError(f"rawmode_grace_s must be >= 0, got {rawmode_grace_s}")
        self.host = host
        self.channel = channel
        self.on_frame = on_frame
        self.on_session_end: Callable[[], None] | None = None
        self.bench_check: Callable[[dict[str, str]], str | None] | None = None
        self.rawmode_grace_s = rawmode_grace_s
        self.max_buffered_bytes = max_buffered_bytes
        #: frames broadcast from other threads that may wait for the loop; beyond, dropped
        self.max_pending_frames = max_pending_frames
        self._clock = clock
        self._requested_port = port
        self._port: int | None = None
        self._server: asyncio.Server | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._loop_thread: int | None = None
        self._connections: set[_Connection] = set()
        self._receivers: list[_Connection] = []
        self._changed = asyncio.Event()
        self._stats = SocketcandStats()
        self._stopping = False
        self._pending: list[bytes] = []  # frames broadcast from other threads, not yet written
        self._pending_lock = threading.Lock()
        self._wakeup_pending = False

    # -- lifecycle

    async def start(self) -> None:
        if self._server is not None:
            raise RuntimeError("socketcand server already started")
        self._loop = asyncio.get_running_loop()
        self._loop_thread = threading.get_ident()
        self._changed = asyncio.Event()
        try:
            self._server = await self._loop.create_server(
                lambda: _Connection(self), self.host, self._requested_port, reuse_address=True
            )
        except OSError as exc:
            raise OSError(
                exc.errno, f"socketcand server cannot listen on {self.host}:{self._requested_port}: {exc.strerror}"
            ) from exc
        self._port = self._server.sockets[0].getsockname()[1]
        log.info("socketcand server on %s:%d channel %s", self.host, self._port, self.channel)

    async def stop(self, timeout_s: float = 1.0) -> None:
        """Stop listening, close every connection (aborting those that do not drain
        within ``timeout_s``) and return when all are gone."""
        if self._server is None or self._stopping:
            return
        self._stopping = True
        self._server.close()
        for conn in self._connections:
            conn.receiving = False  # a bus going down sends nothing more
        self._receivers_changed()
        for conn in list(self._connections):
            if conn.transport is not None:
                conn.transport.close()
        deadline = time.monotonic() + timeout_s
        while self._connections and time.monotonic() < deadline:
            await self._wait_changed(deadline - time.monotonic())
        for conn in list(self._connections):
            if conn.transport is not None:
                conn.transport.abort()
        await self._server.wait_closed()
        # connection_lost of aborted transports is called soon, on a next loop iteration.
        for _ in range(100):
            if not self._connections:
                break
            await asyncio.sleep(0)
        self._loop = None

    async def __aenter__(self) -> SocketcandServer:
        await self.start()
        return self

    async def __aexit__(self, *exc_info: object) -> None:
        await self.stop()

    # -- state

    @property
    def port(self) -> int:
        """The bound TCP port (the real one when constructed with port 0)."""
        if self._port is None:
            raise RuntimeError("socketcand server not started: no port yet")
        return self._port

    @property
    def clients(self) -> int:
        """Connected clients in raw mode that receive frames."""
        return len(self._receivers)

    @property
    def connections(self) -> int:
        """Open TCP connections, whatever their state."""
        return len(self._connections)

    @property
    def stats(self) -> SocketcandStats:
        """A copy of the counters."""
        return dataclasses.replace(self._stats)

    async def wait_for_clients(self, count: int, timeout_s: float) -> bool:
        """Wait until at least ``count`` clients receive frames; False on timeout."""
        deadline = time.monotonic() + timeout_s
        while self.clients < count:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            await self._wait_changed(remaining)
        return True

    # -- frames

    def broadcast(self, frame: can.Message) -> None:
        """Send ``frame`` to every client in raw mode. Safe from any thread.

        The frame is encoded in the caller's thread (so a bad frame raises there) and
        written by the loop; from another thread frames are queued and the loop is woken
        once per batch (one ``call_soon_threadsafe``), so a burst of frames in one control
        cycle costs one wake-up. Order is kept.
        Its timestamp is used if set, else ``clock()``. After :meth:`stop` it is ignored.
        """
        loop = self._loop
        if loop is None:
            if self._server is None:
                raise RuntimeError("socketcand server not started")
            return
        payload = encode_frame(frame, frame.timestamp or self._clock())
        if threading.get_ident() == self._loop_thread:
            self._deliver(payload, None)
            return
        # From another thread: queue, and wake the loop once per batch, not per frame
        # (each wake-up is a self-pipe write and a GIL hand-over, tens of µs).
        with self._pending_lock:
            if len(self._pending) >= self.max_pending_frames:
                # The loop is not writing (stalled, or stopping): the bench's clock thread
                # must not wait for it, nor grow this queue without bound. Counted.
                self._stats.dropped += 1
                return
            self._pending.append(payload)
            if self._wakeup_pending:
                return
            self._wakeup_pending = True
        try:
            loop.call_soon_threadsafe(self._deliver_pending)
        except RuntimeError:  # the loop closed while we were encoding: stopping
            pass

    broadcast_threadsafe = broadcast

    def _deliver_pending(self) -> None:
        with self._pending_lock:
            batch, self._pending = self._pending, []
            self._wakeup_pending = False
        # One write per client for the whole batch; order is kept.
        self._deliver(b"".join(batch), None, frames=len(batch))

    def _deliver(self, payload: bytes, source: _Connection | None, frames: int = 1) -> None:
        stats = self._stats
        for conn in self._receivers:
            if conn is source or conn.transport is None:
                continue
            if conn.transport.get_write_buffer_size() > self.max_buffered_bytes:
                stats.dropped += frames  # a client that does not read must not stall the bus
                continue
            conn.transport.write(payload)
            stats.frames_out += frames

    def _frame_from_client(self, frame: can.Message, source: _Connection) -> None:
        self._stats.frames_in += 1
        if self._receivers:
            self._deliver(encode_frame(frame, frame.timestamp), source)
        if self.on_frame is not None:
            try:
                self.on_frame(frame)
            except Exception:
                log.exception("socketcand: on_frame raised for %s", frame)

    # -- connection bookkeeping (called by _Connection)

    def _connection_made(self, conn: _Connection) -> None:
        self._connections.add(conn)
        self._stats.connections += 1
        self._notify()

    def _connection_lost(self, conn: _Connection) -> None:
        self._connections.discard(conn)
        self._receivers_changed()
        if conn.drove and self.on_session_end is not None and not self._stopping:
            try:
                self.on_session_end()
            except Exception:
                log.exception("socketcand: on_session_end raised")

    def _receivers_changed(self) -> None:
        # A list, rebuilt on change, so the per-frame loop iterates without set overhead.
        self._receivers = [c for c in self._connections if c.receiving]
        self._notify()

    def _notify(self) -> None:
        self._changed.set()
        self._changed = asyncio.Event()

    async def _wait_changed(self, timeout_s: float) -> None:
        try:
            await asyncio.wait_for(self._changed.wait(), max(timeout_s, 0.0))
        except TimeoutError:
            pass


# --------------------------------------------------------------------------- thread


class SocketcandThread:
    """A :class:`SocketcandServer` running in its own event loop in a daemon thread.

    Made by :func:`run_in_thread`. Every method is safe from any thread; ``on_frame`` runs
    on the server's thread.
    """

    def __init__(
        self,
        server: SocketcandServer,
        thread: threading.Thread,
        loop: asyncio.AbstractEventLoop,
        stop_event: asyncio.Event,
    ) -> None:
        self.server = server
        self._thread = thread
        self._loop = loop
        self._stop_event = stop_event

    @property
    def port(self) -> int:
        return self.server.port

    @property
    def clients(self) -> int:
        return self.server.clients

    @property
    def stats(self) -> SocketcandStats:
        return self.server.stats

    def broadcast(self, frame: can.Message) -> None:
        self.server.broadcast(frame)

    def wait_for_clients(self, count: int, timeout_s: float) -> bool:
        """Block until ``count`` clients receive frames; False on timeout."""
        if not self._thread.is_alive():
            return False
        future = asyncio.run_coroutine_threadsafe(self.server.wait_for_clients(count, timeout_s), self._loop)
        return future.result(timeout_s + 1.0)

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop the server and join its thread (idempotent)."""
        if self._thread.is_alive():
            try:
                self._loop.call_soon_threadsafe(self._stop_event.set)
            except RuntimeError:  # loop already closed
                pass
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                raise TimeoutError(f"socketcand server thread did not stop within {timeout_s} s")

    def __enter__(self) -> SocketcandThread:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.stop()


def run_in_thread(
    host: str = "127.0.0.1",
    port: int = DEFAULT_PORT,
    channel: str = "can0",
    on_frame: Callable[[can.Message], None] | None = None,
    *,
    start_timeout_s: float = 5.0,
    **server_options: object,
) -> SocketcandThread:
    """Start a socketcand server in a daemon thread with its own event loop and return
    once it listens (raising what :meth:`SocketcandServer.start` raised, e.g. a busy port).

    ``server_options`` are the keyword-only options of :class:`SocketcandServer`.
    """
    server = SocketcandServer(host, port, channel, on_frame, **server_options)  # type: ignore[arg-type]
    started = threading.Event()
    box: dict[str, object] = {}

    async def main() -> None:
        stop_event = asyncio.Event()
        box["loop"] = asyncio.get_running_loop()
        box["stop_event"] = stop_event
        try:
            await server.start()
        except BaseException as exc:
            box["error"] = exc
            started.set()
            return
        started.set()
        try:
            await stop_event.wait()
        finally:
            await server.stop()

    thread = threading.Thread(target=asyncio.run, args=(main(),), name=f"socketcand-{channel}", daemon=True)
    thread.start()
    if not started.wait(start_timeout_s):
        raise TimeoutError(f"socketcand server did not start within {start_timeout_s} s")
    if "error" in box:
        thread.join(start_timeout_s)
        raise box["error"]  # type: ignore[misc]
    return SocketcandThread(server, thread, box["loop"], box["stop_event"])  # type: ignore[arg-type]
