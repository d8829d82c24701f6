"""The raw CAN frames of a run, in the can-utils ``candump -L`` log format.

One frame a line, as ``candump -L`` writes it (and ``canplayer``/``log2asc`` read it)::

    (1699999999.123456) can0 123#DEADBEEF     standard id (3 hex digits), data
    (1699999999.123456) can0 12345678#        extended id (8 hex digits), no data
    (1699999999.123456) can0 123#R            remote frame, DLC 0
    (1699999999.123456) can0 123#R4           remote frame, DLC 4
    (1699999999.123456) can0 20000004#0004000000000000   error frame: CAN_ERR_FLAG | class
    (1699999999.123456) can0 123##1DEADBEEF   CAN FD, flags nibble (1 = BRS, 2 = ESI)

Timestamps are seconds since the epoch (or since the start of a lockstep run: virtual
time), printed ``%010u.%06u`` like candump, so microseconds survive a round trip.

python-can's ``CanutilsLogWriter`` is not used: it appends `` R``/`` T`` to each line,
drops the error class and the RTR DLC and rewrites timestamps that go backwards, so its
output is not what candump writes; its reader raises on a half-written last line.

:class:`CandumpWriter` is built for the control cycle: :meth:`CandumpWriter.write` only
formats the line and appends it to a list (about 2 µs, see
``scripts/benchmarks/candump.py``); a daemon thread writes the lines out every
``flush_period_s`` (0.1 s), so a killed process loses at most about that much and the
cycle never waits on the disk.
"""

from __future__ import annotations

import os
import threading
from pathlib import Path
from typing import IO

import can

from .errors import DmadriveError

__all__ = [
    "CandumpFormatError",
    "CandumpLog",
    "CandumpWriter",
    "format_candump_fields",
    "format_candump_line",
    "read_candump",
]

_CAN_ERR_FLAG = 0x20000000
_SFF_MASK = 0x7FF
_EFF_MASK = 0x1FFFFFFF
_CANFD_BRS = 0x01
_CANFD_ESI = 0x02


class CandumpFormatError(DmadriveError, ValueError):
    """A candump log line that is not in the ``candump -L`` format (names file and line)."""


def format_candump_line(frame: can.Message, channel: str = "can0") -> str:
    """The ``candump -L`` line of ``frame`` on ``channel``, with its trailing newline.

    The timestamp is ``frame.timestamp`` in seconds (>= 0), rounded to the microsecond.
    """
    return format_candump_fields(
        frame.timestamp,
        frame.arbitration_id,
        frame.is_extended_id,
        frame.is_error_frame,
        frame.is_remote_frame,
        frame.is_fd,
        frame.bitrate_switch,
        frame.error_state_indicator,
        frame.dlc,
        frame.data,
        channel,
    )


def format_candump_fields(
    timestamp_s: float,
    can_id: int,
    extended: bool,
    error: bool,
    remote: bool,
    fd: bool,
    brs: bool,
    esi: bool,
    dlc: int,
    data: bytes | bytearray,
    channel: str = "can0",
) -> str:
    """:func:`format_candump_line` from a frame's fields (what a recorder copied out of a
    ``can.Message`` on the cycle's thread, so a later reuse of the message cannot change
    what is logged)."""
    # Integer microseconds first, so 0.9999996 s prints as 1.000000, not 0.1000000.
    seconds, micros = divmod(round(timestamp_s * 1_000_000), 1_000_000)
    if seconds < 0:
        raise ValueError(f"candump timestamps are >= 0 s, got {timestamp_s!r}")
    if error:
        ident = f"{_CAN_ERR_FLAG | (can_id & _EFF_MASK):08X}"
    elif extended:
        if not 0 <= can_id <= _EFF_MASK:
            raise ValueError(f"extended CAN id 0x{can_id:X} is out of range 0..0x1FFFFFFF")
        ident = f"{can_id:08X}"
    else:
        if not 0 <= can_id <= _SFF_MASK:
            raise ValueError(f"standard CAN id 0x{can_id:X} is out of range 0..0x7FF")
        ident = f"{can_id:03X}"
    if remote and not fd:
        # candump prints a classic RTR's DLC only when it is 1..8.
        payload = f"R{dlc}" if 0 < dlc <= 8 else "R"
    elif fd:
        flags = (_CANFD_BRS if brs else 0) | (_CANFD_ESI if esi else 0)
        payload = f"#{flags:X}{data.hex().upper()}"
    else:
        payload = data.hex().upper()
    return f"({seconds:010d}.{micros:06d}) {channel} {ident}#{payload}\n"


