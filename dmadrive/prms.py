"""The PRMS force stream: a sans-IO frame parser and an asyncio reader over any byte stream.

Frame layout: ``firmware_proto/PRMS.md`` (constants in :mod:`firmware_proto.prms_format`).

:class:`PrmsParser` takes bytes and returns events, with no I/O and no clock: samples
(:class:`PrmsSample`) and typed anomalies (:class:`CrcError`, :class:`Gap`, :class:`Resync`,
:class:`SequenceReset`). It never raises on input and never loses a valid frame that
follows garbage: a candidate frame whose CRC fails is retried from its second byte.

:class:`PrmsReader` runs a parser over an ``asyncio.StreamReader`` obtained from an async
*connect* factory, so it works on a serial port (:func:`open_prms_reader`, any pyserial
URL), a TCP socket or a stream that a lockstep simulation fills with ``feed_data()``.
It adds the I/O events :class:`Stall`, :class:`Disconnected` and :class:`Reconnected`
and counts everything in :class:`PrmsStats`. Nothing it reads is dropped silently: every
byte ends up in a sample or in ``stats.skipped_bytes``.

Sign convention: force is positive when the target is pushed (compression of the PRMS
spring), in newtons, after calibration ``force_n = gain * raw + offset - tare``.
"""

from __future__ import annotations

import asyncio
import binascii
import collections
import operator
import time
from collections.abc import AsyncIterator, Awaitable, Callable, Iterable
from dataclasses import asdict, dataclass, replace
from typing import TYPE_CHECKING, NamedTuple

from firmware_proto.prms_format import (
    CRC_INIT,
    CRC_LEN,
    FRAME_LEN,
    FRAME_STRUCT,
    SEQ_MODULO,
    SYNC,
    TIMESTAMP_MODULO,
    PrmsStatus,
    encode_frame,
)

from .errors import DmadriveError, UserError

if TYPE_CHECKING:
    from .config import PrmsConfig

__all__ = [
    "Calibration",
    "CrcError",
    "Disconnected",
    "Gap",
    "PrmsEvent",
    "PrmsParser",
    "PrmsReader",
    "PrmsSample",
    "PrmsStats",
    "PrmsStatus",
    "Reconnected",
    "Resync",
    "SequenceReset",
    "Stall",
    "encode_frame",
    "open_prms_reader",
    "reader_from_config",
]

# ---------------------------------------------------------------------------- events


class PrmsSample(NamedTuple):
    """One force sample (a NamedTuple: immutable, and built 2000 times a second, where a
    frozen dataclass's construction alone would cost a third of the parser's time).

    ``timestamp_us``: device clock at the sample instant, µs, as sent (wraps at 2**32).
    ``seq``: the frame's 16-bit sequence counter. ``force_n``: calibrated force, N.
    ``raw``: load-cell counts as sent. ``status``: :class:`PrmsStatus` bits.
    """

    timestamp_us: int
    seq: int
    force_n: float
    raw: int
    status: int


@dataclass(frozen=True, slots=True)
class CrcError:
    """A run of bytes that starts with the sync word but whose CRC does not match.

    ``frame`` holds those bytes. A flipped bit in a frame shows as one of these (plus a
    :class:`Gap` of 1 when the next frame arrives); a sync pattern inside garbage can too.
    """

    frame: bytes


@dataclass(frozen=True, slots=True)
class Gap:
    """``missing`` samples never arrived: the sequence counter jumped by ``missing + 1``.

    Emitted just before the first sample after the gap.
    """

    missing: int


@dataclass(frozen=True, slots=True)
class Resync:
    """The parser lost frame alignment and found it again at the next valid frame.

    ``skipped_bytes``: bytes discarded since the previous valid frame (garbage, partial
    frames, frames that failed their CRC). Emitted just before that valid frame.
    """

    skipped_bytes: int


@dataclass(frozen=True, slots=True)
class SequenceReset:
    """The counter went backwards or repeated (device restart): no gap can be computed."""

    previous_seq: int
    seq: int


