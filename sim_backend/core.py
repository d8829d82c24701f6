"""The bench's tick logic, shared by the lockstep bus and the real-time runner (sans-IO).

One :class:`BenchCore` owns the two simulated controllers, the plant and the PRMS frame
source. Time is passed in: the lockstep bus passes virtual time, the real-time runner the
wall clock. Per control period the runner calls, in this order:

1. :meth:`BenchCore.advance` — the plant moves from the previous tick to now with the
   currents the controllers command (and the PRMS device emits its samples of that span);
2. :meth:`BenchCore.tick` — the sun controller's timer puts SYNC on the bus, both
   controllers sample and answer with FEEDBACK, heartbeats fall due; the frames returned
   go on the wire to the host;
3. :meth:`BenchCore.deliver` — for every frame the host sends, whenever it arrives.

Wire-level faults (lost and late frames, error frames, bus-off) are applied by
:class:`~sim_backend.faults.WireFaults` between the core and the wire, so that every
runner injects them the same way.
"""

from __future__ import annotations

import heapq
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import can

from dmadrive import protocol

from .faults import WireFaults


class Plant(Protocol):
    """What the core needs of a plant (see :class:`sim_backend.plant.DmaPlant`)."""

    t_s: float

    def step(self, dt_s: float, force_sample_times_s: Sequence[float] = ()) -> list[float]: ...


class ForceSink(Protocol):
    """Receives the PRMS force samples the plant produced (the simulated PRMS device)."""

    def sample_times_in(self, t0_s: float, t1_s: float) -> Sequence[float]: ...

    def push(self, times_s: Sequence[float], forces_n: Sequence[float]) -> None: ...


@dataclass(slots=True)  # one per tick: a slots instance builds in a third of the time
class CommandTiming:
    """When the COMMAND answering one cycle's SYNC reached the controllers."""

    cycle: int
    sync_s: float
    received_s: float | None = None
    on_time: bool = False


@dataclass
class CoreStats:
    ticks: int = 0
    commands: int = 0
    commands_on_time: int = 0
    commands_late: int = 0
    cycles_without_command: int = 0
    frames_to_host: int = 0
    frames_from_host: int = 0
    frames_on_wire: int = 0
    undecodable_from_host: int = 0


