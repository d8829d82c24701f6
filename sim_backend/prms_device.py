"""The simulated PRMS device: the serial bridge of the load cell, at the wire.

Layers, from the inside out:

- :class:`PrmsFrameSource` (sans-IO): the device's sampling and framing. ``frames_until(t_s)``
  returns the bytes of every sample whose instant is ≤ ``t_s`` on the device clock; the
  force comes from a callable of time or from values pushed with :meth:`set_force` (the
  plant of the simulated bench, in lockstep).
- :class:`PrmsFaults` (sans-IO, seeded): what goes wrong between the ADC and the wire:
  corrupted bytes, dropped frames, a stall (silence), a disconnect (the port disappears).
- :class:`PrmsTcpDevice` and :class:`PrmsPtyDevice`: thin real-time transports. A clock
  thread paces them from ``time.perf_counter`` against absolute sample instants (so there
  is no drift and a late wake-up sends the frames that came due together, each with its
  own timestamp), not from ``asyncio.sleep`` per frame.

It imports ``firmware_proto`` only, never the driver: it is the other side of the wire.
"""

from __future__ import annotations

import binascii
import bisect
import math
import os
import random
import select
import socket
import struct
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field

from firmware_proto.prms_format import (
    CRC_INIT,
    CRC_LEN,
    FRAME_LEN,
    FRAME_STRUCT,
    RAW_MAX,
    RAW_MIN,
    SEQ_MODULO,
    SYNC,
    TIMESTAMP_MODULO,
    PrmsStatus,
    encode_frame,
)

ForceFn = Callable[[float], float]
"""Force on the load cell, N, as a function of device time, s."""

LOOPBACK = "127.0.0.1"

#: no status bit: one member, so that a reading in range does not build a Flag each time
_NO_STATUS = PrmsStatus(0)
_OVERLOAD = int(PrmsStatus.OVERLOAD)
#: round() of a float: the same int (half to even), as round() would call it on a float,
#: without its per-call special-method lookup (frames_of's arguments are true divisions)
_round = float.__round__


def _frame_packer() -> Callable[[int, int, int, int], bytes]:
    """encode_frame without its range checks, for fields in range by construction (the
    source wraps seq and timestamp, clips raw, checks status once per batch): the body with
    one precompiled struct and the CRC with one more. Returns that packer if it gives
    encode_frame's bytes for a set of edge values, otherwise encode_frame itself."""
    body = struct.Struct(FRAME_STRUCT.format[:-1])  # the frame's fields without the CRC
    crc = struct.Struct("<H")
    pack_body, pack_crc, crc_hqx = body.pack, crc.pack, binascii.crc_hqx

    def pack(seq: int, timestamp_us: int, raw: int, status: int) -> bytes:
        b = pack_body(SYNC, seq, timestamp_us, raw, status)
        return b + pack_crc(crc_hqx(b, CRC_INIT))

    probes = [(0, 0, 0, 0), (SEQ_MODULO - 1, TIMESTAMP_MODULO - 1, RAW_MAX, 0xFF), (12345, 987654321, RAW_MIN, 7)]
    if body.size + CRC_LEN == FRAME_LEN and all(pack(*p) == encode_frame(*p) for p in probes):
        return pack
    return encode_frame


_pack_frame = _frame_packer()


def demo_force_n(t_s: float) -> float:
    """A lab-like signal for demos: a 1 Hz train of 30 ms half-sine impacts of 120 N on a
    slow 2 N swell (compression positive, N)."""
    phase = t_s % 1.0
    pulse = 120.0 * math.sin(math.pi * phase / 0.03) if phase < 0.03 else 0.0
    return pulse + 2.0 + 2.0 * math.sin(2 * math.pi * 0.25 * t_s)


# --------------------------------------------------------------------------- faults


def _window_list(name: str, windows: Iterable[tuple[float, float]]) -> list[tuple[float, float]]:
    out = []
    for start_s, duration_s in windows:
        if not duration_s > 0:
            raise ValueError(f"{name}: duration_s must be > 0, got {duration_s}")
        out.append((float(start_s), float(duration_s)))
    return sorted(out)