@dataclass(frozen=True, slots=True)
class Stall:
    """No byte arrived for ``silent_s`` seconds (once per silence; the reader keeps waiting)."""

    silent_s: float


@dataclass(frozen=True, slots=True)
class Disconnected:
    """The stream ended or failed. ``discarded_bytes``: a partial frame that died with it."""

    reason: str
    discarded_bytes: int


@dataclass(frozen=True, slots=True)
class Reconnected:
    """The stream is back after ``attempts`` connection attempts and ``down_s`` seconds."""

    attempts: int
    down_s: float


PrmsEvent = PrmsSample | CrcError | Gap | Resync | SequenceReset | Stall | Disconnected | Reconnected


# ---------------------------------------------------------------------- calibration


@dataclass(frozen=True, slots=True)
class Calibration:
    """``force_n = gain_n_per_count * raw + offset_n - tare_n``."""

    gain_n_per_count: float = 0.01
    offset_n: float = 0.0
    tare_n: float = 0.0

    def force_n(self, raw: int) -> float:
        return self.gain_n_per_count * raw + self.offset_n - self.tare_n

    def tared(self, raws: Iterable[int]) -> Calibration:
        """The calibration under which the mean of ``raws`` reads 0 N."""
        values = list(raws)
        if not values:
            raise DmadriveError("cannot tare the PRMS force: no sample received yet")
        mean_raw = sum(values) / len(values)
        return replace(self, tare_n=self.gain_n_per_count * mean_raw + self.offset_n)

    @classmethod
    def from_config(cls, prms: PrmsConfig) -> Calibration:
        return cls(prms.gain_n_per_count, prms.offset_n, prms.tare_n)


# ----------------------------------------------------------------------------- stats


@dataclass(slots=True)
class PrmsStats:
    """Counters of one stream. ``lost`` = samples missing according to the counter."""

    samples: int = 0
    lost: int = 0
    crc_errors: int = 0
    gaps: int = 0
    resyncs: int = 0
    skipped_bytes: int = 0
    sequence_resets: int = 0
    bytes_read: int = 0
    stalls: int = 0
    disconnects: int = 0
    reconnects: int = 0
    connect_failures: int = 0

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


# ---------------------------------------------------------------------------- parser

_S0, _S1 = SYNC[0], SYNC[1]
_BODY_LEN = FRAME_LEN - CRC_LEN
_HALF_SEQ = SEQ_MODULO // 2
_HALF_TS = TIMESTAMP_MODULO // 2


