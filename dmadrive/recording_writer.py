"""The recorder's writer process: formats the trial's records and writes the run folder.

It runs in a process of its own (started by :class:`~dmadrive.recording.TrialRecorder`
from a ``forkserver``), so that formatting and file writing take neither the cycle's core
nor its interpreter lock. It reads batches of records (:mod:`dmadrive.recording_wire`)
from its input pipe and writes

    cycles.csv, force.csv   the CSV streams (their headers are written by the recorder)
    can.log                 every frame in ``candump -L`` form, both directions, error frames
    events.jsonl            the trial's events, and each cycle's typed events
    trial.mcap              all of it as typed channels (see :mod:`dmadrive.channels`)

flushing every file at least every ``flush_period_s / 2`` while data comes, so that a
reader (or a kill) finds the streams at most about a flush period behind the cycle.

Its life follows its input, never a signal: it ignores SIGINT, SIGTERM and SIGHUP and
leaves the trial's session (a Ctrl-C or a supervisor's signal to the trial's process
group would otherwise stop it before it flushed). A ``CLOSE`` record ends a clean trial:
``trial.mcap`` gets its summary. The end of input without ``CLOSE`` means the trial's
process died (SIGKILL, a crash): everything received is written and flushed, the MCAP
is left without its summary (as a killed trial's, for ``dmadrive runs recover``), and the
process exits. Either way it then reports its counts on its back channel.

A failure to write (a full disk) stops the writing, never the reading: the error goes
back to the trial at once, and the rest of the input is read and dropped, so the trial's
pipe never fills because of it.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import logging
import os
import pickle
import signal
import time
from pathlib import Path
from typing import IO, Any

from .channels import CHANNELS, LOG_LEVEL, encode, finite
from .mcap_log import McapLog
from .recording_wire import CLOSE, CYCLE, FORCE, FRAME

log = logging.getLogger(__name__)

__all__ = ["RunWriter", "main"]

#: file buffers big enough for a flush period's rows
_FILE_BUFFER_BYTES = 1 << 20
#: topics the live telemetry gets every message of (rare and each one matters)
_NEVER_DECIMATED = frozenset({"/events"})

_EVENT_LEVEL = {"aborted": "error", "failed": "error", "recording_queue_full": "warning"}


def _ns(t_s: float, fallback_ns: int) -> int:
    """Seconds as MCAP ns; a NaN, negative or infinite time takes ``fallback_ns``."""
    if t_s == t_s and 0.0 <= t_s < 1.8e10:
        return round(t_s * 1e9)
    return fallback_ns


_TF = ("false", "true")


def _j(x: float) -> str:
    """A float as JSON: its repr, or null for NaN and infinities (``x - x`` is NaN there)."""
    return repr(x) if x - x == 0.0 else "null"


class _Null:
    """What ``%r`` prints as JSON null."""

    def __repr__(self) -> str:
        return "null"


_NULL = _Null()


def _finite_or_null(*values: float) -> tuple[Any, ...]:
    """``values`` with each NaN or infinity replaced by :data:`_NULL`, for a ``%r`` body."""
    return tuple(x if x - x == 0.0 else _NULL for x in values)


# The cycle's JSON bodies as %-templates: one formatting operation each, every float by
# %r (its repr, as _j gives). A finite sum means every term is finite (a NaN or an infinity
# makes the sum NaN or infinite), so the usual cycle needs no per-value check; otherwise
# _finite_or_null puts null in the non-finite places. The same bytes as _j per value.
_FEEDBACK_BODY = '{"cycle":%d,"position_rad":%r,"velocity_rad_s":%r,"current_a":%r,"status":%d,"received_s":%r}'
_COMMAND_BODY = '{"cycle":%d,"tau_sun_nm":%r,"tau_ring_nm":%r,"sent":%s}'
_OBSERVER_BODY = (
    '{"cycle":%d,"estimate_n":%r,"tau_sun_nm":%r,"tau_ring_nm":%r,"link_angle_rad":%r,"link_speed_rad_s":%r}'
)
_TIMING_BODY = (
    '{"cycle":%d,"sync_s":%r,"feedback_s":%r,"command_s":%r,"latency_s":%r,"deadline_s":%r,"returned_s":%r,"events":%d}'
)


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, float):
        return finite(obj)
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (int, str, bool)) or obj is None:
        return obj
    if hasattr(obj, "item"):  # numpy scalars
        return _jsonable(obj.item())
    if hasattr(obj, "value"):  # enums
        return obj.value
    return str(obj)


def _event_fields(ev: Any) -> dict[str, Any]:
    if dataclasses.is_dataclass(ev) and not isinstance(ev, type):
        return {f.name: getattr(ev, f.name) for f in dataclasses.fields(ev)}
    return {"text": repr(ev)}


class RunWriter:
    """Formats records into the run folder's files. Not thread-safe (one process, one loop).

    :param folder: the run folder; ``cycles.csv``, ``force.csv``, ``can.log`` and
        ``events.jsonl`` exist (the recorder made them), ``trial.mcap`` is created here.
    :param channel: the bus name written on each ``can.log`` line.
    :param publish_interval_ns: > 0: keep, for the live telemetry, at most one message per
        topic per this interval of device time (events: all); see :meth:`take_published`.
    """

    def __init__(
        self,
        folder: Path,
        *,
        channel: str = "can0",
        flush_period_s: float = 0.05,
        metadata: dict[str, str] | None = None,
        publish_interval_ns: int = 0,
    ) -> None:
        self.folder = folder
        self.channel = channel
        self.flush_interval_s = flush_period_s / 2
        self.error: str | None = None
        self._files: list[IO[str]] = []
        self._cycles = csv.writer(self._open("cycles.csv"))
        self._force = csv.writer(self._open("force.csv"))
        self._can = self._open("can.log", encoding="ascii")
        self._events = self._open("events.jsonl")
        self._mcap = McapLog(folder / "trial.mcap", CHANNELS.values(), metadata)
        self.rows = {"cycles": 0, "force": 0, "frames": 0, "events": 0}
        self._last_ns = 0  # last device time seen: the log time of what has none
        self._dirty = False
        self._last_flush_s = time.monotonic()
        self._publish_interval_ns = publish_interval_ns
        self._next_publish_ns: dict[str, int] = {}
        self._published: list[tuple[str, int, int, bytes]] = []

    def _open(self, name: str, *, encoding: str = "utf-8") -> IO[str]:
        f = (self.folder / name).open(
            "a", encoding=encoding, newline="" if name.endswith(".csv") else "\n", buffering=_FILE_BUFFER_BYTES
        )
        self._files.append(f)
        return f

    # ------------------------------------------------------------ batches

    def write_batch(self, batch: list[tuple[Any, ...]]) -> bool:
        """Write one batch of records; True when it ends with ``CLOSE``. A write that fails
        sets :attr:`error` and the records after it are dropped (counted by the caller's
        stats as the difference)."""
        if self.error is not None:
            return bool(batch) and batch[-1][0] == CLOSE
        closing = False
        try:
            for item in batch:
                kind = item[0]
                if kind == FRAME:
                    self._write_frame(item)
                elif kind == CYCLE:
                    self._write_cycle(item)
                elif kind == FORCE:
                    self._write_force(item)
                elif kind == CLOSE:
                    closing = True
                else:
                    self._write_event(item[1], item[2], item[3], None)
            self._dirty = True
        except Exception as exc:  # a full disk, a closed file: recording stops, the trial goes on
            self.error = f"{type(exc).__name__}: {exc}"
            log.exception("recording into %s failed", self.folder)
            return bool(batch) and batch[-1][0] == CLOSE
        return closing

    def flush_due_in(self) -> float | None:
        """Seconds until the next flush is due (0: now); None: nothing to flush."""
        if not self._dirty or self.error is not None:
            return None
        return max(0.0, self._last_flush_s + self.flush_interval_s - time.monotonic())

    def flush(self) -> None:
        """Hand every file's buffered bytes to the OS; close the MCAP chunk in progress."""
        if self.error is not None:
            return
        try:
            for f in self._files:
                f.flush()
            self._mcap.flush()
        except Exception as exc:
            self.error = f"{type(exc).__name__}: {exc}"
            log.exception("recording into %s failed", self.folder)
        self._dirty = False
        self._last_flush_s = time.monotonic()

    def close(self, *, finished: bool) -> None:
        """Flush and close every file. ``finished``: the trial ended cleanly, so
        ``trial.mcap`` gets its summary; otherwise it is left as a killed trial's."""
        self.flush()
        try:
            if finished and self.error is None:
                self._mcap.close()
            else:
                self._mcap.abandon()
        except Exception as exc:
            self.error = self.error or f"{type(exc).__name__}: {exc}"
        for f in self._files:
            try:
                f.close()
            except Exception as exc:
                self.error = self.error or f"{type(exc).__name__}: {exc}"

    def take_published(self) -> list[tuple[str, int, int, bytes]]:
        """The messages kept for the live telemetry since the last call."""
        out, self._published = self._published, []
        return out

    def stats(self) -> dict[str, Any]:
        return {**self.rows, "mcap_messages": self._mcap.messages, "error": self.error}

    # ------------------------------------------------------------ formatting

    def _message(self, topic: str, log_ns: int, pub_ns: int, data: bytes) -> None:
        self._mcap.write(topic, log_ns, pub_ns, data)
        if self._publish_interval_ns:
            # the telemetry's own decimation (Telemetry.publish), done here so that only about
            # 100 messages a second per topic go back to the trial's process
            if topic not in _NEVER_DECIMATED:
                nxt = self._next_publish_ns.get(topic, 0)
                if nxt - 10 * self._publish_interval_ns <= log_ns < nxt:
                    return
                self._next_publish_ns[topic] = log_ns + self._publish_interval_ns
            self._published.append((topic, log_ns, pub_ns, data))

    # The bodies are JSON built by %-templates and f-strings: json.dumps of a dict costs
    # about three times as much, and this runs about ten times per cycle.

    def _write_cycle(self, item: tuple[Any, ...]) -> None:
        (
            _,
            wall_ns,
            cycle,
            sun_fb,
            ring_fb,
            cmd,
            t,
            feedback_s,
            command_s,
            latency_s,
            deadline_s,
            returned_s,
            events,
            sun_p,
            sun_v,
            sun_c,
            ring_p,
            ring_v,
            ring_c,
            tau_sun,
            tau_ring,
            theta,
            omega,
            est,
        ) = item
        self._cycles.writerow(
            (
                f"{t:.6f}",
                cycle,
                sun_p,
                sun_v,
                sun_c,
                ring_p,
                ring_v,
                ring_c,
                tau_sun,
                tau_ring,
                theta,
                omega,
                f"{est:.3f}",
                len(events),
            )
        )
        self.rows["cycles"] += 1
        log_ns = self._last_ns = _ns(t, self._last_ns)
        message = self._message
        for topic, fb in (("/sun/feedback", sun_fb), ("/ring/feedback", ring_fb)):
            if fb is not None:
                fb_cycle, pos, vel, cur, status, rec = fb
                total = pos + vel + cur + rec
                if total - total != 0.0:
                    pos, vel, cur, rec = _finite_or_null(pos, vel, cur, rec)
                message(topic, log_ns, wall_ns, (_FEEDBACK_BODY % (fb_cycle, pos, vel, cur, status, rec)).encode())
        if cmd is not None:
            cmd_cycle, sun_nm, ring_nm, sent_s, sent = cmd
            total = sun_nm + ring_nm
            if total - total != 0.0:
                sun_nm, ring_nm = _finite_or_null(sun_nm, ring_nm)
            message(
                "/command",
                _ns(sent_s, log_ns),
                wall_ns,
                (_COMMAND_BODY % (cmd_cycle, sun_nm, ring_nm, "true" if sent else "false")).encode(),
            )
        obs = (est, tau_sun, tau_ring, theta, omega)
        total = est + tau_sun + tau_ring + theta + omega
        if total - total != 0.0:
            obs = _finite_or_null(*obs)
        message("/observer", log_ns, wall_ns, (_OBSERVER_BODY % (cycle, *obs)).encode())
        times = (t, feedback_s, command_s, latency_s, deadline_s, returned_s)
        total = t + feedback_s + command_s + latency_s + deadline_s + returned_s
        if total - total != 0.0:
            times = _finite_or_null(*times)
        message("/cycle/timing", log_ns, wall_ns, (_TIMING_BODY % (cycle, *times, len(events))).encode())
        for ev in events:
            fields = _event_fields(ev)
            self._write_event(wall_ns, type(ev).__name__, {"t_s": t, "cycle": cycle, **fields}, "warning")

    def _write_force(self, item: tuple[Any, ...]) -> None:
        _, wall_ns, t, timestamp_us, seq, force_n = item
        device_t_s = timestamp_us * 1e-6
        self._force.writerow((f"{t:.6f}", f"{device_t_s:.6f}", f"{force_n:.4f}", seq))
        self.rows["force"] += 1
        self._message(
            "/prms/force",
            timestamp_us * 1000,
            wall_ns,
            (f'{{"force_n":{_j(force_n)},"seq":{seq},"device_t_s":{device_t_s!r},"host_t_s":{_j(t)}}}').encode(),
        )

    def _write_frame(self, item: tuple[Any, ...]) -> None:
        _, wall_ns, outgoing, ts, can_id, ext, err, rtr, fd, brs, esi, dlc, data = item
        hex_data = data.hex()
        line = None
        if not (ext or err or rtr or fd) and 0 <= can_id <= 0x7FF and ts >= 0.0:
            # Every frame of a trial is a classical 11-bit data frame: its candump line
            # here, as format_candump_fields writes it (a test compares the two), without
            # its eleven-argument call and second hex() (4 frames a cycle).
            seconds, micros = divmod(round(ts * 1_000_000), 1_000_000)
            line = f"({seconds:010d}.{micros:06d}) {self.channel} {can_id:03X}#{hex_data.upper()}\n"
        try:
            if line is None:
                from .candump import format_candump_fields  # python-can's import, only for these frames

                line = format_candump_fields(ts, can_id, ext, err, rtr, fd, brs, esi, dlc, data, self.channel)
            self._can.write(line)
        except ValueError:  # a frame candump cannot print (a negative time): MCAP still has it
            pass
        self.rows["frames"] += 1
        self._message(
            "/can/tx" if outgoing else "/can/rx",
            _ns(ts, self._last_ns),
            wall_ns,
            (
                f'{{"id":{can_id},"extended":{_TF[ext]},"error":{_TF[err]},"remote":{_TF[rtr]},'
                f'"fd":{_TF[fd]},"dlc":{dlc},"data":"{hex_data}"}}'
            ).encode(),
        )

    def _write_event(self, wall_ns: int, kind: str, data: dict[str, Any], level: str | None) -> None:
        body = _jsonable({"kind": kind, **data})
        self._events.write(json.dumps(body) + "\n")
        self.rows["events"] += 1
        t = data.get("t_s")
        log_ns = _ns(t, self._last_ns) if isinstance(t, (int, float)) else self._last_ns
        detail = ", ".join(f"{k}={v}" for k, v in body.items() if k != "kind")
        self._message(
            "/events",
            log_ns,
            wall_ns,
            encode(
                {
                    "timestamp": {"sec": log_ns // 1_000_000_000, "nsec": log_ns % 1_000_000_000},
                    "level": LOG_LEVEL[level or _EVENT_LEVEL.get(kind, "info")],
                    "message": f"{kind}: {detail}" if detail else kind,
                    "name": "dmadrive",
                    "file": "",
                    "line": 0,
                }
            ),
        )


# ---------------------------------------------------------------- the process


def _leave_the_trials_signals() -> None:
    """Deaf to the signals that stop a trial: the writer ends when its input does."""
    for name in ("SIGINT", "SIGTERM", "SIGHUP"):
        sig = getattr(signal, name, None)
        if sig is not None:
            signal.signal(sig, signal.SIG_IGN)
    if hasattr(os, "setsid"):
        try:
            os.setsid()  # out of the trial's process group: a Ctrl-C to the group passes it by
        except OSError:
            pass
    if hasattr(os, "SCHED_BATCH"):
        try:
            # Never the real-time class of a cycle it may have been started beside, and no
            # wake-up preemption: woken by a batch, a normal process preempts the cycle that
            # sent it (on a busy machine, for the whole batch's formatting); a batch process
            # waits for the cycle's time slice, or for the other core.
            os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))
        except OSError:
            pass