class CandumpWriter:
    """Appends frames to a ``candump -L`` log; cheap enough to call every control cycle.

    ``write`` formats the line in the caller's thread and queues it; a daemon thread
    writes queued lines every ``flush_period_s`` seconds; :meth:`flush` writes them now;
    :meth:`close` writes the rest and closes the file. Every line carries ``channel``
    (the run's bus name), whatever channel python-can put on the message. An I/O error
    in the background thread is raised by the next ``write``, ``flush`` or ``close``.
    """

    def __init__(
        self, path: str | os.PathLike[str], channel: str = "can0", *, flush_period_s: float = 0.1, append: bool = False
    ) -> None:
        if not channel or any(c.isspace() for c in channel):
            raise ValueError(f"candump channel must be a non-empty name without spaces, got {channel!r}")
        if not flush_period_s > 0:
            raise ValueError(f"flush_period_s must be > 0 s, got {flush_period_s!r}")
        self.path = Path(path)
        self.channel = channel
        self.flush_period_s = flush_period_s
        # The writer owns the file for its lifetime; close() (or the context manager) ends it.
        self._file: IO[str] | None = open(  # noqa: SIM115
            self.path, "a" if append else "w", encoding="ascii", newline="\n"
        )
        self._lines: list[str] = []
        self._lines_lock = threading.Lock()  # held only to append or swap the list
        self._io_lock = threading.Lock()  # serialises file writes between flusher and callers
        self._error: BaseException | None = None
        self._frames = 0
        self._stop = threading.Event()
        self._flusher = threading.Thread(target=self._flush_periodically, name=f"candump-{self.path.name}", daemon=True)
        self._flusher.start()

    @property
    def frames_written(self) -> int:
        """Frames accepted by :meth:`write` so far (queued or on disk)."""
        return self._frames

    def write(self, frame: can.Message) -> None:
        """Queue one frame (raises ValueError for a frame candump cannot print)."""
        if self._error is not None:
            self._raise_error()
        if self._file is None:
            raise ValueError(f"candump log {self.path} is closed")
        line = format_candump_line(frame, self.channel)
        with self._lines_lock:
            self._lines.append(line)
        self._frames += 1

    def flush(self) -> None:
        """Write every queued line to the file and the OS now."""
        if self._error is not None:
            self._raise_error()
        self._write_out()

    def close(self) -> None:
        """Flush, stop the background thread and close the file (idempotent)."""
        self._stop.set()
        if self._flusher.is_alive() and self._flusher is not threading.current_thread():
            self._flusher.join()
        try:
            if self._error is None:
                self._write_out()
        finally:
            with self._io_lock:
                if self._file is not None:
                    self._file.close()
                    self._file = None
        if self._error is not None:
            self._raise_error()

    def __enter__(self) -> CandumpWriter:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def _write_out(self) -> None:
        with self._io_lock:
            with self._lines_lock:
                lines, self._lines = self._lines, []
            if lines and self._file is not None:
                self._file.write("".join(lines))
                self._file.flush()

    def _flush_periodically(self) -> None:
        while not self._stop.wait(self.flush_period_s):
            try:
                self._write_out()
            except BaseException as exc:  # surfaced to the caller on its next call
                self._error = exc
                return

    def _raise_error(self) -> None:
        error = self._error
        raise OSError(f"candump log {self.path}: writing failed: {error}") from error