class PrmsParser:
    """Bytes in, events out. No I/O, no clock; never raises on input.

    Guarantee: it reports exactly the valid frames of the stream (a sync word, then 13
    bytes whose CRC matches), each once, in stream order, however the stream is cut into
    chunks. So every real frame comes through whatever garbage lies between frames. A frame
    that garbage forms by itself is valid too and is reported; so is each of two valid
    frames that overlap (one of them is debris that passed the CRC by accident, with odds
    of 2**-16 for random bytes; the sequence counter then shows a jump). A candidate
    whose CRC fails is retried from its second byte, and a sync pattern inside a valid
    frame is examined too, so no valid frame is ever jumped over.
    """

    def __init__(self, calibration: Calibration | None = None, stats: PrmsStats | None = None) -> None:
        self.calibration = calibration or Calibration()
        self.stats = stats if stats is not None else PrmsStats()
        self._buf = bytearray()
        self._base = 0  # absolute stream offset of _buf[0]
        self._expect: int | None = 0  # absolute offset where the next frame should start
        self._covered = 0  # absolute offset up to which bytes belong to a reported frame
        self._skipped_since_frame = 0
        self._last_seq: int | None = None
        self._last_ts = 0
        self._period_us: int | None = None  # learnt from the first consecutive pair; resolves long gaps

    @property
    def calibration(self) -> Calibration:
        return self._calibration

    @calibration.setter
    def calibration(self, cal: Calibration) -> None:
        self._calibration = cal
        # Precomputed so the hot loop does one multiply-add per sample.
        self._gain = cal.gain_n_per_count
        self._bias = cal.offset_n - cal.tare_n

    @property
    def pending_bytes(self) -> int:
        """Bytes held back because they may start a frame (not counting those that belong
        to a frame already reported)."""
        return len(self._buf) - max(0, min(len(self._buf), self._covered - self._base))

    def reset_sequence(self) -> None:
        """Forget the last sequence number (the next sample reports no gap)."""
        self._last_seq = None
        self._period_us = None

    def discard_pending(self) -> int:
        """Drop the held-back bytes (the stream they belonged to ended); counted as skipped."""
        n = self.pending_bytes
        self.stats.skipped_bytes += n
        # Reported by the caller (Disconnected), not again by the next Resync.
        self._skipped_since_frame = 0
        self._base += len(self._buf)
        self._buf.clear()
        self._expect = None
        return n

    def feed(self, data: bytes | bytearray | memoryview) -> list[PrmsEvent]:
        """Parse ``data`` (any length, cut anywhere) and return the events it completes."""
        if not self._buf and not self._skipped_since_frame and type(data) is bytes:
            quick = self._feed_whole_frames(data)
            if quick is not None:
                return quick
        buf = self._buf
        buf += data
        stats = self.stats
        stats.bytes_read += len(data)
        events: list[PrmsEvent] = []
        append = events.append
        n = len(buf)
        pos = 0
        base = self._base
        unpack_from = FRAME_STRUCT.unpack_from
        crc_hqx = binascii.crc_hqx
        find = buf.find
        gain, bias = self._gain, self._bias
        new_sample = tuple.__new__  # skips the NamedTuple's Python-level __new__
        last = self._last_seq
        count = 0
        # The hot path keeps the sequence state in locals; the rare paths (garbage, CRC
        # failures, jumps) go through methods and re-read it.
        while True:
            # Fast path: a frame starts right here (the normal case in a clean stream).
            if not (n - pos >= FRAME_LEN and buf[pos] == _S0 and buf[pos + 1] == _S1):
                idx = find(SYNC, pos)
                if idx < 0:
                    # Keep a trailing first sync byte: its partner may come in the next chunk.
                    keep = 1 if n > pos and buf[n - 1] == _S0 else 0
                    self._skip(base + pos, base + n - keep)
                    pos = n - keep
                    break
                if idx > pos:
                    self._skip(base + pos, base + idx)
                    pos = idx
                if n - pos < FRAME_LEN:
                    break
            _, seq, ts, raw, status, crc = unpack_from(buf, pos)
            if crc_hqx(buf[pos : pos + _BODY_LEN], CRC_INIT) != crc:
                self._bad_crc(base + pos, buf, pos, events)
                # Retry from the next byte: this may have been a false sync in garbage that
                # overlaps a real frame, which must not be lost.
                pos += 1
                continue
            here = base + pos
            if self._skipped_since_frame:
                if self._expect != here:
                    stats.resyncs += 1
                    append(Resync(self._skipped_since_frame))
                self._skipped_since_frame = 0
            self._expect = self._covered = here + FRAME_LEN
            if last is not None and seq != (last + 1) & 0xFFFF:
                self._sequence_jump(last, seq, ts, events)
            elif self._period_us is None and last is not None:
                self._period_us = (ts - self._last_ts) % TIMESTAMP_MODULO
            last = seq
            self._last_ts = ts
            count += 1
            append(new_sample(PrmsSample, (ts, seq, gain * raw + bias, raw, status)))
            # A sync pattern inside this frame may start another valid frame (debris of a
            # frame cut short, completed by accident, or the real frame that follows it):
            # look there before moving on, so no valid frame is ever jumped over.
            inner = find(SYNC, pos + 1, pos + FRAME_LEN + 1)
            if inner >= 0:
                pos = inner
            else:
                pos += FRAME_LEN
                if pos == n and buf[pos - 1] == _S0:
                    # The frame's last byte may be the first of a frame that shares it, and
                    # the byte that decides it has not come yet: keep it (it is covered, so
                    # never counted as skipped), or a cut right here would lose that frame.
                    pos -= 1
        self._last_seq = last
        stats.samples += count
        if pos:
            del buf[:pos]
            self._base = base + pos
        return events

    def _feed_whole_frames(self, data: bytes) -> list[PrmsEvent] | None:
        """:meth:`feed` for the usual chunk, when nothing is held back: whole valid frames
        back to back and no sync pattern anywhere else (so no frame can hide inside
        another), not ending in a first sync byte. The same events and state as the byte
        scan, which this skips (at 2 kHz, a chunk or two per millisecond); None, with
        nothing changed, for any other chunk."""
        n = len(data)
        k, rest = divmod(n, FRAME_LEN)
        # The two sync bytes differ, so occurrences cannot overlap and count() sees them all:
        # k of them, and one at each frame start (checked below), means none elsewhere.
        if rest or not k or data[-1] == _S0 or data.count(SYNC) != k:
            return None
        frames = list(FRAME_STRUCT.iter_unpack(data))
        crc_hqx = binascii.crc_hqx
        pos = 0
        for frame in frames:
            if frame[0] != SYNC or crc_hqx(data[pos : pos + _BODY_LEN], CRC_INIT) != frame[5]:
                return None
            pos += FRAME_LEN
        events: list[PrmsEvent] = []
        append = events.append
        gain, bias = self._gain, self._bias
        new_sample = tuple.__new__
        last = self._last_seq
        for _, seq, ts, raw, status, _ in frames:
            # the byte scan's sequence bookkeeping, frame by frame
            if last is not None and seq != (last + 1) & 0xFFFF:
                self._sequence_jump(last, seq, ts, events)
            elif self._period_us is None and last is not None:
                self._period_us = (ts - self._last_ts) % TIMESTAMP_MODULO
            last = seq
            self._last_ts = ts
            append(new_sample(PrmsSample, (ts, seq, gain * raw + bias, raw, status)))
        self._last_seq = last
        end = self._base + n
        self._expect = self._covered = self._base = end
        stats = self.stats
        stats.bytes_read += n
        stats.samples += k
        return events

    def _bad_crc(self, here: int, buf: bytearray, pos: int, events: list[PrmsEvent]) -> None:
        if here < self._covered:
            return  # a sync pattern inside a reported frame's payload, nothing more
        self.stats.crc_errors += 1
        events.append(CrcError(bytes(buf[pos : pos + FRAME_LEN])))
        if self._expect == here:
            # Probably a frame damaged in its place: the next one follows it.
            self._expect = here + FRAME_LEN
        self._skip(here, here + 1)

    def _skip(self, start: int, end: int) -> None:
        """Count the absolute byte range [start, end) as skipped, less what a reported
        frame already covers."""
        count = end - max(start, self._covered)
        if count > 0:
            self.stats.skipped_bytes += count
            self._skipped_since_frame += count

    def _sequence_jump(self, last: int, seq: int, ts: int, events: list[PrmsEvent]) -> None:
        delta = (seq - last) % SEQ_MODULO  # forward distance modulo the counter
        dt_us = (ts - self._last_ts) % TIMESTAMP_MODULO
        if self._period_us and dt_us < _HALF_TS:
            # The device clock tells how far we really went, so a gap longer than the
            # counter's range (a long disconnect) is still counted right.
            steps = round(dt_us / self._period_us)
            delta += SEQ_MODULO * round((steps - delta) / SEQ_MODULO)
        elif delta >= _HALF_SEQ or dt_us >= _HALF_TS:
            delta = 0
        if delta <= 0 or dt_us >= _HALF_TS:
            self.stats.sequence_resets += 1
            events.append(SequenceReset(last, seq))
            self._period_us = None
            return
        missing = delta - 1
        self.stats.gaps += 1
        self.stats.lost += missing
        events.append(Gap(missing))