@dataclass
class BenchCore:
    """Two controllers (``controllers[0]`` is the sun, which produces SYNC), a plant, a PRMS sink."""

    controllers: Sequence[Any]
    period_s: float
    plant: Plant | None = None
    force_sink: ForceSink | None = None
    faults: WireFaults = field(default_factory=WireFaults)
    #: called with every frame that goes on the wire (both directions), for candump logs
    wire_tap: Callable[[can.Message], None] | None = None
    cycle: int = 0
    stats: CoreStats = field(default_factory=CoreStats)
    timing_log: deque[CommandTiming] = field(default_factory=lambda: deque(maxlen=100_000))
    _t_s: float = 0.0
    _current: CommandTiming | None = None
    _decoder: protocol.Decoder = field(default_factory=protocol.Decoder)
    _schedule: list[tuple[float, int, Callable[[], None]]] = field(default_factory=list)

    def at(self, t_s: float, action: Callable[[], None]) -> None:
        """Run ``action`` at the first tick at or after plant time ``t_s`` (timed faults)."""
        heapq.heappush(self._schedule, (t_s, len(self._schedule) + id(action) % 1000, action))

    @property
    def t_s(self) -> float:
        return self._t_s

    # -- time ------------------------------------------------------------------------
    def advance(self, now_s: float, plant_t_s: float | None = None) -> None:
        """Move the plant (and the PRMS samples) from the last instant to ``now_s``.

        ``plant_t_s``: the plant time to reach, when the runner keeps a nominal schedule
        (real time: tick k is at exactly k·T in plant time whatever the wall-clock jitter,
        so every step is a whole period and the plant's exact propagators are reused)."""
        if self.plant is None:
            self._t_s = max(self._t_s, now_s)
            return
        plant, sink = self.plant, self.force_sink
        t0 = plant.t_s
        dt = (plant_t_s - t0) if plant_t_s is not None else (now_s - self._t_s)
        if now_s > self._t_s:  # max(self._t_s, now_s), as max decides it (NaN included)
            self._t_s = now_s
        if dt <= 1e-12:
            return
        # Force samples are placed in plant time (which starts at 0), the device's clock.
        times = sink.sample_times_in(t0, t0 + dt) if sink else ()
        forces = plant.step(dt, times)
        if sink is not None and len(times):
            sink.push(times, forces)

    def tick(self, now_s: float, plant_t_s: float | None = None) -> list[can.Message]:
        """The sun's timer fires: SYNC, both FEEDBACKs, due heartbeats. Returns the wire frames."""
        self.advance(now_s, plant_t_s)
        schedule = self._schedule
        if schedule:  # timed faults (the plant's clock is read only when one is pending)
            t_plant = self.plant.t_s if self.plant is not None else now_s
            while schedule and schedule[0][0] <= t_plant + 1e-12:
                heapq.heappop(schedule)[2]()
        # the cycle just ended: answered in time, late, or not at all
        stats, cur = self.stats, self._current
        if cur is not None:
            if cur.on_time:
                stats.commands_on_time += 1
            elif cur.received_s is None:
                stats.cycles_without_command += 1
        sun = self.controllers[0]
        # The sun's timer makes SYNC: a silent sun controller puts none on the wire.
        cycle = self.cycle
        frames: list[can.Message] = [] if sun.silent else [sun.make_sync(cycle)]
        for c in self.controllers:
            frames.extend(c.on_sync(cycle, now_s))
        for c in self.controllers:
            frames.extend(c.poll(now_s))
        self._current = current = CommandTiming(cycle, now_s)
        self.timing_log.append(current)
        self.cycle = (cycle + 1) % protocol.CYCLE_MODULUS
        out = self.faults.to_host(frames, now_s, True)  # tick=True, positionally
        stats.ticks += 1
        self._account(out)
        stats.frames_to_host += len(out)
        return out

    def poll(self, now_s: float) -> list[can.Message]:
        """Heartbeats that fall due between ticks (boot, before SYNC starts)."""
        frames: list[can.Message] = []
        for c in self.controllers:
            frames.extend(c.poll(now_s))
        out = self.faults.to_host(frames, now_s)
        self._account(out)
        return out

    def deliver(self, frame: can.Message, now_s: float) -> list[can.Message]:
        """A frame from the host reached the controllers at ``now_s``; returns their replies."""
        self.stats.frames_from_host += 1
        self.stats.frames_on_wire += 1  # _account for one frame, without its list
        if self.wire_tap is not None:
            self.wire_tap(frame)
        if not self.faults.from_host(frame, now_s):
            return []
        msg = self._decoder.decode(frame)
        if msg is None:
            self.stats.undecodable_from_host += 1
        elif isinstance(msg, protocol.Command):
            self._note_command(msg, now_s)
        replies: list[can.Message] = []
        for c in self.controllers:
            replies.extend(c.handle(frame, now_s, msg))  # decoded once for all (None: they say why)
        out = self.faults.to_host(replies, now_s)
        if out:  # (a COMMAND has no reply: nothing to count or tap)
            self._account(out)
            self.stats.frames_to_host += len(out)
        return out

    def due_late_frames(self, now_s: float) -> list[can.Message]:
        """Frames a late-frame fault held back whose delay has passed."""
        out = self.faults.release(now_s)
        if out:  # (none held, every period without a delay fault: nothing to count or tap)
            self._account(out)
        return out

    # -- bookkeeping -------------------------------------------------------------------
    def _note_command(self, cmd: protocol.Command, now_s: float) -> None:
        self.stats.commands += 1
        cur = self._current
        if cur is not None and cmd.cycle == cur.cycle and cur.received_s is None:
            cur.received_s = now_s
            cur.on_time = True
        else:
            # A COMMAND for an older cycle: the SYNC after it already went out.
            for rec in reversed(self.timing_log):
                if rec.cycle == cmd.cycle and rec.received_s is None:
                    rec.received_s = now_s
                    break
            self.stats.commands_late += 1

    def _account(self, frames: Sequence[can.Message]) -> None:
        # Bus load is the link's to measure (it counts stuffed bits lazily); here only the
        # frame count, and the tap for a candump log.
        self.stats.frames_on_wire += len(frames)
        if self.wire_tap is not None:
            for f in frames:
                self.wire_tap(f)
