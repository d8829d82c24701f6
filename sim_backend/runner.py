"""The real-time runner: the simulated bench on any python-can bus, paced by the wall clock.

One thread does everything, in order, every period: wait for the tick on a precise clock
(wait on the bus until shortly before it, then spin on ``time.perf_counter`` polling the
bus — ``sleep`` alone wakes up to a millisecond late), advance the plant, put SYNC and
both FEEDBACKs on the bus, then serve the host's frames as they arrive until the next
tick. A send never waits: a full transmit queue loses the frame (``tx_overflows``).
The bus may be python-can's ``virtual`` interface (in-process), ``socketcan`` on vcan0 or
a real adapter (hardware-in-the-loop), or the socketcand bridge of ``dmadrive sim serve``.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Sequence
from typing import Any

import can

from .core import BenchCore, Plant
from .faults import WireFaults

#: The runner spins (instead of sleeping) for this long before each tick.
SPIN_S = 0.0003


def precise_wait_until(t_s: float, spin_s: float = SPIN_S) -> None:
    """Return at ``time.perf_counter() >= t_s``: sleep most of the way, spin the rest."""
    while True:
        remaining = t_s - time.perf_counter()
        if remaining <= 0:
            return
        if remaining > spin_s:
            time.sleep(remaining - spin_s)


class RealtimeRunner:
    """Runs a :class:`BenchCore` against a python-can bus in a daemon thread.

    ``controllers`` (sun first) are wrapped in a new core unless ``core`` is given. Times
    the core sees are ``time.perf_counter()`` seconds, so the driver's timestamps taken on
    the same machine compare directly.
    """

    def __init__(
        self,
        bus: can.BusABC,
        controllers: Sequence[Any] | None = None,
        period_s: float = 0.001,
        plant: Plant | None = None,
        *,
        core: BenchCore | None = None,
        faults: WireFaults | None = None,
    ) -> None:
        if core is None:
            if controllers is None:
                raise ValueError("RealtimeRunner needs controllers or a core")
            core = BenchCore(controllers, period_s, plant, faults=faults or WireFaults())
        self.core = core
        self.bus = bus
        self.period_s = core.period_s
        #: ticks at which the runner was behind the wall clock, and the total time the
        #: bench's clock slipped against it because of them, s
        self.overruns = 0
        self.slip_s = 0.0
        #: frames the bus refused (transmit queue full): lost, never waited for
        self.tx_overflows = 0
        #: when they happened (time.perf_counter), the latest 100 000
        self.tx_overflow_times: deque[float] = deque(maxlen=100_000)
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._t0 = time.perf_counter()

    def start(self) -> RealtimeRunner:
        if self._thread is not None:
            raise RuntimeError("runner already started")
        self._thread = threading.Thread(target=self._run, name="dmadrive-sim-bench", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None

    def __enter__(self) -> RealtimeRunner:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _send_all(self, frames: Sequence[can.Message]) -> None:
        for f in frames:
            try:
                self.bus.send(f)
            except can.CanError:
                # A full TX queue (a real adapter's, or the bench pipe when the host does
                # not read): the frame is lost, like on hardware, and the clock goes on.
                self.tx_overflows += 1
                self.tx_overflow_times.append(time.perf_counter())

    @property
    def plant_epoch_s(self) -> float:
        """``time.perf_counter()`` at plant time 0, moved by every slip: plant (and PRMS
        device) time t happened at wall time ``plant_epoch_s + t``."""
        return self._t0

    def _run(self) -> None:
        core, period = self.core, self.period_s
        self._t0 = time.perf_counter()
        core._t_s = self._t0  # the plant starts now
        self._send_all(core.poll(self._t0))
        k = 1
        next_tick = self._t0 + period
        try:
            while not self._stop.is_set():
                # Serve the host until just before the tick.
                while True:
                    now = time.perf_counter()
                    remaining = next_tick - now - SPIN_S
                    if remaining <= 0:
                        break
                    try:
                        msg = self.bus.recv(timeout=min(remaining, 0.05))
                    except can.CanOperationError as exc:
                        # The wire is gone (the host closed its end of a pipe, an adapter
                        # was unplugged): the bench stops, as a device would go quiet.
                        self.error = exc
                        return
                    if msg is not None and not msg.is_error_frame:
                        self._send_all(core.deliver(msg, time.perf_counter()))
                    self._send_all(core.due_late_frames(time.perf_counter()))
                    if self._stop.is_set():
                        return
                # Spin to the tick, still serving the bus: a COMMAND in the last SPIN_S
                # reaches the controllers before their next sample, as on a device whose
                # receive interrupt runs while its timer counts. (Only sleeping here made
                # every COMMAND after period - SPIN_S late: at 2 kHz, 60 % of the period.)
                while time.perf_counter() < next_tick:
                    try:
                        msg = self.bus.recv(timeout=0.0)
                    except can.CanOperationError as exc:
                        self.error = exc
                        return
                    if msg is not None and not msg.is_error_frame:
                        self._send_all(core.deliver(msg, time.perf_counter()))
                self._send_all(core.tick(next_tick, k * period))
                k += 1
                next_tick = self._t0 + k * period
                lag = time.perf_counter() - next_tick
                if lag > 0:
                    # Behind the schedule (a pause of the VM, a starved core). A hardware
                    # timer would never be; a simulated one must not catch up with a burst
                    # of SYNCs (the host sees a period shorter than the real one and cannot
                    # answer them) nor integrate the lost time in one long step (it costs
                    # more than it covers). So the bench's clock slips: the next tick is a
                    # full period from now, and plant time stays continuous.
                    self.overruns += 1
                    self.slip_s += lag + period
                    self._t0 += lag + period
                    next_tick = self._t0 + k * period
        except BaseException as exc:  # surfaced to the owner through .error
            self.error = exc
            raise