# ---------------------------------------------------------------------------- reader

StreamPair = tuple[asyncio.StreamReader, asyncio.StreamWriter]
ConnectFactory = Callable[[], Awaitable[asyncio.StreamReader | StreamPair]]
"""An async callable that opens the stream: returns a StreamReader or a (reader, writer)."""

_RECENT_FOR_TARE = 20  # 10 ms at 2 kHz: averages the load-cell noise for tare()

_RAW_OF = operator.attrgetter("raw")  # a PrmsSample's load-cell counts

# what PrmsReader._iterate yields: every event, the samples, or the samples chunk by chunk
_EVENTS, _SAMPLES, _BATCHES = 0, 1, 2


class PrmsReader:
    """Async iterator of PRMS events over a stream opened by ``connect``.

    ``async for event in reader`` yields every event (samples and anomalies);
    :meth:`samples` yields only the samples (the rest is still counted in :attr:`stats`).

    ``stall_timeout_s``: a silence this long yields one :class:`Stall`; ``None`` disables
    stall detection (a lockstep simulation, where wall-clock silence means nothing).
    ``reconnect``: after the stream ends or fails, yield :class:`Disconnected`, call
    ``connect`` again with exponential back-off from ``backoff_initial_s`` to
    ``backoff_max_s`` and yield :class:`Reconnected`; with ``False`` the iteration ends
    after :class:`Disconnected`. The first connection's failure raises :class:`UserError`.
    The sequence counter is followed across a reconnection, so samples the device produced
    while the link was down show as a :class:`Gap`.
    """

    def __init__(
        self,
        connect: ConnectFactory,
        *,
        calibration: Calibration | None = None,
        stall_timeout_s: float | None = 0.05,
        reconnect: bool = True,
        backoff_initial_s: float = 0.05,
        backoff_max_s: float = 2.0,
        read_size: int = 4096,
        connect_timeout_s: float = 5.0,
        name: str = "PRMS stream",
    ) -> None:
        if stall_timeout_s is not None and not stall_timeout_s > 0:
            raise ValueError(f"stall_timeout_s must be > 0 or None, got {stall_timeout_s}")
        if not 0 < backoff_initial_s <= backoff_max_s:
            raise ValueError(
                f"need 0 < backoff_initial_s <= backoff_max_s, got {backoff_initial_s} and {backoff_max_s}"
            )
        self._connect = connect
        self.stats = PrmsStats()
        self.parser = PrmsParser(calibration, self.stats)
        self.stall_timeout_s = stall_timeout_s
        self.reconnect = reconnect
        self.backoff_initial_s = backoff_initial_s
        self.backoff_max_s = backoff_max_s
        self.read_size = read_size
        self.connect_timeout_s = connect_timeout_s
        self.name = name
        self._stalled = False
        self._stream: asyncio.StreamReader | None = None
        self._writer: asyncio.StreamWriter | None = None
        self._closed = False
        self._recent_raw: collections.deque[int] = collections.deque(maxlen=_RECENT_FOR_TARE)

    @classmethod
    def from_stream(cls, stream: asyncio.StreamReader, **kwargs: object) -> PrmsReader:
        """A reader over one existing stream (no reconnection; EOF ends the iteration)."""
        kwargs.setdefault("reconnect", False)
        used = False

        async def connect() -> asyncio.StreamReader:
            nonlocal used
            if used:
                raise ConnectionError("the stream was given once and has ended")
            used = True
            return stream

        return cls(connect, **kwargs)  # type: ignore[arg-type]

    @property
    def calibration(self) -> Calibration:
        return self.parser.calibration

    @calibration.setter
    def calibration(self, cal: Calibration) -> None:
        self.parser.calibration = cal

    def tare(self) -> float:
        """Make the current force read zero (mean of the last few samples); returns tare_n, N."""
        self.parser.calibration = self.parser.calibration.tared(self._recent_raw)
        return self.parser.calibration.tare_n

    async def open(self) -> None:
        """Connect now (iteration connects lazily). Raises UserError if that fails."""
        if self._stream is None:
            try:
                await self._open_once()
            except (TimeoutError, OSError) as exc:
                raise UserError(f"{self.name}: cannot open: {exc}") from None

    async def close(self) -> None:
        """Stop the iteration and close the stream. A read pending on a stream that has
        no writer (one given to :meth:`from_stream`) wakes at its next data or EOF; cancel
        the iterating task to stop at once."""
        self._closed = True
        await self._drop_stream()

    async def __aenter__(self) -> PrmsReader:
        await self.open()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    def __aiter__(self) -> AsyncIterator[PrmsEvent]:
        return self.events()

    def samples(self) -> AsyncIterator[PrmsSample]:
        """Only the samples; anomalies are counted in :attr:`stats` and not yielded."""
        return self._iterate(_SAMPLES)  # type: ignore[return-value]

    def events(self) -> AsyncIterator[PrmsEvent]:
        """Every event, in stream order, until :meth:`close` or a final disconnect."""
        return self._iterate(_EVENTS)  # type: ignore[return-value]

    def sample_batches(self) -> AsyncIterator[list[PrmsSample]]:
        """The samples as :meth:`samples` gives them, one list per chunk read (never an
        empty one); anomalies are counted in :attr:`stats` and not yielded.

        For a consumer that handles every sample the same way (a trace, a recorder): one
        resumption per chunk instead of one per sample (2 kHz). A :meth:`tare` takes
        effect from the next list on."""
        return self._iterate(_BATCHES)  # type: ignore[return-value]

    def feed_samples(self, data: bytes) -> list[PrmsSample]:
        """Parse ``data`` now and return its samples (anomalies counted in :attr:`stats`), for
        a source that pushes its bytes instead of being read: the lockstep bench hands them
        over as its virtual time passes (see :meth:`dmadrive.backend.Backend.push_force`).
        Exactly what :meth:`sample_batches` yields for that chunk; not while iterating."""
        parser = self.parser
        samples_before = parser.stats.samples
        events = parser.feed(data)
        # The usual chunk holds samples only (stats.samples counts each one the parser
        # emits): then the events are the batch, without a pass that keeps them all.
        if parser.stats.samples - samples_before == len(events):
            batch = events
        else:
            batch = [e for e in events if type(e) is PrmsSample]
        if batch:
            self._recent_raw.extend(map(_RAW_OF, batch))  # (C-level, no comprehension frame)
        return batch  # type: ignore[return-value]

    async def _iterate(self, what: int) -> AsyncIterator[PrmsEvent | list[PrmsSample]]:
        # One loop for the three views (events, samples, batches), so that each is a
        # single async generator: a sample handed through two of them cost twice the
        # resumptions, at 2 kHz.
        await self.open()
        recent = self._recent_raw
        everything = what == _EVENTS
        while not self._closed:
            try:
                stream = self._stream
                data: bytes | None
                if self.stall_timeout_s is None and stream is not None:
                    data = await stream.read(self.read_size)  # _read without stall detection, inline
                else:
                    data = await self._read()
            except (OSError, asyncio.IncompleteReadError) as exc:
                data, reason = b"", f"{type(exc).__name__}: {exc}"
            else:
                reason = "end of stream"
            if data is None:  # a stall: reported once, then keep waiting
                if everything:
                    yield Stall(self.stall_timeout_s or 0.0)
                continue
            if data:
                parser = self.parser
                if what == _BATCHES:
                    batch = self.feed_samples(data)
                    if batch:
                        yield batch
                    continue
                cal = parser.calibration
                for event in parser.feed(data):
                    if type(event) is PrmsSample:
                        recent.append(event.raw)
                        if parser.calibration is not cal:
                            # tare() (or a new calibration) while this chunk was being
                            # yielded: it applies to every sample yielded after it.
                            event = event._replace(force_n=parser.calibration.force_n(event.raw))
                    elif not everything:
                        continue
                    yield event
                continue
            if self._closed:
                return
            await self._drop_stream()
            self.stats.disconnects += 1
            disconnected = Disconnected(reason, self.parser.discard_pending())
            if everything:
                yield disconnected
            if not self.reconnect:
                return
            reconnected = await self._reconnect()
            if reconnected is None:
                return
            if everything:
                yield reconnected

    # -- internals

    async def _open_once(self) -> None:
        async with asyncio.timeout(self.connect_timeout_s):
            opened = await self._connect()
        if isinstance(opened, tuple):
            self._stream, self._writer = opened
        else:
            self._stream, self._writer = opened, None
        self._stalled = False

    async def _read(self) -> bytes | None:
        """Next chunk; b"" at end of stream; None once when a stall begins."""
        assert self._stream is not None
        if self.stall_timeout_s is None or self._stalled:
            data = await self._stream.read(self.read_size)
        else:
            try:
                # Cancelling StreamReader.read while it waits loses no byte. asyncio.timeout,
                # not wait_for: on 3.11 wait_for can swallow an outer cancellation that
                # races with the read completing, and the caller's own timeout then never fires.
                async with asyncio.timeout(self.stall_timeout_s):
                    data = await self._stream.read(self.read_size)
            except TimeoutError:
                if self._closed:
                    return b""
                self._stalled = True
                self.stats.stalls += 1
                return None
        if self._stalled and data:
            self._stalled = False
        return data

    async def _drop_stream(self) -> None:
        writer, self._writer, self._stream = self._writer, None, None
        if writer is not None:
            writer.close()
            try:
                await writer.wait_closed()
            except (OSError, asyncio.CancelledError, RuntimeError):
                pass  # the link is already gone; nothing left to flush

    async def _reconnect(self) -> Reconnected | None:
        down_since = time.monotonic()
        delay = self.backoff_initial_s
        attempts = 0
        while not self._closed:
            attempts += 1
            try:
                await self._open_once()
            except (TimeoutError, OSError):
                self.stats.connect_failures += 1
                await asyncio.sleep(delay)
                delay = min(delay * 2, self.backoff_max_s)
                continue
            self.stats.reconnects += 1
            return Reconnected(attempts, time.monotonic() - down_since)
        return None


