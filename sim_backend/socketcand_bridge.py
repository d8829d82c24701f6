"""The served bench's CAN bus: a socketcand server run by the bench's own thread.

``dmadrive sim serve`` first ran :class:`~sim_backend.socketcand.SocketcandServer` on an
asyncio loop beside the bench's clock thread: each COMMAND went kernel -> loop thread
(``data_received``) -> queue -> bench thread, and each SYNC bench thread -> loop thread ->
socket. Measured per cycle (``sim_backend/serve_latency.py`` joined with the host's
``/cycle/timing``): the host sent its late COMMANDs 0.36-0.39 ms after the SYNC, as fast
as its on-time ones, and the server took 0.3 ms to read them off the socket and 0.3 ms
more to hand them to its controllers, past the next SYNC: two hand-overs between two
threads of one interpreter, each waiting for the GIL and a core.

:class:`SocketcandBridge` is a python-can bus whose ``recv`` *is* the server: the thread
that calls it (the bench's) waits in ``select`` on the listening socket and every
client's, accepts, reads, and parses with the same sans-IO
:class:`~sim_backend.socketcand.SocketcandSession`; ``send`` writes each frame straight to
the clients' sockets (non-blocking; what does not fit waits in a bounded buffer, flushed
on the next ``recv``; beyond it the frame is dropped for that client and counted, so a
client that does not read never stalls the bench). One thread, no hand-over.

Semantics are :mod:`.socketcand`'s (see its docstring): the greeting, open / rawmode /
bcmmode / echo, the ``dmadrive_bench`` query (``bench_check``), frames from one client
delivered to the bench and to every *other* client in raw mode, the raw-mode grace
before a client is sent frames, malformed input counted and answered. Sockets are served
only while some thread calls ``recv``; the bench's runners always do.

``on_session_end`` is called on the serving thread when a client that sent frames
closes; it must not stop that thread itself (``sim serve`` hands the reset to its loop).
"""

from __future__ import annotations

import logging
import select
import socket
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import can

from dmadrive import protocol

from .serve_latency import LatencyProbe
from .socketcand import (
    BENCH_QUERY_VERB,
    BenchQuery,
    Close,
    FrameReceived,
    Malformed,
    ModeChanged,
    Reply,
    SocketcandSession,
    SocketcandStats,
    _ascii,
    encode_frame,
    quickack,
    tune_for_latency,
)

__all__ = ["SocketcandBridge"]

log = logging.getLogger(__name__)

_SYNC_ID = protocol.frame_id(protocol.FunctionCode.SYNC)
_COMMAND_ID = protocol.frame_id(protocol.FunctionCode.COMMAND)
_OK = b"< ok >"


@dataclass(eq=False)
class _Client:
    sock: socket.socket
    session: SocketcandSession
    out: bytearray = field(default_factory=bytearray)  # bytes the socket did not take yet
    receiving: bool = False  # raw mode and past the handshake guard: frames are sent to it
    armed_until: float | None = None  # raw mode, waiting for proof it read "< ok >"
    drove: bool = False  # sent at least one frame: its end ends a session
    closing: bool = False  # close once ``out`` is written


