"""What the trial's recorder sends its writer process: record layouts and framing. Sans-IO.

The cycle's process (:class:`~dmadrive.recording.TrialRecorder`) turns each thing it
records into one flat tuple of plain values (ints, floats, bools, bytes, None: about a
microsecond to pickle, against tens for the driver's dataclasses), gathers them, and sends
a batch as one frame: a 4-byte big-endian length, then ``pickle.dumps(list_of_records)``
(the framing of :meth:`multiprocessing.connection.Connection.send_bytes`, so the writer
reads it with ``recv_bytes``). The writer (:mod:`dmadrive.recording_writer`) formats and
writes them. The first element of each record is its kind:

``CYCLE``  ``(CYCLE, wall_ns, cycle, sun_fb, ring_fb, command, sync_s, feedback_s,
command_s, latency_s, deadline_s, returned_s, events, sun_pos_rad, sun_vel_rad_s,
sun_current_a, ring_pos_rad, ring_vel_rad_s, ring_current_a, tau_sun_nm, tau_ring_nm,
link_angle_rad, link_speed_rad_s, estimate_n)``: ``sun_fb``/``ring_fb`` are None (that
FEEDBACK is missing) or ``(cycle, position_rad, velocity_rad_s, current_a, status,
received_s)``; ``command`` None or ``(cycle, tau_sun_nm, tau_ring_nm, sent_s, sent)``;
``events`` the cycle's event objects (a tuple, nearly always empty); the six measured
values are what the controller used (NaN where it had none). Times in s, torques in N·m.

``FORCE``  ``(FORCE, wall_ns, t_s, timestamp_us, seq, force_n)``: one PRMS sample, ``t_s``
on the cycle's clock, ``timestamp_us`` the device's own.

``FRAME``  ``(FRAME, wall_ns, outgoing, timestamp_s, arbitration_id, is_extended_id,
is_error_frame, is_remote_frame, is_fd, bitrate_switch, error_state_indicator, dlc,
data)``: one frame on the wire, either direction.

``EVENT``  ``(EVENT, wall_ns, kind, data)``: a trial event and its fields.

``CLOSE``  ``(CLOSE,)``: the last record of a trial that ended cleanly; the writer then
finishes ``trial.mcap`` (summary and index). A writer whose input ends without it (the
trial's process was killed) writes everything it received and leaves ``trial.mcap``
without its summary, as a killed trial's: ``dmadrive runs recover`` makes it whole.

``wall_ns`` is the host's wall clock (``time.time_ns()``) when the cycle handed the
record over: the MCAP ``publish_time``.
"""

from __future__ import annotations

import io
import pickle
import struct
from typing import Any

__all__ = ["CLOSE", "CYCLE", "EVENT", "FORCE", "FRAME", "HEADER", "BatchEncoder", "encode_batch"]

CYCLE, FORCE, FRAME, EVENT, CLOSE = range(5)

#: a frame's length prefix, as multiprocessing's Connection.send_bytes writes it
HEADER = struct.Struct("!i")


class BatchEncoder:
    """Frames batches of records: a 4-byte length prefix, then the pickled list of records.

    Pickled without the memo (``Pickler.fast``): a batch is hundreds of small tuples,
    floats and ints, each of which the memo would otherwise enter in a dict and mark with
    a PUT, a good part of the pickling's time. What the writer unpickles is equal record
    for record: nothing in a batch needs its identity kept (an object met twice is written
    twice). One pickler and buffer serve every batch (a batch at a time: the recorder's
    send lock), so a small batch does not pay for setting them up; each ``dump`` is a whole
    pickle of its own. A batch that holds a reference cycle (some event's field), which
    fast mode cannot write, is pickled the ordinary way."""

    def __init__(self) -> None:
        self._buf = io.BytesIO()
        self._new_pickler()

    def _new_pickler(self) -> None:
        self._pickler = pickle.Pickler(self._buf, protocol=pickle.HIGHEST_PROTOCOL)
        self._pickler.fast = True

    def encode(self, records: list[tuple[Any, ...]]) -> bytes:
        """One frame for ``records``."""
        buf = self._buf
        buf.seek(0)
        buf.truncate()
        try:
            self._pickler.dump(records)
        except Exception:  # a reference cycle ("fast mode: can't pickle cyclic objects"), or worse
            self._new_pickler()  # never one left in the middle of a failed dump
            return encode_batch(records)  # the ordinary pickle, or its error for the caller
        payload = buf.getvalue()
        return HEADER.pack(len(payload)) + payload


def encode_batch(records: list[tuple[Any, ...]]) -> bytes:
    """One frame: the length prefix and the pickled list of records (the ordinary pickle,
    with its memo: any records, reference cycles included)."""
    payload = pickle.dumps(records, protocol=pickle.HIGHEST_PROTOCOL)
    return HEADER.pack(len(payload)) + payload
