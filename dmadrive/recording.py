"""The trial recorder: the cycle hands it raw tuples; a writer thread formats and writes.

The control cycle must never wait on a disk, a formatter or a lock held by another
thread. So every producer call here (:meth:`TrialRecorder.cycle`, :meth:`force`,
:meth:`tap`, :meth:`event`) only appends one tuple of the objects it was given (plus the
host's wall clock) to a bounded :class:`collections.deque` (an atomic append under the
GIL; no lock, no condition variable) and returns. A full queue drops the tuple and counts
it (:attr:`TrialRecorder.dropped`): recording loses data before the cycle loses time.
The one exception is a stepped (lockstep) bus, whose cycle runs on virtual time with no
deadline: there the cycle writes a backlog of more than 64 tuples itself (see
``_catch_up``), because a free-running cycle would otherwise outrun the writer thread.

One writer thread wakes every ``flush_period_s`` (0.05 s), formats what is queued and
writes it to every file of the run folder:

    cycles.csv, force.csv   the CSV streams (same rows as before the recorder existed)
    can.log                 every frame on the bus in ``candump -L`` form: received and
                            sent frames, error frames included, from the first frame
    events.jsonl            the trial's events, and each cycle's typed events
    trial.mcap              all of it as typed channels (see :mod:`dmadrive.channels`)

and then flushes them all, on its own timer, whether or not new rows came: a stalled or
killed process loses at most one period (plus the time to write it) of data. On a bus in
real time (:meth:`TrialRecorder.attach`) the thread hands the GIL back every few messages
(``os.sched_yield()``), so a cycle that wakes while it formats waits microseconds for the
interpreter, not the 5 ms switch interval. On a stepped (lockstep) bus the cycle never
waits for time, and never blocks: there those hand-backs would starve the writer (it would
get the interpreter back only every switch interval), so it keeps the interpreter's own
fair switching.

On a bus in real time whose period is known (``attach(link, period_s=...)``), the writer
works only in the cycle's idle time: each COMMAND the host sends opens a window, and the
writer writes for at most ``_SLICE_SHARE`` of a period after it, then waits for the next
one, so it never holds the interpreter when the next SYNC and FEEDBACKs arrive. It then
runs SCHED_FIFO one priority below the cycle's thread (when the cycle has SCHED_FIFO), so
that no normal process preempts it while it holds the interpreter. Without the windows,
its bursts of formatting (about 25 µs a message, a round every 50 ms) took the
interpreter from the cycle at any moment: on this loaded two-core machine 1 ms trials
missed 75-131 cycles each and 1 to 2 in 5 ended on the firmware's watchdog, against
0-13 missed with the writer's work removed. No COMMAND for ten periods (start-up, a
stall, the end of the trial): the writer writes as before; every round still ends in a flush.

All files are opened when the recorder is made (before the backend opens), so a run
killed at once still has every file, each with its header.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import logging
import math
import os
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import can

from .candump import format_candump_fields
from .channels import CHANNELS, LOG_LEVEL, encode, finite
from .mcap_log import McapLog

log = logging.getLogger(__name__)

__all__ = ["CYCLE_COLUMNS", "FLUSH_PERIOD_S", "FORCE_COLUMNS", "TrialRecorder"]

#: the writer thread's period: formats, writes and flushes everything queued this often, s
FLUSH_PERIOD_S = 0.05
#: tuples the queue holds before it drops (about 20 s of a 1 kHz trial)
QUEUE_LIMIT = 200_000
#: file buffers big enough for a round: the writer makes no system call (each of which
#: hands the GIL to the cycle for a whole switch interval) until it flushes
_FILE_BUFFER_BYTES = 1 << 20
#: lockstep only: above this backlog the producer writes it itself (see _catch_up)
_BACKLOG_LIMIT = 64  # about 10 cycles: in lockstep the cycle does nearly all the writing
#: tuples written between two hand-backs of the GIL to the cycle's thread (real time):
#: about 20 µs of work each (0.3 ms a slice); every 4 made the writer lag by up to 0.4 s on this
#: loaded machine (each sched_yield can give the core away), a SIGKILL then lost that much
_YIELD_EVERY = 16
#: real time with a known period: the share of each period after a COMMAND the writer may use
#: (the next SYNC comes a period after the last; the cycle's own work comes before its COMMAND)
_SLICE_SHARE = 0.4

CYCLE_COLUMNS = (
    "t_s",
    "cycle",
    "sun_position_rad",
    "sun_velocity_rad_s",
    "sun_current_a",
    "ring_position_rad",
    "ring_velocity_rad_s",
    "ring_current_a",
    "tau_sun_nm",
    "tau_ring_nm",
    "link_angle_rad",
    "link_speed_rad_s",
    "estimate_n",
    "events",
)
#: t_s is the host clock as mapped on arrival; device_t_s the PRMS's own timestamp
FORCE_COLUMNS = ("t_s", "device_t_s", "force_n", "seq")

# tuple kinds (first element)
_CYCLE, _FORCE, _FRAME, _EVENT = range(4)

_EVENT_LEVEL = {"aborted": "error", "failed": "error", "recording_queue_full": "warning"}


def _ns(t_s: float, fallback_ns: int) -> int:
    """Seconds as MCAP ns; a NaN, negative or infinite time takes ``fallback_ns``."""
    if t_s == t_s and 0.0 <= t_s < 1.8e10:
        return round(t_s * 1e9)
    return fallback_ns


_TF = ("false", "true")

#: a motor whose FEEDBACK is missing this cycle: its fields are NaN in cycles.csv
_NO_FEEDBACK = (math.nan, math.nan, math.nan)


def _measured(m: Any) -> tuple[float, float, float]:
    """(position, velocity, current) of the controller's measurement, or NaN when missing."""
    return _NO_FEEDBACK if m is None else (m.position_rad, m.velocity_rad_s, m.current_a)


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


