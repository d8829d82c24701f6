"""The trial recorder: the cycle hands it raw tuples; a writer process formats and writes.

The control cycle must never wait on a disk, a formatter or another thread. So every
producer call here (:meth:`TrialRecorder.cycle`, :meth:`force`, :meth:`tap`,
:meth:`event`) only appends one flat tuple of plain values (plus the host's wall clock)
to a :class:`collections.deque` and returns. About every ``BATCH_PERIOD_S`` (10 ms; on the
host's COMMAND, the start of the cycle's idle time) or every ``BATCH_RECORDS`` records, the
queue goes to the writer process as one pickled batch (:mod:`dmadrive.recording_wire`) by
a non-blocking write to a pipe; the writer (:mod:`dmadrive.recording_writer`) formats it
and writes every file of the run folder:

    cycles.csv, force.csv   the CSV streams (same rows as before the recorder existed)
    can.log                 every frame on the bus in ``candump -L`` form: received and
                            sent frames, error frames included, from the first frame
    events.jsonl            the trial's events, and each cycle's typed events
    trial.mcap              all of it as typed channels (see :mod:`dmadrive.channels`)

and flushes them at least every ``flush_period_s / 2`` while data comes. The writing
(about 4 µs a message, ten messages a cycle) is then on the other core and under another
interpreter lock: the cycle pays the tuples and, per batch, a pickle and a system call.

Never blocking the cycle: a pipe that is full (a writer that is slow or stopped) leaves
the batch in a local backlog, written on at the next batch; a backlog over ``queue_limit``
records drops the batch and counts it (:attr:`TrialRecorder.dropped`; ``recording_queue_full``
in events.jsonl): recording loses data before the cycle loses time. The exception is a
stepped (lockstep) bus, whose cycle runs on virtual time with no deadline: there the cycle
waits for the pipe instead (at most ``WAIT_LIMIT_S`` at a time; a writer that stops
making progress is then treated as in real time), so a free-running cycle never outruns
its writer and nothing is dropped.

Every exit path keeps what was recorded:

* :meth:`close` (the trial's end, an abort, Ctrl-C, SIGTERM: every path through
  :meth:`RunFolder.finish <dmadrive.record.RunFolder.finish>`) sends what is left and a
  ``CLOSE``, and waits for the writer to finish ``trial.mcap`` and report its counts, at
  most ``close_timeout_s``; a writer that takes longer is killed and the error said;
* SIGKILL (or a crash) of the trial's process closes the pipe: the writer reads what was
  in it, writes and flushes it and exits (within about a second); only the last batch
  not yet sent (at most about 10 ms of trial) is lost; ``trial.mcap`` lacks its summary
  (``dmadrive runs recover``);
* the writer ignores SIGINT, SIGTERM and SIGHUP and leaves the trial's process group, so
  a signal meant for the trial never stops it before it has flushed;
* a writer that dies is seen at the next batch (the pipe breaks) or at once (its back
  channel ends): :attr:`TrialRecorder.error` says so, every record after it is counted in
  ``dropped``, both go into ``status.json``'s ``recording``; the trial itself goes on.

The writer process is forked by a helper process (:mod:`dmadrive.recording_spawner`) that
has imported the writer's modules: the first trial of a process starts it (about half a
second of CPU, on the other core), each trial after it forks its writer in a few ms, and
the request is made from a thread, so the trial's bring-up never waits for it: what it
records meanwhile waits in the pipe. Never a fork of the trial's process, which has threads.

Live telemetry (``publishers``): the writer keeps about ``publish_rate_hz`` messages per
topic (the telemetry's decimation) and sends them back; a thread here hands them on.

Every file is made when the recorder is, before the backend opens, so a run killed at
once still has them all: the CSV files with their headers, ``trial.mcap`` empty until the
writer writes its header (as soon as it runs).
"""

from __future__ import annotations

import csv
import ctypes
import logging
import math
import multiprocessing
import os
import pickle
import select
import signal
import threading
import time
from collections import deque
from collections.abc import Callable
from multiprocessing.connection import wait as wait_ready
from pathlib import Path
from typing import Any

import can

from .recording_spawner import start_writer
from .recording_wire import CLOSE, CYCLE, EVENT, FORCE, FRAME, BatchEncoder

log = logging.getLogger(__name__)

__all__ = ["CYCLE_COLUMNS", "FLUSH_PERIOD_S", "FORCE_COLUMNS", "TrialRecorder"]