def _in_windows(windows: list[tuple[float, float]], t_s: float) -> bool:
    return any(start <= t_s < start + dur for start, dur in windows)


@dataclass
class PrmsFaults:
    """Faults between the device's ADC and the wire; every random choice from ``seed``.

    ``corrupt_probability``: per emitted frame, chance that one bit of one byte flips.
    ``corrupt_bytes``: absolute offsets in the emitted byte stream to XOR with
    ``corrupt_xor`` (exact, for tests). ``drop_probability``/``drop_frames``: frames
    (by sample index) that never reach the wire. ``stalls``: (start_s, duration_s)
    windows of device time with silence on the wire (the samples in them are lost).
    ``disconnects``: windows in which the port is gone (transports drop the connection);
    their samples are lost too. Windows can be added at run time with :meth:`add_stall`
    and :meth:`add_disconnect`.
    """

    seed: int = 0
    corrupt_probability: float = 0.0
    corrupt_bytes: Sequence[int] = ()
    corrupt_xor: int = 0x01
    drop_probability: float = 0.0
    drop_frames: Iterable[int] = ()
    stalls: Iterable[tuple[float, float]] = ()
    disconnects: Iterable[tuple[float, float]] = ()
    frames_dropped: int = field(default=0, init=False)
    frames_corrupted: int = field(default=0, init=False)
    frames_withheld: int = field(default=0, init=False)

    def __post_init__(self) -> None:
        for name in ("corrupt_probability", "drop_probability"):
            p = getattr(self, name)
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {p}")
        if not 1 <= self.corrupt_xor <= 0xFF:
            raise ValueError(f"corrupt_xor must be in [1, 255], got {self.corrupt_xor}")
        self.corrupt_bytes = sorted(set(self.corrupt_bytes))
        if self.corrupt_bytes and self.corrupt_bytes[0] < 0:
            raise ValueError(f"corrupt_bytes must be offsets >= 0, got {self.corrupt_bytes[0]}")
        self.drop_frames = frozenset(self.drop_frames)
        self.stalls = _window_list("stalls", self.stalls)
        self.disconnects = _window_list("disconnects", self.disconnects)
        self._rng = random.Random(self.seed)
        self._emitted = 0  # bytes that reached the wire so far

    def add_stall(self, start_s: float, duration_s: float) -> None:
        self.stalls = _window_list("stalls", [*self.stalls, (start_s, duration_s)])

    def add_disconnect(self, start_s: float, duration_s: float) -> None:
        self.disconnects = _window_list("disconnects", [*self.disconnects, (start_s, duration_s)])

    def link_down(self, t_s: float) -> bool:
        """Whether the port is gone at device time ``t_s``."""
        return _in_windows(self.disconnects, t_s)  # type: ignore[arg-type]

    @property
    def inactive(self) -> bool:
        """No fault configured: frames pass untouched. Read per call, since stalls and
        disconnects may be added while running; a new fault field belongs here."""
        return not (
            self.stalls
            or self.disconnects
            or self.drop_frames
            or self.drop_probability
            or self.corrupt_bytes
            or self.corrupt_probability
        )

    def apply(self, index: int, t_s: float, frame: bytes) -> bytes:
        """The bytes that reach the wire for sample ``index`` at ``t_s`` (b"" if none)."""
        if self.inactive:
            # No fault configured (the usual bench): the frame goes out as it is.
            self._emitted += len(frame)
            return frame
        if _in_windows(self.stalls, t_s) or self.link_down(t_s):  # type: ignore[arg-type]
            self.frames_withheld += 1
            return b""
        if index in self.drop_frames or (self.drop_probability and self._rng.random() < self.drop_probability):
            self.frames_dropped += 1
            return b""
        start, end = self._emitted, self._emitted + len(frame)
        self._emitted = end
        out = None
        positions = self.corrupt_bytes
        i = bisect.bisect_left(positions, start)
        while i < len(positions) and positions[i] < end:
            out = out or bytearray(frame)
            out[positions[i] - start] ^= self.corrupt_xor
            i += 1
        if self.corrupt_probability and self._rng.random() < self.corrupt_probability:
            out = out or bytearray(frame)
            out[self._rng.randrange(len(frame))] ^= 1 << self._rng.randrange(8)
        if out is None:
            return frame
        self.frames_corrupted += 1
        return bytes(out)