class SocketcandBridge(can.BusABC):
    """A socketcand server on ``host:port`` served by whichever thread calls ``recv``.

    ``port=0`` binds a free port (read :attr:`port`). ``bench_check(expected)`` answers a
    ``dmadrive_bench`` query: None if this bench is the expected one, else the reason.
    :attr:`probe` times each SYNC and the COMMAND answering it (:mod:`.serve_latency`).
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 29536,
        channel: str = "can0",
        *,
        bench_check: Callable[[dict[str, str]], str | None] | None = None,
        rawmode_grace_s: float = 0.05,
        max_buffered_bytes: int = 256 * 1024,
        clock: Callable[[], float] = time.time,
        **kwargs: Any,
    ) -> None:
        if not channel or any(c.isspace() or c in "<>" for c in channel) or len(channel) > 16:
            raise ValueError(f"channel must be 1..16 characters without spaces or <>, got {channel!r}")
        if not 0 <= port <= 65535:
            raise ValueError(f"port must be 0..65535, got {port}")
        try:
            listener = socket.create_server((host, port), reuse_port=False)
        except OSError as exc:
            raise OSError(exc.errno, f"socketcand server cannot listen on {host}:{port}: {exc.strerror}") from exc
        listener.setblocking(False)
        self._listener = listener
        self.host = host
        self.channel_name = channel
        self.port: int = listener.getsockname()[1]
        self.bench_check = bench_check
        self.on_session_end: Callable[[], None] | None = None
        self.rawmode_grace_s = rawmode_grace_s
        self.max_buffered_bytes = max_buffered_bytes
        self.probe = LatencyProbe()
        self.stats = SocketcandStats()
        self._clock = clock
        self._clients: list[_Client] = []
        self._rx: deque[can.Message] = deque()
        # send() and recv() come from the bench's thread; shutdown() and drain() from the
        # owner's, between runners. One lock keeps the client list whole across them.
        self._lock = threading.RLock()
        self._closed = False
        self.channel_info = f"socketcand server {host}:{self.port} {channel}"
        super().__init__(channel=channel, **kwargs)

    # ---------------------------------------------------------------- python-can

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Write ``msg`` to every client in raw mode now; never waits (see the module
        docstring). ``timeout`` is ignored."""
        t = time.perf_counter()
        if msg.arbitration_id == _SYNC_ID:
            cycle = _cycle_of(msg)
            if cycle is not None:
                self.probe.sync(cycle, t)
        payload = encode_frame(msg, msg.timestamp or self._clock())
        with self._lock:
            for c in self._clients:
                if c.receiving:
                    self._write(c, payload)
                    self.stats.frames_out += 1
        if msg.arbitration_id == _SYNC_ID:
            self.probe.written(time.perf_counter())

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        rx = self._rx
        if rx:
            return self._take(rx.popleft()), False
        deadline = None if timeout is None else time.perf_counter() + max(timeout, 0.0)
        while True:
            remaining = None if deadline is None else max(0.0, deadline - time.perf_counter())
            self._serve(remaining)
            if rx:
                return self._take(rx.popleft()), False
            if remaining is not None and (remaining == 0.0 or time.perf_counter() >= deadline):  # type: ignore[operator]
                return None, False

    def _take(self, frame: can.Message) -> can.Message:
        if frame.arbitration_id == _COMMAND_ID:
            cycle = _cycle_of(frame)
            if cycle is not None:
                self.probe.taken(cycle, time.perf_counter())
        return frame

    def drain(self) -> None:
        """Forget the frames not read yet (a bench reset: they were for the old one)."""
        self._rx.clear()

    def shutdown(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            for c in list(self._clients):
                self._close(c, session_end=False)
            self._listener.close()
        super().shutdown()

    @property
    def clients(self) -> int:
        """Connected clients that receive frames."""
        return sum(1 for c in self._clients if c.receiving)

    # ---------------------------------------------------------------- the server

    def _serve(self, timeout_s: float | None) -> None:
        """Wait up to ``timeout_s`` for any socket, then do what is ready (once)."""
        with self._lock:
            if self._closed:
                if timeout_s:
                    time.sleep(min(timeout_s, 0.05))
                return
            clients = list(self._clients)
        now = time.perf_counter()
        wait = timeout_s
        for c in clients:
            if c.armed_until is not None:
                if now >= c.armed_until:
                    self._start_receiving(c)
                else:
                    wait = c.armed_until - now if wait is None else min(wait, c.armed_until - now)
        readers = [self._listener, *(c.sock for c in clients)]
        writers = [c.sock for c in clients if c.out]
        try:
            readable, writable, _ = select.select(readers, writers, [], wait)
        except (OSError, ValueError):  # a socket closed under us (shutdown): next time
            return
        if not readable and not writable:
            return
        with self._lock:
            if self._closed:
                return
            by_sock = {c.sock: c for c in self._clients}
            for s in writable:
                w = by_sock.get(s)
                if w is not None:
                    self._flush(w)
            for s in readable:
                if s is self._listener:
                    self._accept()
                else:
                    r = by_sock.get(s)
                    if r is not None and r in self._clients:
                        self._read(r)

    def _accept(self) -> None:
        for _ in range(16):
            try:
                sock, _addr = self._listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                log.warning("socketcand: accept failed: %s", exc)
                return
            sock.setblocking(False)
            tune_for_latency(sock)
            c = _Client(sock, SocketcandSession(self.channel_name))
            self._clients.append(c)
            self.stats.connections += 1
            self._write(c, c.session.greeting())

    def _read(self, c: _Client) -> None:
        try:
            data = c.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:
            self._close(c, session_end=True)
            return
        quickack(c.sock)
        if c.armed_until is not None:
            self._start_receiving(c)  # it sent something after "< ok >": it has read it
        t = self._clock()
        for event in c.session.receive(data, t):
            if isinstance(event, Reply):
                self._write(c, event.data)
            elif isinstance(event, FrameReceived):
                c.drove = True
                self._frame_from_client(event.frame, c)
            elif isinstance(event, BenchQuery):
                self._bench_query(c, event)
                return
            elif isinstance(event, Malformed):
                self.stats.malformed += 1
                log.debug("socketcand: %s: %r", event.reason, event.text)
            elif isinstance(event, ModeChanged):
                if event.raw:
                    c.armed_until = time.perf_counter() + self.rawmode_grace_s
                else:
                    c.armed_until = None
                    c.receiving = False
            elif isinstance(event, Close):
                log.info("socketcand: closing a connection: %s", event.reason)
                self._close_after_write(c)
                return

    def _bench_query(self, c: _Client, event: BenchQuery) -> None:
        if self.bench_check is None:
            self.stats.malformed += 1
            self._write(c, b"< error unknown command >")
            return
        reason = self.bench_check(event.expected)
        if reason is None:
            self._write(c, _OK)
        else:
            log.warning("socketcand: refused a host: %s", reason)
            self._write(c, f"< error {BENCH_QUERY_VERB}: {_ascii(reason)} >".encode("ascii"))
        self._close_after_write(c)

    def _frame_from_client(self, frame: can.Message, source: _Client) -> None:
        self.stats.frames_in += 1
        if frame.arbitration_id == _COMMAND_ID:
            cycle = _cycle_of(frame)
            if cycle is not None:
                self.probe.arrived(cycle, time.perf_counter())
        others = [c for c in self._clients if c.receiving and c is not source]
        if others:
            payload = encode_frame(frame, frame.timestamp)
            for c in others:
                self._write(c, payload)
                self.stats.frames_out += 1
        self._rx.append(frame)

    def _start_receiving(self, c: _Client) -> None:
        c.armed_until = None
        if c.session.state == SocketcandSession.RAW:
            c.receiving = True

    # ---------------------------------------------------------------- writing

    def _write(self, c: _Client, data: bytes) -> None:
        if c.out:
            if len(c.out) + len(data) > self.max_buffered_bytes:
                self.stats.dropped += 1  # a client that does not read must not stall the bus
                return
            c.out += data
            return
        try:
            n = c.sock.send(data)
        except (BlockingIOError, InterruptedError):
            n = 0
        except OSError:
            return  # broken: its read will see the end and close it
        if n < len(data):
            c.out += data[n:]

    def _flush(self, c: _Client) -> None:
        try:
            n = c.sock.send(c.out)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            c.out.clear()
            n = 0
        del c.out[:n]
        if not c.out and c.closing:
            self._close(c, session_end=True)

    def _close_after_write(self, c: _Client) -> None:
        c.receiving = False
        c.armed_until = None
        if c.out:
            c.closing = True
        else:
            self._close(c, session_end=True)

    def _close(self, c: _Client, *, session_end: bool) -> None:
        if c in self._clients:
            self._clients.remove(c)
        try:
            c.sock.close()
        except OSError:
            pass
        if session_end and c.drove and self.on_session_end is not None:
            try:
                self.on_session_end()
            except Exception:
                log.exception("socketcand: on_session_end raised")


def _cycle_of(frame: can.Message) -> int | None:
    """The counter a SYNC or COMMAND carries; None for a frame that does not decode (the
    controllers count those; the probe only skips them)."""
    try:
        msg = protocol.decode(frame)
    except protocol.DecodeError:
        return None
    return msg.cycle if isinstance(msg, protocol.Sync | protocol.Command) else None