#: the writer flushes every file at least every half of this while data comes, s
FLUSH_PERIOD_S = 0.05
#: records held here (not yet in the pipe) before a batch is dropped (about 20 s of a 1 kHz trial)
QUEUE_LIMIT = 200_000
#: a batch leaves at the first COMMAND this long after the last one, s
BATCH_PERIOD_S = 0.01
#: ... or when this many records are queued, whatever the time (about 100 cycles)
BATCH_RECORDS = 1024
#: the pipe's buffer, bytes (Linux: F_SETPIPE_SZ; about 1 700 cycles of records)
PIPE_BYTES = 1 << 20
#: lockstep: the longest the cycle waits for a full pipe before it stops waiting, s
WAIT_LIMIT_S = 5.0
#: the longest close() waits for the writer to finish, s
CLOSE_TIMEOUT_S = 30.0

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

_NAN = math.nan


def _feedback(fb: Any) -> tuple[Any, ...] | None:
    """A ``MotorFeedback`` as the flat tuple the writer takes (None: that FEEDBACK is missing)."""
    if fb is None:
        return None
    return (fb.cycle, fb.position_rad, fb.velocity_rad_s, fb.current_a, int(fb.status), fb.received_s)


def _picklable(item: tuple[Any, ...]) -> tuple[Any, ...]:
    """``item``, or for an event whose fields do not all pickle, the same event with each
    such field as its ``str()`` (what events.jsonl would have shown of it)."""
    try:
        pickle.dumps(item, protocol=pickle.HIGHEST_PROTOCOL)
        return item
    except Exception:
        if item[0] != EVENT:
            raise
    data = {}
    for k, v in item[3].items():
        try:
            pickle.dumps(v, protocol=pickle.HIGHEST_PROTOCOL)
            data[k] = v
        except Exception:
            data[k] = str(v)
    return (*item[:3], data)


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


class _Itimerspec(ctypes.Structure):
    _fields_ = [("it_interval", _Timespec), ("it_value", _Timespec)]


class _Alarm:
    """A one-shot kernel timer (Linux ``timerfd``, CLOCK_MONOTONIC) as a descriptor to wait
    on: :meth:`arm` (one system call) sets it to go off ``after_s`` from now, replacing
    the previous setting, and wakes nobody; the descriptor becomes readable when it goes
    off. ``ok`` is False where there is none (not Linux, no C library), or once a call
    failed: the caller then wakes by its own timeout."""

    def __init__(self) -> None:
        self.fd = -1
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            self._settime = libc.timerfd_settime
            self.fd = int(libc.timerfd_create(time.CLOCK_MONOTONIC, os.O_NONBLOCK | os.O_CLOEXEC))
        except (OSError, AttributeError, TypeError):  # no such C library or function here
            self.fd = -1
        self.ok = self.fd >= 0

    def arm(self, after_s: float) -> None:
        """Go off ``after_s`` (> 0) from now, and not before. Either thread may call it (a
        setting of its own each time: the kernel copies it in)."""
        if not self.ok:
            return
        sec, ns = divmod(max(1, round(after_s * 1e9)), 1_000_000_000)
        spec = _Itimerspec(_Timespec(0, 0), _Timespec(sec, ns))
        if self._settime(self.fd, 0, ctypes.byref(spec), None) != 0:
            self.ok = False  # (closed meanwhile, at the thread's end): the timeouts take over

    def clear(self) -> None:
        """Take the expiry, so the descriptor is no longer readable."""
        try:
            os.read(self.fd, 8)
        except BlockingIOError:
            pass

    def close(self) -> None:
        fd, self.fd, self.ok = self.fd, -1, False
        if fd >= 0:
            os.close(fd)