def _fifo_below_caller(thread: threading.Thread) -> None:
    """Give ``thread`` SCHED_FIFO one priority below the calling thread's, if the caller
    has SCHED_FIFO (a real-time cycle) and the system allows it; otherwise leave it."""
    if not hasattr(os, "sched_setscheduler") or thread.native_id is None:
        return
    try:
        if os.sched_getscheduler(0) != os.SCHED_FIFO:
            return
        priority = max(os.sched_getparam(0).sched_priority - 1, os.sched_get_priority_min(os.SCHED_FIFO))
        os.sched_setscheduler(thread.native_id, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as exc:  # not permitted, or the thread has ended: it keeps the normal scheduler
        log.debug("recorder thread stays on the normal scheduler: %s", exc)


def _event_fields(ev: Any) -> dict[str, Any]:
    if dataclasses.is_dataclass(ev) and not isinstance(ev, type):
        return {f.name: getattr(ev, f.name) for f in dataclasses.fields(ev)}
    return {"text": repr(ev)}


class TrialRecorder:
    """Records one trial into its run folder. See the module docstring.

    :param folder: the run folder (exists).
    :param channel: the bus name written on each ``can.log`` line.
    :param publishers: callables ``(topic, log_time_ns, publish_time_ns, json_bytes)`` the
        writer thread also hands each message to (live telemetry); they must not block.
    """

    def __init__(
        self,
        folder: Path,
        *,
        channel: str = "can0",
        flush_period_s: float = FLUSH_PERIOD_S,
        queue_limit: int = QUEUE_LIMIT,
        metadata: dict[str, str] | None = None,
        publishers: list[Callable[[str, int, int, bytes], None]] | None = None,
    ) -> None:
        if not flush_period_s > 0:
            raise ValueError(f"flush_period_s must be > 0 s, got {flush_period_s!r}")
        self.folder = folder
        self.channel = channel
        self.flush_period_s = flush_period_s
        self._limit = queue_limit
        self._q: deque[tuple[Any, ...]] = deque()
        self.dropped = 0
        self.queued = 0
        self.waited = 0  # lockstep: times the producer wrote the backlog itself
        self.error: str | None = None
        self.writer_cpu_s = 0.0  # CPU time the writer thread used, s (set when it ends)
        self._publishers = list(publishers or [])
        self.yield_every = _YIELD_EVERY  # 0: never hand the GIL back explicitly (see attach)
        self._backlog_limit = 0  # 0: the producer never waits (see attach)
        self._slice_s = 0.0  # > 0: write only in the cycle's idle windows, this long each (see attach)
        self._window_timeout_s = flush_period_s  # no COMMAND this long: no cycle is running
        self._window = threading.Event()  # set by the COMMAND that opens a window
        self._window_open_s = 0.0  # monotonic time of the last COMMAND sent, s
        self._want_window = False  # the writer waits for a window (so only then is the event set)
        self.windows = 0  # idle windows the writer wrote in
        self._files: list[IO[str]] = []
        self._cycles_f = self._open("cycles.csv")
        self._cycles = csv.writer(self._cycles_f)
        self._cycles.writerow(CYCLE_COLUMNS)
        self._force_f = self._open("force.csv")
        self._force = csv.writer(self._force_f)
        self._force.writerow(FORCE_COLUMNS)
        self._can = self._open("can.log", encoding="ascii")
        self._events = self._open("events.jsonl", mode="a")
        self._mcap = McapLog(folder / "trial.mcap", CHANNELS.values(), metadata)
        self.rows = {"cycles": 0, "force": 0, "frames": 0, "events": 0}
        self._last_ns = 0  # last device time seen: the log time of what has none
        self._stop = threading.Event()
        self._io_lock = threading.Lock()  # one writer at a time: the thread, or a lockstep producer
        self._thread_waiting = False
        self._last_catch_up_s = -math.inf  # monotonic s of the cycle's last own write (lockstep)
        self._last_flush_s = time.monotonic()
        self._closed = False
        self._thread = threading.Thread(target=self._run, name=f"recorder-{folder.name}", daemon=True)
        self._thread.start()

    def attach(self, link: Any, period_s: float | None = None) -> Callable[[], None]:
        """Record every frame of ``link`` (a :class:`~dmadrive.canbus.CanLink`): both
        directions and error frames. Returns the function that stops it.

        ``period_s``: the cycle's period, s. On a real-time link it makes the writer work
        only in the idle time after each COMMAND (see the module docstring); call this from
        the cycle's thread, after its scheduling is set, so the writer can take the priority
        just below it."""
        self.yield_every = 0 if link.stepped else _YIELD_EVERY
        self._backlog_limit = _BACKLOG_LIMIT if link.stepped else 0
        if not link.stepped and period_s is not None and period_s > 0:
            self._slice_s = _SLICE_SHARE * period_s
            self._window_timeout_s = min(self.flush_period_s, 10 * period_s)
            _fifo_below_caller(self._thread)
        remove: Callable[[], None] = link.add_tap(self.tap)
        return remove

    def _open(self, name: str, *, mode: str = "w", encoding: str = "utf-8") -> IO[str]:
        f = (self.folder / name).open(
            mode, encoding=encoding, newline="" if name.endswith(".csv") else "\n", buffering=_FILE_BUFFER_BYTES
        )
        self._files.append(f)
        return f

    # ------------------------------------------------------------ producers (cycle thread)

    def _put(self, item: tuple[Any, ...]) -> None:
        q = self._q
        if len(q) >= self._limit:
            self.dropped += 1
            return
        q.append(item)
        self.queued += 1
        if self._backlog_limit and len(q) > self._backlog_limit:
            self._catch_up()

    def _catch_up(self) -> None:
        # Lockstep only: the cycle runs on virtual time, as fast as the CPU allows, and
        # would outrun the writer thread (which then flushes ever older data: a SIGKILL lost
        # 1.1 s). A stepped cycle has no deadline to miss, so it writes the backlog itself
        # (into the files' buffers; the thread still flushes them every period). Waiting for
        # the thread instead cost more than the writing: sleeps, and GIL hand-overs.
        self._last_catch_up_s = time.monotonic()  # the cycle is writing: the thread keeps off
        if self._thread_waiting or not self._io_lock.acquire(blocking=False):
            return  # the thread is writing, or about to flush: never starve it of the lock
        try:
            if self.error is None:
                self.waited += 1
                self._drain(math.inf)
                # and flush on time too: the thread may not get the interpreter for a while
                # (a free-running cycle holds it), and the 100 ms promise must not depend on it
                if time.monotonic() - self._last_flush_s >= self.flush_period_s:
                    self._flush()
        except Exception as exc:
            self.error = f"{type(exc).__name__}: {exc}"
            log.exception("recording into %s failed", self.folder)
        finally:
            self._io_lock.release()

    def cycle(
        self,
        res: Any,
        sun: Any,
        ring: Any,
        tau: tuple[float, float],
        link_angle_rad: float,
        link_speed_rad_s: float,
        estimate_n: float,
    ) -> None:
        """One control cycle: the actuator's ``CycleResult``, the measurements the
        controller used (``sun``/``ring``: held over a missing FEEDBACK), the torques it
        chose for the next COMMAND (N·m), the link angle (rad) and speed (rad/s) and the
        observer's estimate (N)."""
        self._put((_CYCLE, time.time_ns(), res, sun, ring, tau, link_angle_rad, link_speed_rad_s, estimate_n))

    def force(self, t_s: float, sample: Any) -> None:
        """One PRMS sample (``PrmsSample``) and its time on the cycle's clock, s."""
        self._put((_FORCE, time.time_ns(), t_s, sample))

    def tap(self, frame: can.Message, outgoing: bool) -> None:
        """A frame on the wire (for :meth:`CanLink.add_tap`). Its fields are copied now: the
        sender may reuse the message object."""
        self._put(
            (
                _FRAME,
                time.time_ns(),
                outgoing,
                frame.timestamp,
                frame.arbitration_id,
                frame.is_extended_id,
                frame.is_error_frame,
                frame.is_remote_frame,
                frame.is_fd,
                frame.bitrate_switch,
                frame.error_state_indicator,
                frame.dlc,
                bytes(frame.data),
            )
        )
        if outgoing and self._slice_s:
            # the host has sent its frame and will wait for the next SYNC: the writer's turn
            self._window_open_s = time.monotonic()
            if self._want_window:
                self._window.set()

    def event(self, kind: str, data: dict[str, Any]) -> None:
        """A trial event (``kind``, and its fields; ``t_s`` on the cycle's clock if known)."""
        self._put((_EVENT, time.time_ns(), kind, dict(data)))

    # ------------------------------------------------------------ the writer thread

    def _run(self) -> None:
        backlog = False
        while True:
            # Wait a period, unless the last round left a backlog: then write on at once.
            stopping = self._stop.is_set() if backlog else self._stop.wait(self.flush_period_s)
            if self._backlog_limit and not stopping and time.monotonic() - self._last_catch_up_s < self.flush_period_s:
                # Lockstep: the cycle writes and flushes its backlog itself (_catch_up) and is
                # doing so; a thread fighting it for the interpreter only slows both down (it
                # fell a second behind). The thread takes over when the cycle stops writing.
                backlog = False
                continue
            try:
                # Python locks are not fair: a producer taking the lock every 64 tuples would
                # keep the thread from ever flushing (data then left only when a 1 MiB
                # buffer filled: a SIGKILL lost 1.1 s). The flag makes the producer step back.
                self._thread_waiting = True
                with self._io_lock:
                    self._thread_waiting = False
                    if self.error is None:
                        if self._slice_s and not stopping:
                            self._drain_in_windows(time.monotonic() + self.flush_period_s)
                        else:
                            self._drain(time.monotonic() + self.flush_period_s)
                        self._flush()
                    else:
                        self._q.clear()
            except Exception as exc:  # a full disk, a closed file: recording stops, the trial goes on
                self.error = f"{type(exc).__name__}: {exc}"
                log.exception("recording into %s failed", self.folder)
            backlog = bool(self._q)
            if stopping and not backlog:
                self.writer_cpu_s = time.thread_time()
                return

    def _wait_window(self) -> float:
        """Wait for the next COMMAND; the end of the slice it opens (monotonic s). No
        COMMAND for ten cycles (no cycle is running): a whole flush period to write in."""
        self._window.clear()
        self._want_window = True
        opened = self._window.wait(self._window_timeout_s)
        self._want_window = False
        if not opened:
            return time.monotonic() + self.flush_period_s
        return self._window_open_s + self._slice_s

    def _drain_in_windows(self, round_end: float) -> None:
        """Real time: write the queue in the cycle's idle windows until it is empty, the
        round ends (``round_end``, monotonic s) or the recorder stops."""
        while self._q and not self._stop.is_set():
            end = min(self._wait_window(), round_end)
            if time.monotonic() < end:  # woken too late for this window: wait for the next
                self.windows += 1
                self._drain(end, check_every=1)
            if time.monotonic() >= round_end:
                return

    def _drain(self, deadline: float, check_every: int = 64) -> None:
        """Write what was queued when the round began, or until ``deadline``
        (monotonic s), whichever comes first: the producers keep appending meanwhile,
        and a round must end in a flush however fast they are."""
        q = self._q
        every = self.yield_every if self.yield_every > 0 else 1 << 62
        for n in range(1, len(q) + 1):
            item = q.popleft()
            kind = item[0]
            if kind == _CYCLE:
                self._write_cycle(item)
            elif kind == _FORCE:
                self._write_force(item)
            elif kind == _FRAME:
                self._write_frame(item)
            else:
                self._write_event(item[1], item[2], item[3], None)
            if n % every == 0:
                os.sched_yield()  # hand the GIL to the cycle if it waits for it (no timer, unlike sleep(0))
            if n % check_every == 0 and time.monotonic() >= deadline:
                return

    def _flush(self) -> None:
        for f in self._files:
            f.flush()
        self._mcap.flush()
        self._last_flush_s = time.monotonic()

    def _message(self, topic: str, log_ns: int, pub_ns: int, data: bytes) -> None:
        self._mcap.write(topic, log_ns, pub_ns, data)
        for publish in self._publishers:
            try:
                publish(topic, log_ns, pub_ns, data)
            except Exception:  # a telemetry problem never stops the recording
                log.exception("publisher %r failed", publish)
                self._publishers.remove(publish)
                break

    # The bodies are JSON built by f-strings: json.dumps of a dict costs about three times
    # as much, and this runs about ten times per cycle. _j gives repr (valid JSON for a
    # finite float) or null.

    def _write_cycle(self, item: tuple[Any, ...]) -> None:
        _, wall_ns, res, sun, ring, tau, theta, omega, est = item
        timing = res.timing
        t = timing.sync_s
        self._cycles.writerow(
            (
                f"{t:.6f}",
                res.cycle,
                *_measured(sun),
                *_measured(ring),
                tau[0],
                tau[1],
                theta,
                omega,
                f"{est:.3f}",
                len(res.events),
            )
        )
        self.rows["cycles"] += 1
        log_ns = self._last_ns = _ns(t, self._last_ns)
        cycle = res.cycle
        message = self._message
        for topic, fb in (("/sun/feedback", res.sun), ("/ring/feedback", res.ring)):
            if fb is not None:
                pos, vel, cur, rec = fb.position_rad, fb.velocity_rad_s, fb.current_a, fb.received_s
                total = pos + vel + cur + rec
                if total - total != 0.0:
                    pos, vel, cur, rec = _finite_or_null(pos, vel, cur, rec)
                message(
                    topic, log_ns, wall_ns, (_FEEDBACK_BODY % (fb.cycle, pos, vel, cur, int(fb.status), rec)).encode()
                )
        cmd = res.command
        if cmd is not None:
            sun_nm, ring_nm = cmd.tau_sun_nm, cmd.tau_ring_nm
            total = sun_nm + ring_nm
            if total - total != 0.0:
                sun_nm, ring_nm = _finite_or_null(sun_nm, ring_nm)
            message(
                "/command",
                _ns(cmd.sent_s, log_ns),
                wall_ns,
                (_COMMAND_BODY % (cmd.cycle, sun_nm, ring_nm, "true" if cmd.sent else "false")).encode(),
            )
        obs = (est, tau[0], tau[1], theta, omega)
        total = est + tau[0] + tau[1] + theta + omega
        if total - total != 0.0:
            obs = _finite_or_null(*obs)
        message("/observer", log_ns, wall_ns, (_OBSERVER_BODY % (cycle, *obs)).encode())
        times = (t, timing.feedback_s, timing.command_s, timing.latency_s, timing.deadline_s, timing.returned_s)
        total = t + timing.feedback_s + timing.command_s + timing.latency_s + timing.deadline_s + timing.returned_s
        if total - total != 0.0:
            times = _finite_or_null(*times)
        message("/cycle/timing", log_ns, wall_ns, (_TIMING_BODY % (cycle, *times, len(res.events))).encode())
        for ev in res.events:
            fields = _event_fields(ev)
            self._write_event(wall_ns, type(ev).__name__, {"t_s": t, "cycle": cycle, **fields}, "warning")

    def _write_force(self, item: tuple[Any, ...]) -> None:
        _, wall_ns, t, s = item
        device_t_s = s.timestamp_us * 1e-6
        self._force.writerow((f"{t:.6f}", f"{device_t_s:.6f}", f"{s.force_n:.4f}", s.seq))
        self.rows["force"] += 1
        self._message(
            "/prms/force",
            s.timestamp_us * 1000,
            wall_ns,
            (f'{{"force_n":{_j(s.force_n)},"seq":{s.seq},"device_t_s":{device_t_s!r},"host_t_s":{_j(t)}}}').encode(),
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
            self._can.write(
                line or format_candump_fields(ts, can_id, ext, err, rtr, fd, brs, esi, dlc, data, self.channel)
            )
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

    # ------------------------------------------------------------ closing

    def close(self) -> dict[str, Any]:
        """Write everything queued, finish the MCAP (summary) and close the files.
        Idempotent; returns :meth:`stats`."""
        if self._closed:
            return self.stats()
        self._closed = True
        if self.dropped:
            self._q.append((_EVENT, time.time_ns(), "recording_queue_full", {"dropped": self.dropped}))
        self._stop.set()
        if self._thread is not threading.current_thread():
            self._thread.join()
        try:
            self._mcap.close()
        except Exception as exc:
            self.error = self.error or f"{type(exc).__name__}: {exc}"
        for f in self._files:
            try:
                f.close()
            except Exception as exc:
                self.error = self.error or f"{type(exc).__name__}: {exc}"
        return self.stats()

    def stats(self) -> dict[str, Any]:
        """What was recorded: rows per stream, MCAP messages, tuples dropped, the error."""
        return {
            **self.rows,
            "mcap_messages": self._mcap.messages,
            "queued": self.queued,
            "dropped": self.dropped,
            "producer_writes": self.waited,
            "writer_cpu_s": round(self.writer_cpu_s, 4),
            "error": self.error,
        }