def _say(back: Any, message: tuple[Any, ...]) -> None:
    """A message to the trial's process; nobody there any more is not an error."""
    try:
        back.send_bytes(pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL))
    except OSError:
        pass


def main(data: Any, back: Any, config: dict[str, Any]) -> None:
    """The writer process: ``data`` and ``back`` are its two
    :class:`multiprocessing.connection.Connection` ends (records in, reports out),
    ``config`` :class:`RunWriter`'s arguments (``folder`` a str)."""
    _leave_the_trials_signals()
    cpu0 = time.process_time()
    try:
        writer = RunWriter(Path(config.pop("folder")), **config)
    except Exception as exc:
        _say(back, ("error", f"the recording writer could not open the run folder: {type(exc).__name__}: {exc}"))
        _say(back, ("stats", {"error": f"{type(exc).__name__}: {exc}"}))
        return
    finished = False
    told_error = False
    try:
        while True:
            if not data.poll(writer.flush_due_in()):
                writer.flush()  # nothing new came within the flush interval
                continue
            try:
                payload = data.recv_bytes()
            except (EOFError, OSError):  # the trial's process is gone (or cut a frame short)
                break
            try:
                batch = pickle.loads(payload)
            except Exception as exc:  # never expected: the frame came from our own recorder
                writer.error = writer.error or f"a batch that does not unpickle: {type(exc).__name__}: {exc}"
                continue
            if writer.write_batch(batch):
                finished = True
                break
            if writer.flush_due_in() == 0.0:
                writer.flush()
            published = writer.take_published()
            if published:
                _say(back, ("publish", published))
            if writer.error is not None and not told_error:
                told_error = True
                _say(back, ("error", writer.error))
    finally:
        writer.close(finished=finished)
        published = writer.take_published()
        if published:
            _say(back, ("publish", published))
        _say(back, ("stats", {**writer.stats(), "writer_cpu_s": round(time.process_time() - cpu0, 4)}))