# --------------------------------------------------------------------- frame source


class PrmsFrameSource:
    """The device's sampling and framing, without threads, sockets or a clock of its own.

    Sample ``k`` is taken at device time ``k / rate_hz`` seconds; its frame carries
    ``seq = (start_seq + k) mod 2**16`` and ``timestamp_us = clock_offset_us +
    round(k * 1e6 / rate_hz)`` (mod 2**32). The force, N (compression positive), comes
    from ``force_fn(t_s)`` or, without one, from the last :meth:`set_force` value (zero-
    order hold); it is turned into counts with the device's ``gain_n_per_count`` and
    ``offset_n`` (the inverse of the host's calibration) and clipped to the 24-bit ADC
    range, which sets ``PrmsStatus.OVERLOAD``.
    """

    def __init__(
        self,
        rate_hz: float = 2000.0,
        force_fn: ForceFn | None = None,
        *,
        gain_n_per_count: float = 0.01,
        offset_n: float = 0.0,
        faults: PrmsFaults | None = None,
        start_seq: int = 0,
        clock_offset_us: int = 0,
    ) -> None:
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
        if gain_n_per_count == 0:
            raise ValueError("gain_n_per_count must not be 0")
        if not 0 <= start_seq < SEQ_MODULO:
            raise ValueError(f"start_seq must be in [0, 65535], got {start_seq}")
        self.rate_hz = float(rate_hz)
        self.force_fn = force_fn
        self.gain_n_per_count = gain_n_per_count
        self.offset_n = offset_n
        self.faults = faults or PrmsFaults()
        self.start_seq = start_seq
        self.clock_offset_us = clock_offset_us
        self.status = PrmsStatus(0)
        """Bits sent in every frame besides OVERLOAD (set SENSOR_FAULT or TARE_DONE here)."""
        self.frames_made = 0
        self._force_n = 0.0

    @property
    def next_time_s(self) -> float:
        """Device time of the next sample, s."""
        return self.frames_made / self.rate_hz

    def set_force(self, force_n: float) -> None:
        """Push the force, N, held for the next samples (used when there is no force_fn)."""
        self._force_n = float(force_n)

    def counts(self, force_n: float) -> tuple[int, PrmsStatus]:
        """The ADC reading for ``force_n`` and OVERLOAD if it clips."""
        raw = round((force_n - self.offset_n) / self.gain_n_per_count)
        if raw > RAW_MAX or raw < RAW_MIN:
            return (RAW_MAX if raw > 0 else RAW_MIN), PrmsStatus.OVERLOAD
        return raw, _NO_STATUS

    def last_index_until(self, t_s: float) -> int:
        """Index of the last sample whose instant is ≤ ``t_s`` (device time, s)."""
        # The epsilon keeps k / rate_hz == t_s inside despite float rounding.
        return math.floor(t_s * self.rate_hz + 1e-9)

    def frames_until(self, t_s: float) -> bytes:
        """Bytes of every sample not yet taken whose instant is ≤ ``t_s`` (device time, s),
        after faults."""
        last = self.last_index_until(t_s)
        if last < self.frames_made:
            return b""
        rate, force_fn = self.rate_hz, self.force_fn
        if force_fn is None:
            forces = [self._force_n] * (last + 1 - self.frames_made)
        else:
            forces = [force_fn(k / rate) for k in range(self.frames_made, last + 1)]
        return self.frames_of(forces)

    def frames_of(self, forces_n: Sequence[float]) -> bytes:
        """Bytes of the next ``len(forces_n)`` samples, taken with these forces (N), after faults.

        The frame source of :meth:`frames_until` when the forces are already at hand (the
        bench's plant gives them at the sample instants)."""
        k = self.frames_made
        # Two samples per control cycle on the bench: plain ints (an IntFlag ``|`` builds a
        # new member each time), local names, and counts() inline.
        rate, offset, gain = self.rate_hz, self.offset_n, self.gain_n_per_count
        seq0, clock0 = self.start_seq, self.clock_offset_us
        status = int(self.status)
        faults = self.faults
        clean = faults.inactive
        out = []
        # a status that is no byte goes through encode_frame, which says what is wrong with it
        pack = _pack_frame if 0 <= status <= 0xFF else encode_frame
        for force in forces_n:
            raw = _round((force - offset) / gain)
            bits = status
            if raw > RAW_MAX or raw < RAW_MIN:
                raw, bits = (RAW_MAX if raw > 0 else RAW_MIN), status | _OVERLOAD
            seq, stamp = (seq0 + k) % SEQ_MODULO, (clock0 + _round(k * 1e6 / rate)) % TIMESTAMP_MODULO
            frame = pack(seq, stamp, raw, bits)
            out.append(frame if clean else faults.apply(k, k / rate, frame))
            k += 1
        self.frames_made = k
        data = b"".join(out)
        if clean:
            faults._emitted += len(data)  # what apply() counts for the frames it passes
        return data


