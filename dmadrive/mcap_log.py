"""``trial.mcap``: writing it crash-safe, reading it back (whole or truncated), recovering it.

Written with the ``mcap`` package's :class:`mcap.writer.Writer`: chunked (small chunks,
LZ4), indexed, with a summary on a clean close. :meth:`McapLog.flush` closes the chunk in
progress and hands the bytes to the OS; the recorder calls it on a timer, so a process
killed with SIGKILL leaves a file whose every chunk up to the last flush is whole and
readable by a non-seeking (streaming) read, and only the summary is missing.

:func:`read_mcap` reads a file front to back with :class:`mcap.stream_reader.StreamReader`
(no seeking, no summary needed) and stops cleanly at a truncated end;
:func:`recover_mcap` rewrites what it read into a whole file (summary and indexes);
:func:`mcap_arrays` gives each channel's fields as numpy arrays.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

from mcap.records import Channel, Footer, Message, MessageIndex, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from . import __version__
from .channels import ChannelSpec

if TYPE_CHECKING:  # numpy only for mcap_arrays: the recorder's writer processes never import it
    import numpy as np

__all__ = ["McapContent", "McapLog", "RecoverReport", "mcap_arrays", "read_mcap", "recover_mcap"]

PROFILE = ""  # JSON messages: no ROS profile
LIBRARY = f"dmadrive {__version__}"
#: small chunks: a flush closes the chunk anyway; this bounds one chunk of a fast stream
CHUNK_SIZE_BYTES = 64 * 1024
#: a Message record: opcode 0x05, record length, channel id, sequence, log time, publish time (then the data)
_MESSAGE_RECORD = struct.Struct("<BQHIQQ")
_MESSAGE_FIELDS_BYTES = 22


def _chunk_internals(writer: Writer) -> tuple[Any, Any, Any] | None:
    """The writer's statistics, chunk builder and chunk-closing method, or None when this
    ``mcap`` version does not have them as 1.x does (then every message goes through
    :meth:`Writer.add_message`)."""
    try:
        stats = writer._Writer__statistics  # type: ignore[attr-defined]
        chunk = writer._Writer__chunk_builder  # type: ignore[attr-defined]
        finalize = writer._Writer__maybe_finalize_chunk  # type: ignore[attr-defined]
        chunk.record_writer._buffer.tell  # noqa: B018  (present: the chunk is a BytesIO)
        chunk.message_indices.get  # noqa: B018
        stats.channel_message_counts  # noqa: B018
    except AttributeError:
        return None
    if chunk is None:
        return None
    return stats, chunk, finalize


class McapLog:
    """A ``trial.mcap`` being written: one channel per :class:`ChannelSpec`, JSON bodies.

    Not thread-safe: one thread (the recorder's writer process) calls everything.
    """

    def __init__(
        self, path: str | os.PathLike[str], channels: Iterable[ChannelSpec], metadata: dict[str, str] | None = None
    ) -> None:
        self.path = Path(path)
        self._file: IO[bytes] = open(self.path, "wb", buffering=1 << 20)  # noqa: SIM115 (open for the trial; closed in close())
        self._writer = Writer(self._file, chunk_size=CHUNK_SIZE_BYTES, compression=CompressionType.LZ4)
        self._writer.start(profile=PROFILE, library=LIBRARY)
        self._ids: dict[str, int] = {}
        schema_ids: dict[str, int] = {}
        for spec in channels:
            sid = schema_ids.get(spec.schema_name)
            if sid is None:
                sid = self._writer.register_schema(spec.schema_name, "jsonschema", spec.schema_bytes)
                schema_ids[spec.schema_name] = sid
            self._ids[spec.topic] = self._writer.register_channel(spec.topic, "json", sid)
        if metadata:
            self._writer.add_metadata("dmadrive.run", metadata)
        self.messages = 0
        self._closed = False
        self._fast = _chunk_internals(self._writer)
        self.flush()  # header, schemas and channels on disk before the first message

    def write(self, topic: str, log_time_ns: int, publish_time_ns: int, data: bytes, sequence: int = 0) -> None:
        """Add one message (times in ns, >= 0).

        The same bytes, statistics and indexes as :meth:`Writer.add_message` (a test
        compares the files), at about a fifth of its cost: the library builds a
        ``Message`` dataclass and packs its record field by field (about 5 µs a message,
        ten messages a cycle); this packs the record with one precompiled ``struct``.
        """
        fast = self._fast
        channel_id = self._ids[topic]
        if fast is None:
            self._writer.add_message(
                channel_id, log_time=log_time_ns, data=data, publish_time=publish_time_ns, sequence=sequence
            )
            self.messages += 1
            return
        stats, chunk, finalize = fast
        # the file's statistics, as Writer.add_message keeps them
        if stats.message_count == 0 or log_time_ns < stats.message_start_time:
            stats.message_start_time = log_time_ns
        if log_time_ns > stats.message_end_time:
            stats.message_end_time = log_time_ns
        stats.channel_message_counts[channel_id] += 1
        stats.message_count += 1
        # the chunk's time range and message index, as ChunkBuilder.add_message keeps them
        if chunk.num_messages == 0 or log_time_ns < chunk.message_start_time:
            chunk.message_start_time = log_time_ns
        if log_time_ns > chunk.message_end_time:
            chunk.message_end_time = log_time_ns
        index = chunk.message_indices.get(channel_id)
        if index is None:
            index = chunk.message_indices[channel_id] = MessageIndex(channel_id=channel_id, records=[])
        buf = chunk.record_writer._buffer  # replaced by a new BytesIO whenever a chunk closes
        offset = buf.tell()
        index.records.append((log_time_ns, offset))
        chunk.num_messages += 1
        buf.write(
            _MESSAGE_RECORD.pack(
                0x05, _MESSAGE_FIELDS_BYTES + len(data), channel_id, sequence, log_time_ns, publish_time_ns
            )
        )
        buf.write(data)
        if offset + _MESSAGE_RECORD.size + len(data) > CHUNK_SIZE_BYTES:
            finalize()
        self.messages += 1

    def flush(self) -> None:
        """Close the chunk in progress and pass everything to the OS (no fsync)."""
        self._writer.flush()

    def abandon(self) -> None:
        """Flush and close the file without its summary, as a killed process leaves it
        (what :func:`recover_mcap` makes whole); idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.flush()
        finally:
            self._file.close()

    def close(self) -> None:
        """Write the summary and close the file (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
        finally:
            self._file.close()


@dataclass
class McapContent:
    """What a non-seeking read found: schemas, channels and messages in file order.

    ``complete`` is True when the file ended with its footer; otherwise ``error`` says
    where and why reading stopped (what was before it is all here).
    """

    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: list[Message] = field(default_factory=list)
    metadata: list[Any] = field(default_factory=list)
    complete: bool = False
    error: str | None = None

    def topic_counts(self) -> dict[str, int]:
        counts = {c.topic: 0 for c in self.channels.values()}
        for m in self.messages:
            ch = self.channels.get(m.channel_id)
            if ch is not None:
                counts[ch.topic] += 1
        return counts


def read_mcap(path: str | os.PathLike[str]) -> McapContent:
    """Read an MCAP front to back without seeking; a truncated tail ends the read cleanly."""
    from mcap.records import Metadata

    out = McapContent()
    with open(path, "rb") as f:
        reader = StreamReader(f, validate_crcs=True)
        try:
            for record in reader.records:
                if isinstance(record, Schema):
                    out.schemas[record.id] = record
                elif isinstance(record, Channel):
                    out.channels[record.id] = record
                elif isinstance(record, Message):
                    if record.channel_id in out.channels:
                        out.messages.append(record)
                elif isinstance(record, Metadata):
                    out.metadata.append(record)
                elif isinstance(record, Footer):
                    out.complete = True
        except Exception as exc:  # EndOfFile, a half chunk that does not decompress, a bad CRC
            out.error = f"stopped at byte {f.tell()}: {type(exc).__name__}: {exc}".rstrip(": ")
    return out


@dataclass
class RecoverReport:
    """What :func:`recover_mcap` did."""

    path: str
    was_complete: bool
    messages: int
    channels: int
    backup: str | None
    reason: str | None

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def recover_mcap(path: str | os.PathLike[str]) -> RecoverReport:
    """Make a truncated MCAP whole: every message a non-seeking read can get, rewritten with
    summary and indexes. The original is kept beside it as ``<name>.truncated``. A file
    that is already whole is left as it is."""
    path = Path(path)
    content = read_mcap(path)
    if content.complete:
        return RecoverReport(str(path), True, len(content.messages), len(content.channels), None, None)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        w = Writer(f, chunk_size=CHUNK_SIZE_BYTES, compression=CompressionType.LZ4)
        w.start(profile=PROFILE, library=LIBRARY)
        schema_ids: dict[int, int] = {}
        for sid, s in sorted(content.schemas.items()):
            schema_ids[sid] = w.register_schema(s.name, s.encoding, s.data)
        channel_ids: dict[int, int] = {}
        for cid, c in sorted(content.channels.items()):
            channel_ids[cid] = w.register_channel(
                c.topic, c.message_encoding, schema_ids.get(c.schema_id, 0), dict(c.metadata)
            )
        for md in content.metadata:
            w.add_metadata(md.name, dict(md.metadata))
        for m in content.messages:
            w.add_message(
                channel_ids[m.channel_id],
                log_time=m.log_time,
                data=m.data,
                publish_time=m.publish_time,
                sequence=m.sequence,
            )
        w.finish()
    backup = path.with_name(path.name + ".truncated")
    os.replace(path, backup)
    os.replace(tmp, path)
    return RecoverReport(str(path), False, len(content.messages), len(content.channels), str(backup), content.error)


def mcap_arrays(content: McapContent) -> dict[str, dict[str, np.ndarray]]:
    """Each topic's fields as arrays, plus ``log_time_s`` and ``publish_time_s``.

    Numbers (``null`` = NaN) and booleans become float arrays, strings object arrays;
    nested objects (a log's ``timestamp``) are left out.
    """
    import json

    import numpy as np

    rows: dict[str, list[dict[str, Any]]] = {c.topic: [] for c in content.channels.values()}
    times: dict[str, list[tuple[int, int]]] = {c.topic: [] for c in content.channels.values()}
    for m in content.messages:
        topic = content.channels[m.channel_id].topic
        rows[topic].append(json.loads(m.data))
        times[topic].append((m.log_time, m.publish_time))
    out: dict[str, dict[str, np.ndarray]] = {}
    for topic, items in rows.items():
        t = np.array(times[topic], dtype=np.int64).reshape(-1, 2)
        cols: dict[str, np.ndarray] = {"log_time_s": t[:, 0] * 1e-9, "publish_time_s": t[:, 1] * 1e-9}
        keys: list[str] = []
        for item in items:
            for k in item:
                if k not in keys:
                    keys.append(k)
        for k in keys:
            values = [item.get(k) for item in items]
            if any(isinstance(v, dict) for v in values):
                continue
            if any(isinstance(v, str) for v in values):
                cols[k] = np.array(values, dtype=object)
            else:
                cols[k] = np.array([np.nan if v is None else float(v) for v in values], dtype=float)
        out[topic] = cols
    return out
