"""The DMA as one device: sun and ring controllers driven in one synchronised cycle.

Use it as an async context manager and call :meth:`Actuator.cycle` once per period::

    async with Actuator.from_config(link, cfg) as act:
        res = act.last                      # the first cycle, seen during start-up
        while running:
            tau_sun, tau_ring = controller(res)
            res = await act.cycle(tau_sun, tau_ring)

The cycle (DESIGN.md, "The cycle"; firmware_proto/PROTOCOL.md): the sun controller's
timer sends SYNC(k); both controllers sample and answer FEEDBACK(k); the host answers
with one COMMAND(k) carrying both torques, which must reach the controllers before
SYNC(k+1). ``cycle(tau_sun, tau_ring)`` sends that COMMAND for the cycle of
:attr:`Actuator.last`, then waits for SYNC(k+1) and both FEEDBACK(k+1) and returns them.
Pacing comes from the bus, never from ``asyncio.sleep``.

A cycle never hangs: it returns by its deadline, at the latest ``sync_timeout_s`` after
the SYNC was due (default one period) plus ``feedback_timeout_s`` after a SYNC
(default 0.6 period), with typed events saying what went wrong. A backlog after a pause
is drained once so that the newest SYNC is answered; later arrivals wait for the next
call, so a host that keeps waking late cannot chain one call through many cycles. Nothing is raised
into the caller for a bad frame, a lost frame or a bus error; the events carry them.

Safety: entering streams zero-torque COMMANDs every cycle while it writes the
parameters and enables both controllers (the stream feeds the firmware watchdog, so a
state change never pauses it). On every exit path (return, exception, cancellation,
KeyboardInterrupt) a zero-torque COMMAND and DISABLE to both controllers are sent
synchronously, so no cancellation can skip them; then DISABLE is confirmed from the
heartbeats, with retries, on every exit path, and what could not be confirmed is logged
and kept in :attr:`Actuator.stop_unconfirmed`. Limits (torque, current, velocity) are
enforced here as well as in the firmware: torques are clipped (and reported), a torque
that is not finite (NaN, ±inf) is sent as zero, never as a limit, and a motor above its
velocity limit gets zero torque on both motors.

The pieces: ``events.py`` (the event and result types, all re-exported here),
``limits.py`` (the limit step, shared with the control code), ``cycle.py`` (the sans-IO
cycle assembler that decides which cycle the host is in, and the start-up period
estimate), ``bringup.py`` (the controllers' parameters and state requests at start, the
errors); this module moves frames between the link and the assembler, and runs start-up
and stop.

Units: torques N·m at the motor shafts, positions rad (unwrapped), velocities rad/s,
currents A, times s on the link's clock.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections.abc import Callable

import can

from . import protocol
from .bringup import ActuatorError, ControllerSettings, PeriodMismatch, check_against_protocol, configure_both
from .canbus import BusStateEvent, CanLink, ErrorFrameEvent, ReceiveFailed, SendFailed, TxOverflow
from .config import Config
from .cycle import Assembled, CycleAssembler, estimate_period_s, median_interval_period_s
from .envelope import watchdog_cycles_for
from .events import (
    ActuatorStats,
    BusErrorEvent,
    BusOff,
    CommandRecord,
    ControllerFaulted,
    CurrentLimitExceeded,
    CycleEvent,
    CycleResult,
    CycleTiming,
    DeadlineMissed,
    HeartbeatLost,
    LateCommand,
    LateFeedback,
    LimitClipped,
    MissingFeedback,
    MotorFeedback,
    NoSync,
    StateChanged,
    VelocityLimitExceeded,
)
from .limits import ActuatorLimits, MotorLimits, limit_torques
from .motor import MotorController, MotorError
from .protocol import ControllerState, FeedbackStatus, FunctionCode
from .rt import gc_disabled, gc_paused, timer_resolution_s

_FB_FAULT = int(FeedbackStatus.FAULT)

log = logging.getLogger(__name__)

__all__ = [
    "Actuator",
    "ActuatorError",
    "ActuatorLimits",
    "ActuatorStats",
    "BusErrorEvent",
    "BusOff",
    "CommandRecord",
    "ControllerFaulted",
    "CurrentLimitExceeded",
    "CycleEvent",
    "CycleResult",
    "CycleTiming",
    "DeadlineMissed",
    "HeartbeatLost",
    "LateCommand",
    "LateFeedback",
    "LimitClipped",
    "MissingFeedback",
    "MotorFeedback",
    "MotorLimits",
    "NoSync",
    "PeriodMismatch",
    "StateChanged",
    "TxOverflow",
    "VelocityLimitExceeded",
]


_SYNC_ID = protocol.frame_id(FunctionCode.SYNC)
_M = protocol.CYCLE_MODULUS
_NAN = math.nan
#: how often DISABLE is sent while waiting for the heartbeats to confirm it, on exit
STOP_ATTEMPTS = 3


class Actuator:
    """Sun and ring as one device over one link. See the module docstring.

    :param link: the CAN link both controllers are on.
    :param sun, ring: their proxies (on the same link).
    :param limits: host-side limits, also written to the controllers at start.
    :param period_s: the sampling period the sun controller's SYNC runs at, s.
    :param watchdog_cycles: firmware watchdog length written at start (3..255).
    :param heartbeat_period_ms: controller heartbeat period written at start.
    :param feedback_timeout_s: how long after a SYNC both FEEDBACKs may take (default
        0.6 period).
    :param sync_timeout_s: how long after it was due a SYNC may take (default one period:
        answering a late SYNC beats reporting it missing, and a SYNC later than that is
        followed by the next one anyway).
    :param startup_timeout_s: the whole start-up (first SYNC, parameters, enable), s.
    :param param_timeout_s: per parameter request during start-up, s.
    :param pause_gc: keep the cyclic garbage collector out of the cycles while the
        actuator is open, automatic collection back on at exit, so it runs between trials.
        On a real-time link :func:`dmadrive.rt.gc_paused` (one collection and a freeze at
        the start, so no collection falls in a cycle); on a stepped link, which has no
        deadline, :func:`dmadrive.rt.gc_disabled` (no collection at the start: a full one
        per trial would cost more than the trial's own collections, which it saves).
        Default: on.
    """

    def __init__(
        self,
        link: CanLink,
        sun: MotorController,
        ring: MotorController,
        limits: ActuatorLimits,
        period_s: float,
        *,
        watchdog_cycles: int = 20,
        hold_cycles: int = 2,
        heartbeat_period_ms: int = 100,
        feedback_timeout_s: float | None = None,
        sync_timeout_s: float | None = None,
        startup_timeout_s: float = 1.0,
        param_timeout_s: float = 0.1,
        pause_gc: bool = True,
    ) -> None:
        if not (math.isfinite(period_s) and period_s > 0):
            raise ValueError(f"period_s: must be > 0, got {period_s!r}")
        if sun.link is not link or ring.link is not link:
            raise ValueError("sun and ring must be proxies on the actuator's link")
        if sun.node_id == ring.node_id:
            raise ValueError(f"sun and ring must have different node ids, both are {sun.node_id}")
        self.link = link
        self.sun = sun
        self.ring = ring
        self.limits = limits
        self.period_s = period_s
        self.feedback_timeout_s = 0.6 * period_s if feedback_timeout_s is None else feedback_timeout_s
        self.sync_timeout_s = period_s if sync_timeout_s is None else sync_timeout_s
        if not self.feedback_timeout_s > 0 or not self.sync_timeout_s >= 0:
            raise ValueError("feedback_timeout_s must be > 0 and sync_timeout_s >= 0")
        self.startup_timeout_s = startup_timeout_s
        self.param_timeout_s = param_timeout_s
        self.watchdog_cycles = int(watchdog_cycles)
        self.hold_cycles = int(hold_cycles)  # the firmware's torque lease (PROTOCOL.md, "Envelope")
        self.heartbeat_period_ms = int(heartbeat_period_ms)
        check_against_protocol(
            limits, ControllerSettings(self.watchdog_cycles, self.heartbeat_period_ms, self.hold_cycles)
        )
        self.stats = ActuatorStats()
        self._last: CycleResult | None = None
        self._settle_pending = False
        #: which cycle the host is in (sans-IO; see cycle.py)
        self.assembler = CycleAssembler(
            sun.node_id, ring.node_id, period_s, self.feedback_timeout_s, self.sync_timeout_s, self.stats
        )
        self._unwrap = {sun.node_id: protocol.PositionUnwrapper(), ring.node_id: protocol.PositionUnwrapper()}
        self._fb_sun_id = protocol.frame_id(FunctionCode.FEEDBACK, sun.node_id)
        self._fb_ring_id = protocol.frame_id(FunctionCode.FEEDBACK, ring.node_id)
        # frames the motor proxies handle through their link listeners
        self._proxy_ids = frozenset(
            protocol.frame_id(kind, m.node_id)
            for m in (sun, ring)
            for kind in (FunctionCode.HEARTBEAT, FunctionCode.PARAM_REPLY)
        )
        self._decoder = protocol.Decoder()
        self._subscribers: list[Callable[[CycleResult], None]] = []
        self._open = False
        self._closed = False
        #: after exit: the controllers that did not confirm DISABLE (see _confirm_disabled)
        self.stop_unconfirmed: list[str] = []
        #: the SYNC period seen during start-up, s (NaN until then, or if too few cycles)
        self.measured_period_s = _NAN
        self._pause_gc = bool(pause_gc)
        self._gc: contextlib.ExitStack | None = None

    # ---------------------------------------------------------------- construction

    @classmethod
    def from_config(cls, link: CanLink, cfg: Config, *, period_s: float | None = None, **kwargs: object) -> Actuator:
        """Both proxies and the actuator from a :class:`~dmadrive.config.Config`
        (node ids, limits, watchdog and heartbeat settings; period from the experiment
        section unless ``period_s`` is given)."""
        c = cfg.controller
        period = cfg.experiment.period_s if period_s is None else period_s
        # the watchdog is configured in ms, the same time at every period; the wire counts cycles
        watchdog = (
            c.watchdog_cycles
            if c.watchdog_cycles is not None
            else watchdog_cycles_for(c.watchdog_ms, period, c.hold_cycles)
        )
        sun = MotorController(link, cfg.actuator.sun.node_id, "sun", heartbeat_timeout_s=c.heartbeat_timeout_s)
        ring = MotorController(link, cfg.actuator.ring.node_id, "ring", heartbeat_timeout_s=c.heartbeat_timeout_s)
        limits = ActuatorLimits.from_config(cfg)
        return cls(
            link,
            sun,
            ring,
            limits,
            period,
            watchdog_cycles=watchdog,
            hold_cycles=c.hold_cycles,
            heartbeat_period_ms=round(c.heartbeat_period_s * 1e3),
            **kwargs,  # type: ignore[arg-type]
        )

    # ---------------------------------------------------------------- public state

    @property
    def last(self) -> CycleResult:
        """The latest :class:`CycleResult` (from start-up until the first ``cycle()``)."""
        if self._last is None:
            raise ActuatorError("the actuator has not started: use `async with actuator:`")
        return self._last

    def subscribe(self, callback: Callable[[CycleResult], None]) -> Callable[[], None]:
        """Call ``callback(result)`` with every :class:`CycleResult`, start-up included.

        The cycle calls it synchronously and never awaits it, so it must be cheap and
        non-blocking: append to a ``collections.deque`` or ``queue.put_nowait`` and do
        the work elsewhere (a recorder task, the telemetry publisher). An exception is
        logged and counted in ``stats.subscriber_errors``, never propagated. Returns a
        function that unsubscribes.
        """
        self._subscribers.append(callback)

        def unsubscribe() -> None:
            if callback in self._subscribers:
                self._subscribers.remove(callback)

        return unsubscribe

    # ---------------------------------------------------------------- the cycle

    async def cycle(self, tau_sun_nm: float, tau_ring_nm: float) -> CycleResult:
        """Send the torques for the cycle of :attr:`last`, wait for the next cycle and
        return it. See the module docstring; never raises for a bus problem."""
        # One coroutine, not a check awaiting the cycle's own: each level is ~0.7 k machine
        # instructions per cycle. Start-up runs its zero-torque cycles through here too.
        if not self._open:
            raise ActuatorError("cycle() outside `async with actuator:` (not started, or already stopped)")
        prev = self._last
        assert prev is not None
        events: list[CycleEvent] = []
        lim = self.limits
        (tau_sun, tau_ring), over = limit_torques(
            tau_sun_nm, tau_ring_nm, lim, (("sun", prev.sun, lim.sun), ("ring", prev.ring, lim.ring)), events
        )
        if over:
            self.stats.velocity_limited += 1
        frame = protocol.encode(protocol.Command(prev.cycle, tau_sun, tau_ring))
        sent = self.link.send(frame)
        t_cmd = frame.timestamp
        command = CommandRecord(prev.cycle, tau_sun, tau_ring, t_cmd, sent)
        if not self.link.stepped:  # (a stepped link's stats need no settling: see _settle_stats)
            self._settle_stats()
        asm = self.assembler
        # begin() uses now_s only while no SYNC is due yet (expected_sync_s NaN): read the
        # clock for it only then, not every cycle.
        expected = asm.expected_sync_s
        now_s = self.link.clock.now() if expected != expected else _NAN
        asm.begin(prev.cycle + 1, command_cycle=prev.cycle, command_s=t_cmd, now_s=now_s)
        done = await self._collect(events)
        return self._finish(done, command, t_cmd - prev.timing.feedback_s)

    def _settle_stats(self) -> None:
        """Size the frames for the bus load (~10 µs each) while the cycle is idle.

        Not right after the COMMAND: on a thread-based bus the receiving side (python-can's
        reader, or an in-process simulated controller) needs the interpreter then, so
        this work would delay the COMMAND's delivery. Halfway to the next SYNC instead.

        A stepped link has no deadline to protect: its stats size their frames in batches
        of 256 (and on every read of the bus load), which saves a call per cycle."""
        if self.link.stepped:
            return
        if self._settle_pending:
            return
        self._settle_pending = True
        delay = 0.5 * self.period_s
        asyncio.get_running_loop().call_later(delay, self._settle_now)

    def _settle_now(self) -> None:
        self._settle_pending = False
        self.link.stats.settle()

    async def _collect(self, events: list[CycleEvent]) -> Assembled:
        """Feed the assembler from the link until its cycle is complete and nothing newer
        is queued, or its deadline passes. ``events`` (this call's so far) go first.

        Past its deadline the wait looks once at everything that has arrived (a backlog
        after a pause) and moves on to the newest cycle in it; then it finishes that cycle
        by that cycle's deadline, and a frame of a still newer cycle is put back for the
        next call. Chasing later arrivals instead chained one ``cycle()`` through cycle
        after cycle for as long as the host kept waking late, with a controller silent
        (seen for 5 s on a loaded machine). A stepped link has no such race (its clock
        waits for the host), so lockstep trials are unchanged."""
        link = self.link
        now = link.clock.now
        asm = self.assembler
        stepped = link.stepped  # a stepped bus holds nothing outside the link's queue
        late = False  # past the deadline, and the arrivals have been looked at
        free = 0  # frames of that look still to take freely (they may move the wait on)
        while True:
            if asm.complete:
                # Complete; but if the host is behind, newer cycles wait in the queue (or
                # still in the interface): take what is there so that we answer the
                # newest SYNC, not a stale one.
                if not link._queue and (stepped or late or not link.take_ready()):  # link.pending, inline
                    break
                frame = await link.recv(0)
            else:
                remaining = asm.deadline_s - now()
                frame = await link.recv(remaining if remaining > 0 else 0)
                if frame is None:
                    # Past the deadline after a pause, what arrived meanwhile may still be
                    # in the interface: take it before calling the cycle missing.
                    if not stepped and not late and link.take_ready():
                        continue
                    if remaining <= 0 or now() >= asm.deadline_s:
                        break
                    continue
            if frame is None:
                break
            if not stepped:
                if not late:
                    if now() > asm.deadline_s:
                        late = True
                        link.take_ready()
                        free = link.pending
                elif free > 0:
                    free -= 1
                elif self._newer(frame):
                    link.unread(frame)
                    break
            self._take(frame)
        done = asm.finish()
        if events:
            done.events[:0] = events
        return done

    def _newer(self, frame: can.Message) -> bool:
        """Whether ``frame`` is a SYNC or FEEDBACK of a cycle after the one waited for."""
        aid = frame.arbitration_id
        if aid != _SYNC_ID and aid != self._fb_sun_id and aid != self._fb_ring_id:
            return False
        try:
            msg = protocol.decode(frame)
        except protocol.DecodeError:
            return False
        if not isinstance(msg, protocol.Sync | protocol.Feedback):
            return False
        return protocol.cycle_delta(msg.cycle, self.assembler.target) > 0

    def _take(self, frame: can.Message) -> None:
        """Hand one received frame to the assembler (or count it)."""
        aid = frame.arbitration_id
        # _decode inline for the cycle's own frames (three or four a cycle)
        if aid == _SYNC_ID:
            try:
                msg = protocol.decode(frame)
            except protocol.DecodeError:
                self.link.stats.decode_errors += 1
                return
            if isinstance(msg, protocol.Sync):
                self.assembler.sync(msg.cycle, frame.timestamp)
            return
        if aid == self._fb_sun_id or aid == self._fb_ring_id:
            try:
                msg = protocol.decode(frame)
            except protocol.DecodeError:
                self.link.stats.decode_errors += 1
                return
            if isinstance(msg, protocol.Feedback):
                self.assembler.feedback("sun" if aid == self._fb_sun_id else "ring", msg, frame.timestamp)
            return
        if aid in self._proxy_ids:
            return  # heartbeats and parameter replies: the proxies' listeners have them
        if self._decoder.decode(frame) is None and self._decoder.last_error is not None:
            self.stats.foreign_frames += 1

    def _decode(self, frame: can.Message) -> protocol.Message | None:
        try:
            return protocol.decode(frame)
        except protocol.DecodeError:
            self.link.stats.decode_errors += 1
            return None

    def _finish(self, done: Assembled, command: CommandRecord | None, latency_s: float) -> CycleResult:
        events = done.events
        now = self.link.clock.now()
        stats = self.stats
        sun = self._feedback(self.sun, done.sun, done.sun_s, self.limits.sun, events)
        ring = self._feedback(self.ring, done.ring, done.ring_s, self.limits.ring, events)
        for motor in (self.sun, self.ring):
            # check_heartbeat acts only on a silence over the timeout: its test, inline (the
            # same expression, so NaN acts too), spares the call in a cycle after a heartbeat.
            last = motor.last_heartbeat_s
            if last is None or not now - last <= motor.heartbeat_timeout_s:
                motor.check_heartbeat(now)
            if motor._events:
                events.extend(motor.take_events())
        if self.link._events:
            self._link_events(events)
        timing = CycleTiming(
            done.sync_s,
            done.feedback_s,
            command.sent_s if command is not None else _NAN,
            latency_s,
            done.deadline_s,
            now,
        )
        result = CycleResult(done.cycle, sun, ring, command, timing, tuple(events))
        stats.cycles += 1
        if events:
            self._count(events)
        self._last = result
        for cb in self._subscribers:
            try:
                cb(result)
            except Exception:
                stats.subscriber_errors += 1
                log.exception("cycle subscriber %r failed", cb)
        return result

    def _feedback(
        self,
        motor: MotorController,
        fb: protocol.Feedback | None,
        t: float,
        lim: MotorLimits,
        events: list[CycleEvent],
    ) -> MotorFeedback | None:
        if fb is None:
            return None  # the assembler has reported it missing
        if int(fb.status) & _FB_FAULT:  # int: an IntFlag ``&`` builds a member per call
            motor.note_feedback_fault()
        if abs(fb.current_a) > lim.current_a:
            events.append(CurrentLimitExceeded(motor.node_id, motor.role, fb.current_a, lim.current_a))
        position = self._unwrap[motor.node_id].update(fb.position_rad)
        return MotorFeedback(motor.node_id, fb.cycle, position, fb.velocity_rad_s, fb.current_a, fb.status, t)

    def _link_events(self, events: list[CycleEvent]) -> None:
        for ev in self.link.take_events():
            if isinstance(ev, ErrorFrameEvent):
                bus_event = BusOff if ev.bus_off else BusErrorEvent
                events.append(bus_event(ev.timestamp_s, ev.description))
            elif isinstance(ev, BusStateEvent):
                if ev.bus_off:
                    events.append(BusOff(ev.timestamp_s, f"bus state {ev.state.name}"))
                elif ev.error_passive:
                    events.append(BusErrorEvent(ev.timestamp_s, "error passive"))
            elif isinstance(ev, SendFailed):
                events.append(BusErrorEvent(ev.timestamp_s, f"send of 0x{ev.arbitration_id:03X} failed: {ev.error}"))
            elif isinstance(ev, ReceiveFailed):
                events.append(BusErrorEvent(ev.timestamp_s, f"receive failed: {ev.error}"))
            elif isinstance(ev, TxOverflow):
                events.append(ev)

    def _count(self, events: list[CycleEvent]) -> None:
        s = self.stats
        for e in events:
            if isinstance(e, MissingFeedback):
                s.missing_feedback += 1
            elif isinstance(e, LateCommand):
                s.late_commands += 1
            elif isinstance(e, LimitClipped):
                s.limit_clipped += 1
            elif isinstance(e, BusOff):
                s.bus_off += 1
            elif isinstance(e, BusErrorEvent):
                s.bus_errors += 1
            elif isinstance(e, TxOverflow):
                s.tx_overflows += 1

    # ---------------------------------------------------------------- start and stop

    async def __aenter__(self) -> Actuator:
        if self._open or self._closed:
            raise ActuatorError("an Actuator is entered once")
        self.link.start()
        if not self.link.stepped:
            _warn_coarse_timers(self.period_s)
        # Frames from before this actuator are stale: what the interface holds too (a
        # bench pipe fills while the host starts up; its frames are from the past).
        self.link.take_ready()
        self.link.flush()
        self._open = True
        if self._pause_gc:
            # Before the first cycle: in real time the one collection happens now, not mid-trial.
            self._gc = contextlib.ExitStack()
            self._gc.enter_context(gc_disabled() if self.link.stepped else gc_paused())
        try:
            await self._start()
        except BaseException:
            self._open = False
            self._closed = True
            self.make_safe()
            try:
                await self._confirm_disabled()
            finally:
                self._resume_gc()
            raise
        return self

    def _resume_gc(self) -> None:
        if self._gc is not None:
            # The frames the link's stats hold unsized (a stepped link's whole run) let go
            # first: the collector, back on, would otherwise walk them all at its next pass.
            try:
                self.link.stats.release_frames()
            finally:
                self._gc.close()
                self._gc = None

    async def _start(self) -> None:
        link = self.link
        deadline = link.clock.now() + self.startup_timeout_s
        # Ask both for their state now (a STATE_REQUEST is answered by a HEARTBEAT at
        # once); DISABLE is harmless in every state and leaves no motor enabled from
        # a previous run.
        self.sun.disable()
        self.ring.disable()
        await self._first_cycle(deadline)
        setup = asyncio.ensure_future(
            configure_both(
                ((self.sun, self.limits.sun), (self.ring, self.limits.ring)),
                ControllerSettings(self.watchdog_cycles, self.heartbeat_period_ms, self.hold_cycles),
                period_s=self.period_s,
                param_timeout_s=self.param_timeout_s,
                deadline=deadline,
            )
        )
        syncs: list[tuple[float, int]] = [(self.last.timing.sync_s, self.last.cycle)]
        try:
            while not setup.done():
                res = await self.cycle(0.0, 0.0)  # (open since __aenter__ began)
                self._check_startup(res, deadline)
                if res.timing.sync_s == res.timing.sync_s:
                    syncs.append((res.timing.sync_s, res.cycle))
            setup.result()
            self._check_period(syncs)
        finally:
            if not setup.done():
                setup.cancel()
            # retrieve its outcome, so that an error raised meanwhile is not reported twice
            await asyncio.gather(setup, return_exceptions=True)

    async def _first_cycle(self, deadline: float) -> None:
        """Wait for a SYNC and both FEEDBACKs of one cycle, whatever its number."""
        link = self.link
        now = link.clock.now
        sync_s = _NAN
        while True:
            remaining = deadline - now()
            if remaining <= 0:
                break
            frame = await link.recv(remaining)
            if frame is None:
                continue
            if frame.arbitration_id == _SYNC_ID:
                msg = self._decode(frame)
                if isinstance(msg, protocol.Sync):
                    sync_s = frame.timestamp
                    self.assembler.begin_at_sync(msg.cycle, sync_s)
                    break
        if sync_s != sync_s:
            raise ActuatorError(
                f"no SYNC from the sun controller ({self.sun.name}) within {self.startup_timeout_s:g} s: "
                f"is it powered, on this bus, at this bit rate? ({link.bus.channel_info})"
            )
        self._finish(await self._collect([]), None, _NAN)

    def _check_startup(self, res: CycleResult, deadline: float) -> None:
        for e in res.events:
            if isinstance(e, ControllerFaulted):
                motor = self.sun if e.node_id == self.sun.node_id else self.ring
                raise ActuatorError(f"start-up failed: {motor.name} faulted ({_faults(e.faults)})")
            if isinstance(e, BusOff):
                raise ActuatorError(f"start-up failed: bus-off ({e.description})")
        # Every wait of the set-up ends by the deadline with its own, more precise error;
        # this is the backstop should one not.
        if self.link.clock.now() > deadline + max(10 * self.period_s, 0.05):
            raise ActuatorError(f"start-up did not finish within {self.startup_timeout_s:g} s")

    def _check_period(self, syncs: list[tuple[float, int]]) -> None:
        """The SYNCs must come at the period this actuator was built for: its deadlines,
        and the experiment's control law, depend on it. ``syncs``: (arrival, counter).

        Judged by :func:`~dmadrive.cycle.estimate_period_s`, from the counters and the
        least delayed arrivals: a burst of SYNCs queued behind a paused host is not a
        period."""
        measured = estimate_period_s(syncs, self.period_s)
        if measured != measured:
            return
        self.measured_period_s = measured
        # SYNCs faster than configured are a configuration mistake (1 vs 2 vs 5 ms): every
        # deadline would be wrong. Slower can also be a simulated bench on a loaded machine
        # slipping (its ticks come late); that is reported, the experiment decides.
        if measured < 0.7 * self.period_s:
            second = median_interval_period_s(syncs, self.period_s)
            if not second < 0.7 * self.period_s:
                # The two estimates disagree: arrivals too bunched to judge. Not a
                # configuration mistake we can prove; the cycle's deadlines will tell.
                log.warning(
                    "SYNC period unclear during start-up (%.3g ms by the least delayed SYNCs, %.3g ms by the "
                    "median interval); the actuator was set up for %.3g ms",
                    measured * 1e3,
                    second * 1e3,
                    self.period_s * 1e3,
                )
                return
            raise PeriodMismatch(
                f"the SYNC period on the bus is {measured * 1e3:.3g} ms (measured during start-up), "
                f"but the actuator was set up for {self.period_s * 1e3:.3g} ms: set the same period on both sides"
            )
        if measured > 1.4 * self.period_s:
            log.warning(
                "SYNCs came every %.3g ms during start-up, the actuator was set up for %.3g ms",
                measured * 1e3,
                self.period_s * 1e3,
            )

    async def __aexit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: object) -> None:
        # First and synchronously: nothing below can be cancelled before this is sent.
        self._open = False
        self._closed = True
        self.make_safe()
        # Then confirmed, on every exit path: a normal end, an error, a cancellation (Ctrl-C
        # cancels the task: this await still runs, bounded by its timeouts).
        try:
            await self._confirm_disabled()
        finally:
            self._resume_gc()

    def make_safe(self) -> bool:
        """Send a zero-torque COMMAND and DISABLE to both controllers, now, without
        awaiting anything. Safe to call at any time, any number of times. Returns whether
        python-can accepted every frame (one retry each)."""
        latest = self.assembler.latest_sync_cycle
        cycle = latest if latest is not None else 0
        ok = True
        frames = (
            lambda: self.link.send(protocol.encode(protocol.Command(cycle, 0.0, 0.0))),
            self.sun.disable,
            self.ring.disable,
        )
        for send in frames:
            try:
                if not (send() or send()):
                    ok = False
            except Exception:  # never let one failure skip the others
                log.exception("make_safe: a frame could not be sent")
                ok = False
        if not ok:
            log.error("make_safe: not every zero-torque/DISABLE frame was accepted by the bus")
        return ok

    async def _confirm_disabled(self) -> None:
        """Wait for both heartbeats to say not ENABLED (a STATE_REQUEST is answered at
        once), sending DISABLE again up to :data:`STOP_ATTEMPTS` times. Each controller that
        does not confirm is logged as a warning and named in ``stop_unconfirmed`` rather
        than raised: the torque stream has ended either way, and the firmware watchdog
        zeroes an enabled motor within ``watchdog_cycles``. Bounded: at most
        ``STOP_ATTEMPTS`` × max(50 ms, 5 periods) per controller, both at once."""
        if self.link.closed:
            self._unconfirmed(self.sun, "the link is closed")
            self._unconfirmed(self.ring, "the link is closed")
            return
        timeout = max(0.05, 5 * self.period_s)
        off = (ControllerState.IDLE, ControllerState.FAULT, ControllerState.BOOT)

        async def confirm(motor: MotorController) -> None:
            why = ""
            for attempt in range(STOP_ATTEMPTS):
                if attempt:
                    motor.disable()
                try:
                    await motor.wait_state(*off, timeout_s=timeout)
                    return
                except MotorError as exc:
                    why = str(exc)
                except Exception as exc:  # a broken link: nothing more to wait for
                    why = f"{type(exc).__name__}: {exc}"
                    break
            self._unconfirmed(motor, why)

        try:
            await asyncio.gather(confirm(self.sun), confirm(self.ring))
        except asyncio.CancelledError:
            # Cancelled again while confirming: the DISABLEs are out; say what is not known.
            for motor in (self.sun, self.ring):
                if motor.state is ControllerState.ENABLED and not any(motor.name in u for u in self.stop_unconfirmed):
                    self._unconfirmed(motor, "cancelled while confirming")
            raise

    def _unconfirmed(self, motor: MotorController, why: str) -> None:
        msg = (
            f"{motor.name}: DISABLE not confirmed ({why}); "
            f"its watchdog zeroes the torque within {self.watchdog_cycles} cycles"
        )
        self.stop_unconfirmed.append(msg)
        log.warning("stop: %s", msg)


def _faults(faults: protocol.Fault) -> str:
    return "|".join(f.name or str(int(f)) for f in protocol.Fault if f & faults) or "no fault bits yet"


_warned_coarse_timers = False


def _warn_coarse_timers(period_s: float) -> None:
    """Say once per process when the running loop waits in whole milliseconds while the
    cycle's deadlines are finer: each missing frame then makes the host late."""
    global _warned_coarse_timers
    resolution = timer_resolution_s(asyncio.get_running_loop())
    if _warned_coarse_timers or not resolution > 0.1 * period_s:
        return
    _warned_coarse_timers = True
    log.warning(
        "this event loop waits in steps of %.0f ms (epoll) while the cycle is %.3g ms: a missing frame "
        "makes the host late by up to a step; run it with dmadrive.rt.run() or on dmadrive.rt.new_event_loop()",
        resolution * 1e3,
        period_s * 1e3,
    )