def open_prms_reader(url: str, baudrate: int = 921_600, **kwargs: object) -> PrmsReader:
    """A :class:`PrmsReader` on any pyserial URL (device path, ``socket://``, ``rfc2217://``).

    ``kwargs`` go to :class:`PrmsReader` (calibration, stall_timeout_s, reconnect, ...).
    """
    import serial_asyncio_fast  # the serial layer is only needed by this entry point

    async def connect() -> StreamPair:
        return await serial_asyncio_fast.open_serial_connection(url=url, baudrate=baudrate)

    kwargs.setdefault("name", f"PRMS port {url}")
    return PrmsReader(connect, **kwargs)  # type: ignore[arg-type]


def reader_from_config(prms: PrmsConfig, url: str | None = None, **kwargs: object) -> PrmsReader:
    """A reader configured from ``[prms]`` (calibration, baud rate, stall, back-off);
    ``url`` overrides ``prms.url`` and ``kwargs`` override the rest."""
    kwargs.setdefault("calibration", Calibration.from_config(prms))
    kwargs.setdefault("stall_timeout_s", prms.stall_timeout_s)
    kwargs.setdefault("backoff_initial_s", prms.backoff_initial_s)
    kwargs.setdefault("backoff_max_s", prms.backoff_max_s)
    return open_prms_reader(url or prms.url, prms.baudrate, **kwargs)
