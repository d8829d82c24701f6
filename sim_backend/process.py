"""The real-time bench in its own process, wired to the host by a local packet socket.

In one Python process the bench's precise-clock thread and the host's cycle compete for
one interpreter lock, and on a busy machine each starves the other. In its own process
the bench keeps its clock like a device on the far side of the wire would. The CAN side is
a :class:`PipeBus`: a python-can bus over an ``AF_UNIX``/``SOCK_SEQPACKET`` socket pair,
one frame per packet, with a file descriptor, so python-can's Notifier watches it from the
event loop (no reader thread). Neither side ever blocks in ``send``: a full pipe loses the
frame (:class:`TxQueueFull`), as a full transmit queue does on hardware. The PRMS side is
the bench's usual 127.0.0.1 TCP stream.

:class:`ProcessBench` starts the child (``spawn``, so nothing of the parent's threads or
event loop is inherited), reports the PRMS URL and the bench's plant epoch (shared memory,
updated when the bench's clock slips) and stops it on exit. The child runs SCHED_FIFO
where granted, ignores Ctrl-C (the host stops it) and dies within a second of its host,
even a SIGKILLed one.
"""

from __future__ import annotations

import errno
import multiprocessing as mp
import os
import select
import signal
import socket
import struct
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import can

_RECORD = struct.Struct("<dIBB8s")  # timestamp, id, dlc, flags, data
_EXT, _ERR, _RTR = 1, 2, 4
#: the child reports ready after this many ticks of its bench
WARM_UP_TICKS = 100


class TxQueueFull(can.CanOperationError):
    """The pipe had no room for a frame within the send's timeout; the frame is dropped.

    ``error_code`` is ``errno.ENOBUFS``, what SocketCAN reports for a full transmit queue,
    so the driver's link classifies both the same way (a ``TxOverflow`` event)."""