# ----------------------------------------------------------------------- transports


class _PacedDevice:
    """A thread that runs a frame source against the wall clock and hands bytes to a sink.

    Device time is ``perf_counter() - t0`` from :meth:`start`. The thread sleeps until the
    next sample instant; when it wakes late (GIL, a busy core) it sends every frame that
    came due, each with its own timestamp, so the rate stays exact on average.
    """

    _MAX_SLEEP_S = 0.005  # also bounds how long stop() waits

    def __init__(self, source: PrmsFrameSource) -> None:
        self.source = source
        self.lock = threading.Lock()
        """Held while the clock thread touches the source; take it to change the source or
        its faults from another thread."""
        self.bytes_sent = 0
        self.bytes_unsent = 0  # produced while nobody listened, or beyond the send buffer
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._t0 = 0.0

    def now_s(self) -> float:
        """Device time, s."""
        return time.perf_counter() - self._t0

    def inject_stall(self, duration_s: float) -> None:
        """Silence on the wire from now for ``duration_s``."""
        with self.lock:
            self.source.faults.add_stall(self.now_s(), duration_s)

    def inject_disconnect(self, duration_s: float) -> None:
        """The port disappears from now for ``duration_s``."""
        with self.lock:
            self.source.faults.add_disconnect(self.now_s(), duration_s)

    def start(self) -> _PacedDevice:
        self._open()
        self._t0 = time.perf_counter()
        self._thread = threading.Thread(target=self._run, name=type(self).__name__, daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        self._close()

    def __enter__(self) -> _PacedDevice:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # Driving the transport without the pacing thread (a bench that owns the clock):
    def open_transport(self) -> None:
        """Open the transport (socket or pty) without starting the clock thread."""
        self._open()

    def deliver(self, data: bytes, link_down: bool = False) -> None:
        """Hand ``data`` to the transport now; ``link_down`` as PrmsFaults.link_down says."""
        self._service(link_down, data)

    def close_transport(self) -> None:
        self._close()

    def _run(self) -> None:
        while not self._stop.is_set():
            t = self.now_s()
            with self.lock:
                down = self.source.faults.link_down(t)
                data = self.source.frames_until(t)
                next_t = self.source.next_time_s
            self._service(down, data)
            delay = next_t - self.now_s()
            if delay > 0:
                time.sleep(min(delay, self._MAX_SLEEP_S))

    # Transports implement these three.
    def _open(self) -> None:
        raise NotImplementedError

    def _service(self, link_down: bool, data: bytes) -> None:
        raise NotImplementedError

    def _close(self) -> None:
        raise NotImplementedError


class PrmsTcpDevice(_PacedDevice):
    """The device on a TCP socket at 127.0.0.1, read as ``socket://127.0.0.1:PORT``.

    One client at a time, like a serial port: a new client replaces the old one. During a
    disconnect window the client is dropped and the listening socket closed (connections
    are refused), then the same port listens again. ``max_pending_bytes`` bounds what is
    kept for a client that does not read (beyond it bytes are counted in bytes_unsent).
    """

    def __init__(self, source: PrmsFrameSource, port: int = 0, max_pending_bytes: int = 1 << 16) -> None:
        super().__init__(source)
        self.port = port
        self.max_pending_bytes = max_pending_bytes
        self.clients_accepted = 0
        self._listener: socket.socket | None = None
        self._client: socket.socket | None = None
        self._pending = bytearray()

    @property
    def url(self) -> str:
        return f"socket://{LOOPBACK}:{self.port}"

    def _open(self) -> None:
        self._listen()

    def _listen(self) -> None:
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind((LOOPBACK, self.port))
        s.listen(1)
        s.setblocking(False)
        self.port = s.getsockname()[1]
        self._listener = s

    def _drop_client(self) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None
        self.bytes_unsent += len(self._pending)
        self._pending.clear()

    def _close(self) -> None:
        self._drop_client()
        if self._listener is not None:
            self._listener.close()
            self._listener = None

    def _service(self, link_down: bool, data: bytes) -> None:
        if link_down:
            if self._listener is not None:
                self._close()
            self.bytes_unsent += len(data)
            return
        if self._listener is None:
            self._listen()
        self._accept()
        if self._client is None:
            self.bytes_unsent += len(data)
            return
        self._pending += data
        if len(self._pending) > self.max_pending_bytes:
            excess = len(self._pending) - self.max_pending_bytes
            del self._pending[:excess]  # a serial bridge overruns the same way: oldest first
            self.bytes_unsent += excess
        self._flush()

    def _accept(self) -> None:
        assert self._listener is not None
        try:
            conn, _ = self._listener.accept()
        except (BlockingIOError, InterruptedError):
            pass
        else:
            self._drop_client()
            conn.setblocking(False)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._client = conn
            self.clients_accepted += 1
        if self._client is not None:
            readable, _, _ = select.select([self._client], [], [], 0)
            if readable:
                try:
                    gone = self._client.recv(4096) == b""  # anything the host sends is ignored
                except (BlockingIOError, InterruptedError):
                    gone = False
                except OSError:
                    gone = True
                if gone:
                    self._drop_client()

    def _flush(self) -> None:
        assert self._client is not None
        if not self._pending:
            return
        try:
            sent = self._client.send(self._pending)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:  # the client went away
            self._drop_client()
            return
        self.bytes_sent += sent
        del self._pending[:sent]


class PrmsPtyDevice(_PacedDevice):
    """The device on a pseudo-terminal (POSIX): read :attr:`port` like a serial device.

    The slave side is kept open in raw mode so the line discipline neither echoes nor
    translates bytes. A pty cannot vanish and come back under the same name, so a
    disconnect window behaves like a stall here.
    """

    def __init__(self, source: PrmsFrameSource) -> None:
        super().__init__(source)
        self.port = ""
        self._master = -1
        self._slave = -1

    @property
    def url(self) -> str:
        return self.port

    def _open(self) -> None:
        import tty

        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self.port = os.ttyname(self._slave)

    def _service(self, link_down: bool, data: bytes) -> None:
        if not data:
            return
        try:
            sent = os.write(self._master, data)
        except (BlockingIOError, InterruptedError):
            sent = 0  # nobody reads and the tty queue is full: the bridge overruns
        self.bytes_sent += sent
        self.bytes_unsent += len(data) - sent

    def _close(self) -> None:
        for fd in (self._master, self._slave):
            if fd >= 0:
                os.close(fd)
        self._master = self._slave = -1


def pty_available() -> bool:
    """Whether this OS gives pseudo-terminals (the PrmsPtyDevice transport)."""
    if not hasattr(os, "openpty"):
        return False
    try:
        master, slave = os.openpty()
    except OSError:
        return False
    os.close(master)
    os.close(slave)
    return True


__all__ = [
    "FRAME_LEN",
    "ForceFn",
    "PrmsFaults",
    "PrmsFrameSource",
    "PrmsPtyDevice",
    "PrmsTcpDevice",
    "demo_force_n",
    "pty_available",
]