class TrialRecorder:
    """Records one trial into its run folder. See the module docstring.

    :param folder: the run folder (exists).
    :param channel: the bus name written on each ``can.log`` line.
    :param flush_period_s: the writer flushes every file at least every half of this, s.
    :param queue_limit: records held in this process (not yet in the pipe) before a batch
        is dropped.
    :param publishers: callables ``(topic, log_time_ns, publish_time_ns, json_bytes)`` that
        also get the written messages (live telemetry), decimated to ``publish_rate_hz``
        per topic (events: all); called from a thread of this process, they must not block.
    :param close_timeout_s: the longest :meth:`close` waits for the writer to finish, s.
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
        publish_rate_hz: float = 100.0,
        close_timeout_s: float = CLOSE_TIMEOUT_S,
    ) -> None:
        if not flush_period_s > 0:
            raise ValueError(f"flush_period_s must be > 0 s, got {flush_period_s!r}")
        if not publish_rate_hz > 0:
            raise ValueError(f"publish_rate_hz must be > 0 Hz, got {publish_rate_hz!r}")
        self.folder = folder
        self.channel = channel
        self.flush_period_s = flush_period_s
        self.close_timeout_s = close_timeout_s
        self._limit = queue_limit
        self._q: deque[tuple[Any, ...]] = deque()
        self.dropped = 0
        # records taken from the queue into batches, and of those (or of the queue) the ones
        # close() adds that are no trial records (CLOSE, its "recording_queue_full"): see queued
        self._taken = 0
        self._not_records = 0
        self.batches = 0
        self.waits = 0  # lockstep: times the cycle waited for a full pipe
        self.error: str | None = None
        self._publishers = list(publishers or [])
        self._may_wait = False  # a stepped (lockstep) cycle waits for a full pipe (see attach)
        self._backlog: deque[list[Any]] = deque()  # [memoryview of a frame's unsent bytes, its records]
        self._backlog_records = 0
        self._last_send_s = time.monotonic()
        self._send_lock = threading.Lock()  # one sender at a time: the cycle, or the back-channel thread
        self._encoder = BatchEncoder()  # used under the send lock
        self._idle_s = flush_period_s / 2  # the back-channel thread sends a batch overdue by this
        self._alarm = _Alarm()  # set idle_s ahead at each send: goes off only when sending stops
        self._writer_gone = False
        self._closed = False
        self._final: dict[str, Any] | None = None  # the writer's last report
        self._writer_cpu_s = 0.0
        self._make_files()
        r_fd, self._w_fd = os.pipe()
        self._grow_pipe(self._w_fd)
        os.set_blocking(self._w_fd, False)
        back_r, back_w = multiprocessing.Pipe(duplex=False)
        self._back = back_r
        config = {
            "folder": str(folder),
            "channel": channel,
            "flush_period_s": flush_period_s,
            "metadata": metadata,
            "publish_interval_ns": round(1e9 / publish_rate_hz) if self._publishers else 0,
        }
        self.writer_pid: int | None = None
        self._started = threading.Event()
        # set once the writer's last report ("stats") is handled, or when the back channel ends
        self._reported = threading.Event()
        self._thread = threading.Thread(
            target=self._run, args=(r_fd, back_w, config), name=f"recorder-{folder.name}", daemon=True
        )
        self._thread.start()

    def _make_files(self) -> None:
        """Every file of the folder, the CSVs with their headers, before anything runs."""
        for name, columns in (("cycles.csv", CYCLE_COLUMNS), ("force.csv", FORCE_COLUMNS)):
            with (self.folder / name).open("w", encoding="utf-8", newline="") as f:
                csv.writer(f).writerow(columns)
        (self.folder / "can.log").open("w", encoding="ascii").close()
        (self.folder / "events.jsonl").open("a", encoding="utf-8").close()
        (self.folder / "trial.mcap").open("wb").close()  # the writer writes it from its start

    @staticmethod
    def _grow_pipe(fd: int) -> None:
        try:
            import fcntl
        except ImportError:  # not POSIX: the system's pipe size
            return
        setpipe = getattr(fcntl, "F_SETPIPE_SZ", None)  # Linux
        if setpipe is None:
            return
        try:
            fcntl.fcntl(fd, setpipe, PIPE_BYTES)
        except OSError:  # above /proc/sys/fs/pipe-max-size for this user: the default (64 KiB) stays
            pass

    def wait_started(self, timeout_s: float) -> bool:
        """Wait until the writer process runs (or failed to start); False on timeout. The
        trial never needs to: what it records meanwhile waits in the pipe."""
        return self._started.wait(timeout_s)

    def attach(self, link: Any) -> Callable[[], None]:
        """Record every frame of ``link`` (a :class:`~dmadrive.canbus.CanLink`): both
        directions and error frames. Returns the function that stops it. On a stepped
        (lockstep) link the cycle waits for a full pipe rather than drop (it has no deadline)."""
        self._may_wait = bool(link.stepped)
        remove: Callable[[], None] = link.add_tap(self.tap)
        return remove

    # ------------------------------------------------------------ producers (cycle thread)

    @property
    def queued(self) -> int:
        """Records handed over by the producers so far (sent, dropped or still queued)."""
        return self._taken + len(self._q) - self._not_records

    # Each producer appends its record to the queue itself (no call to a helper, no counter
    # per record: ``queued`` is counted from the batches), ten times a cycle; every one of
    # them then sends when BATCH_RECORDS are queued, as _put does.

    def _put(self, item: tuple[Any, ...]) -> None:
        q = self._q
        q.append(item)
        if len(q) >= BATCH_RECORDS:
            self._try_send()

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
        controller used (``sun``/``ring``: None where it had none), the torques it chose for
        the next COMMAND (N·m), the link angle (rad) and speed (rad/s) and the observer's
        estimate (N)."""
        timing = res.timing
        cmd = res.command
        # The six measured values as names, not as star-unpacked tuples: a plain tuple
        # display is built in one step, an unpacking one through a list.
        if sun is None:
            sun_pos = sun_vel = sun_cur = _NAN
        else:
            sun_pos, sun_vel, sun_cur = sun.position_rad, sun.velocity_rad_s, sun.current_a
        if ring is None:
            ring_pos = ring_vel = ring_cur = _NAN
        else:
            ring_pos, ring_vel, ring_cur = ring.position_rad, ring.velocity_rad_s, ring.current_a
        q = self._q
        q.append(
            (
                CYCLE,
                time.time_ns(),
                res.cycle,
                _feedback(res.sun),
                _feedback(res.ring),
                None if cmd is None else (cmd.cycle, cmd.tau_sun_nm, cmd.tau_ring_nm, cmd.sent_s, cmd.sent),
                timing.sync_s,
                timing.feedback_s,
                timing.command_s,
                timing.latency_s,
                timing.deadline_s,
                timing.returned_s,
                res.events,
                sun_pos,
                sun_vel,
                sun_cur,
                ring_pos,
                ring_vel,
                ring_cur,
                tau[0],
                tau[1],
                link_angle_rad,
                link_speed_rad_s,
                estimate_n,
            )
        )
        if len(q) >= BATCH_RECORDS:
            self._try_send()

    def force(self, t_s: float, sample: Any) -> None:
        """One PRMS sample (``PrmsSample``) and its time on the cycle's clock, s."""
        q = self._q
        q.append((FORCE, time.time_ns(), t_s, sample.timestamp_us, sample.seq, sample.force_n))
        if len(q) >= BATCH_RECORDS:
            self._try_send()

    def tap(self, frame: can.Message, outgoing: bool) -> None:
        """A frame on the wire (for :meth:`CanLink.add_tap`). Its fields are copied now: the
        sender may reuse the message object. The host's own frame (its COMMAND) ends its
        cycle's work: the moment to send a batch that is due."""
        q = self._q
        q.append(
            (
                FRAME,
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
        # One send for both reasons (a full queue, a batch due): a second right after the
        # first would find the queue empty and the batch no longer due.
        if len(q) >= BATCH_RECORDS or (outgoing and time.monotonic() - self._last_send_s >= BATCH_PERIOD_S):
            self._try_send()

    def event(self, kind: str, data: dict[str, Any]) -> None:
        """A trial event (``kind``, and its fields; ``t_s`` on the cycle's clock if known)."""
        self._put((EVENT, time.time_ns(), kind, dict(data)))

    def send_now(self) -> None:
        """Send what is queued now, without waiting for the next COMMAND (after a trial's last
        cycle none comes): the writer formats it while the trial analyses its data, and
        :meth:`close` then waits only for what comes after."""
        self._try_send()

    # ------------------------------------------------------------ sending

    def _try_send(self) -> None:
        if self._send_lock.acquire(blocking=False):  # else the other sender is at it: never wait
            try:
                self._send(WAIT_LIMIT_S if self._may_wait else 0.0)
            except Exception as exc:  # never into the cycle: the recording suffers, not the trial
                self.error = self.error or f"recording failed: {type(exc).__name__}: {exc}"
                log.exception("recording into %s failed", self.folder)
            finally:
                self._send_lock.release()

    def _send(self, wait_s: float, *, final: bool = False) -> None:
        """The queue as one batch into the backlog, and the backlog into the pipe (caller
        holds the send lock). ``wait_s`` > 0: wait that long at most for the backlog to be
        all in the pipe (lockstep, close). ``final``: the last batch, never dropped."""
        self._last_send_s = time.monotonic()
        self._alarm.arm(self._idle_s)
        q = self._q
        n = len(q)
        if n:
            popleft = q.popleft
            batch = [popleft() for _ in range(n)]
            self._taken += n
            if self._writer_gone:
                self.dropped += n - final  # (CLOSE is no record)
                return
            if not final and not wait_s and self._backlog_records + n > self._limit:
                self.dropped += n  # the pipe is full and so is the backlog: drop, never wait
                return
            try:
                frame = self._encoder.encode(batch)
            except Exception:  # an event field that does not pickle: as its text, like the writer's str()
                try:
                    frame = self._encoder.encode([_picklable(item) for item in batch])
                except Exception as exc:
                    self.dropped += n - final
                    self.error = self.error or f"records that do not pickle: {type(exc).__name__}: {exc}"
                    log.error("%s: %s", self.folder, self.error)
                    return
            self._backlog.append([memoryview(frame), n])
            self._backlog_records += n
            self.batches += 1
        self._pump()
        if wait_s > 0 and self._backlog:
            self._wait_for_pipe(wait_s)

    def _pump(self) -> None:
        """Write the backlog into the pipe until it is empty or the pipe is full."""
        backlog = self._backlog
        while backlog:
            entry = backlog[0]
            view = entry[0]
            try:
                written = os.write(self._w_fd, view)
            except BlockingIOError:
                return
            except OSError as exc:  # EPIPE: the writer process is gone
                self._lost_writer(f"{type(exc).__name__}: {exc}")
                return
            if written < len(view):
                entry[0] = view[written:]
                continue
            backlog.popleft()
            self._backlog_records -= entry[1]

    def _wait_for_pipe(self, limit_s: float) -> None:
        """Lockstep (and close): wait until the backlog is in the pipe, at most ``limit_s``."""
        self.waits += 1
        deadline = time.monotonic() + limit_s
        while self._backlog and not self._writer_gone:
            left = deadline - time.monotonic()
            if left <= 0:
                if self._may_wait:
                    self._may_wait = False
                    log.warning(
                        "the recording writer took no data for %.0f s: the cycle no longer waits for it "
                        "(what does not fit is dropped and counted)",
                        limit_s,
                    )
                return
            select.select([], [self._w_fd], [], min(left, 0.5))
            self._pump()

    def _lost_writer(self, why: str) -> None:
        """The writer process is gone: say so; what is held here, and all after it, is dropped."""
        if self._writer_gone:
            return
        self._writer_gone = True
        self.dropped += self._backlog_records
        self._backlog.clear()
        self._backlog_records = 0
        if self.error is None:
            self.error = (
                f"the recording writer process (pid {self.writer_pid}) ended during the trial ({why}): "
                "the run folder ends there, every record after it is dropped"
            )
        log.error("%s: %s", self.folder, self.error)

    # ------------------------------------------------------------ the back-channel thread

    def _run(self, data_fd: int, back_w: Any, config: dict[str, Any]) -> None:
        """Start the writer (off the trial's path), then read its reports; between them, send
        a batch that is due when the cycle has not (a stalled or finished cycle). The back
        channel is this thread's: it closes it when it ends."""
        try:
            self._serve(data_fd, back_w, config)
        finally:
            self._reported.set()
            self._back.close()
            self._alarm.close()

    def _serve(self, data_fd: int, back_w: Any, config: dict[str, Any]) -> None:
        try:
            self.writer_pid = start_writer(data_fd, back_w.fileno(), config)
        except Exception as exc:
            self.error = f"the recording writer process did not start: {type(exc).__name__}: {exc}"
            log.error("%s: %s", self.folder, self.error)
            return
        finally:
            os.close(data_fd)  # the writer has its own copies now (or never will): EOF is its end
            back_w.close()
            self._started.set()
        back, alarm = self._back, self._alarm
        # The backstop only for a cycle that has stopped sending (a stall, the end of a trial):
        # a thread that sent while the cycle runs would take its interpreter lock from it.
        # Even a look at the clock takes that lock, and on a busy machine each wake-up costs
        # the cycle a context switch or two (the GIL's hand-over) and often its core for a
        # while. So the thread sleeps on the alarm, which each send sets idle_s ahead: a
        # running cycle (a send every BATCH_PERIOD_S) never lets it go off, a batch left
        # behind is sent idle_s after the last send. Without a working alarm (and as a net
        # under it) the thread wakes by itself: until the queue could be overdue, 2 idle_s
        # after the last send (the bound of a wake-up every idle_s), at least idle_s apart.
        idle_s = self._idle_s
        alarm.arm(idle_s)
        try:
            while True:
                timeout = max(idle_s, self._last_send_s + 2.0 * idle_s - time.monotonic())
                ready = wait_ready([back, alarm.fd] if alarm.ok else [back], 10.0 * timeout if alarm.ok else timeout)
                if back in ready:
                    try:
                        message = pickle.loads(back.recv_bytes())
                    except (EOFError, OSError):
                        break
                    self._on_report(message)
                    continue
                if alarm.fd in ready:
                    alarm.clear()
                if self._closed:
                    continue
                overdue_in = self._last_send_s + idle_s - time.monotonic()
                if overdue_in <= 0.0 and self._q:
                    self._try_send()  # (sets the alarm again)
                else:  # the cycle sent meanwhile (not due yet), or nothing is queued: look again then
                    alarm.arm(overdue_in if overdue_in > 0.0 else idle_s)
        finally:
            if self._final is None and not self._closed:
                with self._send_lock:
                    self._lost_writer("its reports ended")

    def _on_report(self, message: tuple[Any, ...]) -> None:
        what = message[0]
        if what == "publish":
            for item in message[1]:
                for publish in list(self._publishers):
                    try:
                        publish(*item)
                    except Exception:  # a telemetry problem never stops the recording
                        log.exception("publisher %r failed", publish)
                        self._publishers.remove(publish)
        elif what == "error":
            self.error = self.error or message[1]
            log.error("recording into %s failed: %s", self.folder, message[1])
        elif what == "stats":
            final = dict(message[1])
            self._writer_cpu_s = float(final.pop("writer_cpu_s", 0.0) or 0.0)
            if final.get("error") and self.error is None:
                self.error = final["error"]
            self._final = final
            self._reported.set()  # the writer's last word: every file is closed, it only exits now

    # ------------------------------------------------------------ closing

    def _end_input(self) -> None:
        """Close the pipe (the writer's end of input); idempotent."""
        fd, self._w_fd = self._w_fd, -1
        if fd >= 0:
            try:
                os.close(fd)
            except OSError:
                pass

    def close(self) -> dict[str, Any]:
        """Send what is left and ``CLOSE``, wait for the writer to finish (``trial.mcap``'s
        summary, every file closed), at most ``close_timeout_s``. Idempotent; returns
        :meth:`stats`."""
        if self._closed:
            return self.stats()
        self._closed = True
        deadline = time.monotonic() + self.close_timeout_s
        self._started.wait(self.close_timeout_s)
        with self._send_lock:
            if self.dropped and not self._writer_gone:
                self._q.append((EVENT, time.time_ns(), "recording_queue_full", {"dropped": self.dropped}))
                self._not_records += 1
            self._q.append((CLOSE,))
            self._not_records += 1
            if self._w_fd >= 0:
                self._send(max(1e-3, deadline - time.monotonic()), final=True)
        self._end_input()
        # The writer's last report comes once it has written and closed every file; its
        # process then only exits (and the back channel ends with it, a few ms later, while
        # the kernel frees its memory): nothing to wait for, the folder is complete.
        self._reported.wait(max(0.0, deadline - time.monotonic()))
        if not self._reported.is_set() and self.writer_pid is not None:
            try:
                os.kill(self.writer_pid, signal.SIGKILL)
            except OSError:  # gone meanwhile
                pass
            self._thread.join(5.0)
            self.error = self.error or (
                f"the recording writer did not finish within {self.close_timeout_s:g} s and was killed: "
                "the end of the recording may be missing, trial.mcap may lack its summary"
            )
            log.error("%s: %s", self.folder, self.error)
        elif self._final is None and self.error is None:
            self.error = "the recording writer process ended without its report"
        if self.dropped:  # data loss is said, not only counted in status.json
            log.warning("%s: the recording dropped %d of %d records", self.folder, self.dropped, self.queued)
        return self.stats()

    def stats(self) -> dict[str, Any]:
        """What was recorded: rows per stream and MCAP messages (the writer's report, at
        close), records queued and dropped, batches sent, the writer's CPU time, the error."""
        final = self._final or {}
        return {
            "cycles": final.get("cycles", 0),
            "force": final.get("force", 0),
            "frames": final.get("frames", 0),
            "events": final.get("events", 0),
            "mcap_messages": final.get("mcap_messages", 0),
            "queued": self.queued,
            "dropped": self.dropped,
            "batches": self.batches,
            "producer_waits": self.waits,
            "writer_cpu_s": round(self._writer_cpu_s, 4),
            "error": self.error,
        }