class PipeBus(can.BusABC):
    """A python-can bus over one end of a ``SOCK_SEQPACKET`` socket pair."""

    def __init__(self, sock: socket.socket, channel: str = "pipe", **kwargs: Any) -> None:
        # Non-blocking: see send. Receives wait in select, never in recv.
        sock.setblocking(False)
        self._sock = sock
        #: frames refused because the pipe was full (the far side not reading)
        self.tx_overflows = 0
        self.channel_info = f"dmadrive bench pipe ({channel})"
        super().__init__(channel=channel, **kwargs)

    def fileno(self) -> int:
        return self._sock.fileno()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Put one frame in the pipe, waiting at most ``timeout`` s for room.

        ``timeout=None`` (python-can's "block") does not wait at all here: this bus is
        written from an event loop and from the bench's clock thread, and a blocking send
        while the other side is itself blocked sending is a deadlock. A full pipe raises
        :class:`TxQueueFull`: the frame is lost, as a real adapter's full transmit queue
        loses it; the caller counts it and goes on.
        """
        flags = (
            (_EXT if msg.is_extended_id else 0)
            | (_ERR if msg.is_error_frame else 0)
            | (_RTR if msg.is_remote_frame else 0)
        )
        data = bytes(msg.data).ljust(8, b"\0")[:8]
        packet = _RECORD.pack(msg.timestamp or 0.0, msg.arbitration_id, msg.dlc, flags, data)
        sock = self._sock
        try:
            sock.send(packet)
            return
        except BlockingIOError:
            pass
        except OSError as exc:
            raise can.CanOperationError(f"bench pipe: {exc}") from exc
        if timeout is not None and timeout > 0:
            deadline = time.perf_counter() + timeout
            while (remaining := deadline - time.perf_counter()) > 0:
                select.select([], [sock], [], remaining)
                try:
                    sock.send(packet)
                    return
                except BlockingIOError:
                    continue
                except OSError as exc:
                    raise can.CanOperationError(f"bench pipe: {exc}") from exc
        self.tx_overflows += 1
        raise TxQueueFull(f"bench pipe: transmit queue full, frame 0x{msg.arbitration_id:03X} dropped", errno.ENOBUFS)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        ready, _, _ = select.select([self._sock], [], [], None if timeout is None else max(0.0, timeout))
        if not ready:
            return None, False
        try:
            rec = self._sock.recv(_RECORD.size)
        except BlockingIOError:
            return None, False
        except OSError as exc:
            raise can.CanOperationError(f"bench pipe: {exc}") from exc
        if len(rec) != _RECORD.size:
            if not rec:
                raise can.CanOperationError("bench pipe closed")
            return None, False
        ts, aid, dlc, flags, data = _RECORD.unpack(rec)
        return can.Message(
            timestamp=ts,
            arbitration_id=aid,
            is_extended_id=bool(flags & _EXT),
            is_error_frame=bool(flags & _ERR),
            is_remote_frame=bool(flags & _RTR),
            dlc=dlc,
            data=data[:dlc] if not flags & _RTR else b"",
        ), False

    def shutdown(self) -> None:
        super().shutdown()
        self._sock.close()


def _child(cfg_json: str, mode: str, sock: socket.socket, ctrl: Any, epoch: Any, parent_pid: int) -> None:
    """The bench process: build the bench, run it in real time, serve until told to stop."""
    import threading

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the host stops us (see ProcessBench.spawn)
    _die_with_parent(parent_pid)

    from dmadrive.config import Config
    from dmadrive.rt import request_fifo

    from .bench import SimBench

    cfg = Config.model_validate_json(cfg_json)
    bench = SimBench(cfg, mode)  # type: ignore[arg-type]
    if cfg.sim.can_interface:
        bus: can.BusABC = can.Bus(interface=cfg.sim.can_interface, channel=cfg.sim.can_channel, bitrate=cfg.can.bitrate)
    else:
        bus = PipeBus(sock)
    # SCHED_FIFO where the system grants it, before the runner's thread starts (it inherits
    # the policy): the simulated controllers keep their clock as devices do.
    scheduling = request_fifo()
    handle = bench.start_realtime(bus)
    stop = threading.Event()

    def publish_epoch() -> None:
        while not stop.wait(0.01):
            epoch.value = handle.runner.plant_epoch_s

    threading.Thread(target=publish_epoch, daemon=True).start()
    # Warm up before reporting ready: the first ticks of a fresh interpreter are slow
    # (first calls, caches), and a host measuring the SYNC period at start would see it.
    import time

    t_end = time.monotonic() + 3.0
    while bench.core.stats.ticks < WARM_UP_TICKS and time.monotonic() < t_end:
        time.sleep(0.01)
    epoch.value = handle.runner.plant_epoch_s
    # Everything built so far lives as long as the bench: out of the collector's scans.
    import gc

    gc.collect()
    gc.freeze()
    try:
        ctrl.send({"prms_url": handle.prms_url, "scheduling": f"bench: {scheduling.message}"})
    except OSError:  # the host went away during our start-up: nothing to serve
        os._exit(0)
    try:
        ctrl.recv()  # anything, or EOF when the parent goes away
    except (EOFError, OSError):
        pass
    stop.set()
    handle.stop()
    bus.shutdown()
    # What only the bench side knows, for the host to read after the run (timing
    # checks): when each COMMAND reached the controllers (on time.perf_counter, which is
    # CLOCK_MONOTONIC and so shared with the host process), the clock slips, the error.
    runner = handle.runner
    report = FinalReport(
        timing_log=list(bench.core.timing_log),
        overruns=runner.overruns,
        tx_overflows=runner.tx_overflows,
        tx_overflow_times=list(runner.tx_overflow_times),
        scheduling=f"bench: {scheduling.message}",
        error=repr(runner.error) if runner.error is not None else None,
    )
    try:
        ctrl.send(report)
    except (OSError, BrokenPipeError):
        pass


def _die_with_parent(parent_pid: int) -> None:
    """End this process when the host goes, even by SIGKILL during its start-up: the
    kernel's parent-death signal on Linux (``prctl(PR_SET_PDEATHSIG)``), and everywhere a
    thread that watches the parent pid (reparented = the parent is gone) as a fallback."""
    import threading

    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent_pid:  # gone before the signal was armed
        os._exit(0)

    def watch() -> None:
        while True:
            time.sleep(0.1)
            if os.getppid() != parent_pid:
                os._exit(0)  # no cleanup to do that the kernel does not: sockets close

    threading.Thread(target=watch, name="dmadrive-bench-parent-watch", daemon=True).start()


_PR_SET_PDEATHSIG = 1


@dataclass
class FinalReport:
    """What the bench process hands back when it stops."""

    #: one :class:`~sim_backend.core.CommandTiming` per SYNC
    timing_log: list[Any] = field(default_factory=list)
    #: ticks at which the bench's clock slipped (the runner woke too late)
    overruns: int = 0
    #: frames the bench could not send because the pipe was full (the host not reading)
    tx_overflows: int = 0
    #: when they happened (time.perf_counter, shared with the host), the latest 100 000
    tx_overflow_times: list[float] = field(default_factory=list)
    #: the bench process's scheduling, one line
    scheduling: str = ""
    #: the runner's error, if it stopped on one
    error: str | None = None


class ProcessBench:
    """A real-time simulated bench in a child process; use as a context manager."""

    def __init__(self, cfg: Any, mode: str, start_timeout_s: float = 30.0) -> None:
        self.cfg = cfg
        self.mode = mode
        self.start_timeout_s = start_timeout_s
        self.host_bus: can.BusABC | None = None
        self.prms_url = ""
        self._proc: Any = None
        self._ctrl: Any = None
        self._epoch: Any = None
        self._host_sock: socket.socket | None = None
        #: the bench process's scheduling, one line (SCHED_FIFO granted or why not)
        self.scheduling = ""
        #: the child's :class:`FinalReport`, once :meth:`stop` has returned (None if it died)
        self.final_report: FinalReport | None = None

    @property
    def plant_epoch_s(self) -> float:
        """``time.perf_counter()`` (system-wide CLOCK_MONOTONIC) at the bench's plant time 0."""
        return float(self._epoch.value)

    def start(self) -> ProcessBench:
        """:meth:`spawn` and :meth:`wait_ready`."""
        self.spawn()
        return self.wait_ready()

    def spawn(self) -> ProcessBench:
        """Start the child; returns at once. Call it from a thread that outlives the bench
        (the event loop's: on Linux the child dies with the thread that spawned it).

        The child ignores SIGINT from its start: Ctrl-C goes to the host, which stops the
        bench; a child interrupted in its own start-up would print a traceback over the
        host's message."""
        ctx = mp.get_context("spawn")
        self._host_sock, bench_sock = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        parent_ctrl, child_ctrl = ctx.Pipe()
        self._epoch = ctx.Value("d", 0.0, lock=False)
        self._proc = ctx.Process(
            target=_child,
            args=(self.cfg.model_dump_json(), str(self.mode), bench_sock, child_ctrl, self._epoch, os.getpid()),
            name="dmadrive-sim-bench",
            daemon=True,
        )
        # An ignored signal stays ignored across exec, and Python then installs no
        # KeyboardInterrupt handler of its own: the child is deaf to Ctrl-C from its first
        # instruction. (signal.signal works in the main thread only; elsewhere the child
        # ignores it once its own code runs.)
        in_main = threading.current_thread() is threading.main_thread()
        old_handler = signal.signal(signal.SIGINT, signal.SIG_IGN) if in_main else None
        try:
            self._proc.start()
        finally:
            if in_main:
                signal.signal(signal.SIGINT, old_handler)
        bench_sock.close()
        child_ctrl.close()
        self._ctrl = parent_ctrl
        return self

    def wait_ready(self) -> ProcessBench:
        """Block until the child's bench runs (it warms up first); may run in any thread."""
        parent_ctrl, host_sock = self._ctrl, self._host_sock
        assert parent_ctrl is not None and host_sock is not None, "spawn() first"
        if not parent_ctrl.poll(self.start_timeout_s):
            self.stop()
            raise RuntimeError(f"the simulated bench process did not start within {self.start_timeout_s:g} s")
        try:
            info = parent_ctrl.recv()
        except (EOFError, OSError):
            code = self._proc.exitcode if self._proc is not None else None
            self.stop()
            raise RuntimeError(f"the simulated bench process ended during its start-up (exit code {code})") from None
        self.prms_url = info["prms_url"]
        self.scheduling = info.get("scheduling", "")
        self._host_sock = None
        if self.cfg.sim.can_interface:
            host_sock.close()
            self.host_bus = can.Bus(
                interface=self.cfg.sim.can_interface, channel=self.cfg.sim.can_channel, bitrate=self.cfg.can.bitrate
            )
        else:
            # What the bench sent while warming up is stale: drop it.
            host_sock.setblocking(False)
            try:
                while host_sock.recv(_RECORD.size):
                    pass
            except BlockingIOError:
                pass
            self.host_bus = PipeBus(host_sock)
        return self

    def stop(self) -> None:
        if self._ctrl is not None:
            try:
                self._ctrl.send("stop")
                if self._ctrl.poll(5.0):
                    report = self._ctrl.recv()
                    if isinstance(report, FinalReport):
                        self.final_report = report
            except (OSError, EOFError):
                pass
        if self._proc is not None:
            self._proc.join(5.0)
            if self._proc.is_alive():
                self._proc.kill()
                self._proc.join(2.0)
            self._proc = None
        if self._ctrl is not None:
            self._ctrl.close()
            self._ctrl = None

    def __enter__(self) -> ProcessBench:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