class CandumpLog(list[can.Message]):
    """The frames of a candump log, plus ``truncated_lines``: 1 if the file ended in a
    half-written line (dropped: it might parse as a shorter, wrong frame), else 0."""

    truncated_lines: int = 0


def read_candump(path: str | os.PathLike[str]) -> CandumpLog:
    """Read a ``candump -L`` log (also accepts python-can's trailing `` R``/`` T``).

    A last line without its newline is what a killed writer leaves: it is counted in
    :attr:`CandumpLog.truncated_lines` and dropped. Any other bad line raises
    :class:`CandumpFormatError` naming the file and line number.
    """
    path = Path(path)
    text = path.read_text(encoding="ascii", errors="replace")
    lines = text.split("\n")
    frames = CandumpLog()
    # split() leaves "" after a final newline; anything else there lacked its newline.
    if lines[-1].strip():
        frames.truncated_lines = 1
    for number, line in enumerate(lines[:-1], start=1):
        if not line.strip():
            continue
        try:
            frames.append(_parse_line(line))
        except ValueError as exc:
            raise CandumpFormatError(f"{path}:{number}: {exc}: {line[:80]!r}") from None
    return frames


def _parse_line(line: str) -> can.Message:
    fields = line.split()
    if len(fields) == 4 and fields[3] in ("R", "T", "r", "t"):
        is_rx = fields[3] in ("R", "r")
        fields = fields[:3]
    else:
        is_rx = True
    if len(fields) != 3:
        raise ValueError("expected '(SECONDS.MICROS) CHANNEL ID#DATA'")
    stamp, channel, frame_text = fields
    if not (stamp.startswith("(") and stamp.endswith(")")):
        raise ValueError("timestamp must be in parentheses")
    seconds_text, dot, micros_text = stamp[1:-1].partition(".")
    if not (seconds_text.isdigit() and (not dot or micros_text.isdigit())):
        raise ValueError(f"timestamp {stamp} is not SECONDS.MICROS")
    # Integer parts, so the float is the nearest to SECONDS + MICROS/1e6 (no float sum).
    micros = int(micros_text.ljust(6, "0")[:6]) if dot else 0
    timestamp = (int(seconds_text) * 1_000_000 + micros) / 1_000_000
    ident, hash_, payload = frame_text.partition("#")
    if not hash_ or len(ident) not in (3, 8):
        raise ValueError("frame must be III#... (3 hex digits) or IIIIIIII#... (8)")
    can_id = int(ident, 16)
    extended = len(ident) == 8
    is_error = extended and bool(can_id & _CAN_ERR_FLAG)
    is_fd = payload.startswith("#")
    remote = False
    dlc = None
    flags = 0
    if is_fd:
        if len(payload) < 2:
            raise ValueError("CAN FD frame lacks its flags nibble")
        flags = int(payload[1], 16)
        data = bytes.fromhex(payload[2:])
    elif payload[:1] in ("R", "r"):
        remote = True
        dlc = int(payload[1:] or "0")
        if not 0 <= dlc <= 8:
            raise ValueError(f"remote frame DLC {dlc} is not 0..8")
        data = b""
    else:
        if len(payload) % 2:
            raise ValueError("odd number of hex digits in data")
        data = bytes.fromhex(payload)
        if len(data) > 8:
            raise ValueError(f"{len(data)} data bytes in a classic CAN frame")
    return can.Message(
        timestamp=timestamp,
        arbitration_id=can_id & _EFF_MASK,
        # python-can's socketcan interface leaves error frames without the EFF flag.
        is_extended_id=extended and not is_error,
        is_remote_frame=remote,
        is_error_frame=is_error,
        is_fd=is_fd,
        bitrate_switch=bool(flags & _CANFD_BRS),
        error_state_indicator=bool(flags & _CANFD_ESI),
        dlc=dlc if dlc is not None else len(data),
        data=data,
        channel=channel,
        is_rx=is_rx,
    )
