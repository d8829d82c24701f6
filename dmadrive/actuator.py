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
(default 0.6 period), with typed events saying what went wrong. Nothing is raised
into the caller for a bad frame, a lost frame or a bus error; the events carry them.

Safety: entering streams zero-torque COMMANDs every cycle while it writes the
parameters and enables both controllers (the stream feeds the firmware watchdog, so a
state change never pauses it). On every exit path (return, exception, cancellation,
KeyboardInterrupt) a zero-torque COMMAND and DISABLE to both controllers are sent
synchronously, so no cancellation can skip them. Limits (torque, current, velocity) are
enforced here as well as in the firmware: torques are clipped (and reported), and a
motor above its velocity limit gets zero torque on both motors.

Units: torques N·m at the motor shafts, positions rad (unwrapped), velocities rad/s,
currents A, times s on the link's clock.
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import can

from . import protocol
from .canbus import BusStateEvent, CanLink, ErrorFrameEvent, ReceiveFailed, SendFailed, TxOverflow
from .config import Config, MotorConfig
from .errors import DmadriveError, UserError
from .motor import ControllerFaulted, HeartbeatLost, MotorController, MotorError, MotorEvent, StateChanged
from .protocol import ControllerState, FeedbackStatus, FunctionCode, Param, StateRequestKind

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
    "StateChanged",
    "TxOverflow",
    "VelocityLimitExceeded",
]


class ActuatorError(DmadriveError):
    """The actuator could not start or stop as asked; raised only after making it safe."""


# --------------------------------------------------------------------------- events


@dataclass(frozen=True, slots=True)
class MissingFeedback:
    """No FEEDBACK(cycle) from this controller by the cycle's feedback deadline."""

    node_id: int
    role: str
    cycle: int


@dataclass(frozen=True, slots=True)
class LateFeedback:
    """A FEEDBACK for an earlier cycle arrived after that cycle had returned."""

    node_id: int
    role: str
    cycle: int


@dataclass(frozen=True, slots=True)
class LateCommand:
    """The COMMAND for ``cycle`` left the host ``late_s`` after SYNC(cycle + 1) reached it,
    so the controllers receive it after their next sample (and ignore it as stale)."""

    cycle: int
    late_s: float


@dataclass(frozen=True, slots=True)
class DeadlineMissed:
    """The host fell behind: SYNCs between ``expected_cycle`` and ``cycle`` passed without a
    COMMAND answering them (``skipped`` cycles); the result is the newest cycle."""

    expected_cycle: int
    cycle: int
    skipped: int


@dataclass(frozen=True, slots=True)
class NoSync:
    """No SYNC for ``expected_cycle`` by its deadline (the sun controller's timer, or the bus)."""

    expected_cycle: int


@dataclass(frozen=True, slots=True)
class BusErrorEvent:
    """Something on the bus went wrong: an error frame, error-passive state, a failed send
    or a failed receiver; ``description`` says which."""

    timestamp_s: float
    description: str


@dataclass(frozen=True, slots=True)
class BusOff:
    """The host's CAN controller reported bus-off: nothing gets through until it recovers."""

    timestamp_s: float
    description: str


@dataclass(frozen=True, slots=True)
class LimitClipped:
    """A requested value was limited before it reached the bus (NaN is applied as 0)."""

    signal: str
    requested: float
    applied: float


@dataclass(frozen=True, slots=True)
class VelocityLimitExceeded:
    """A motor's measured speed exceeded its limit; both torques of this COMMAND are zero."""

    node_id: int
    role: str
    velocity_rad_s: float
    limit_rad_s: float


@dataclass(frozen=True, slots=True)
class CurrentLimitExceeded:
    """A motor's measured current exceeded its limit (the firmware faults at 1.25×)."""

    node_id: int
    role: str
    current_a: float
    limit_a: float


CycleEvent = (
    MissingFeedback
    | LateFeedback
    | LateCommand
    | DeadlineMissed
    | NoSync
    | BusErrorEvent
    | BusOff
    | LimitClipped
    | VelocityLimitExceeded
    | CurrentLimitExceeded
    | TxOverflow
    | MotorEvent
)


# --------------------------------------------------------------------------- results


@dataclass(frozen=True, slots=True)
class MotorFeedback:
    """One controller's sample of one cycle.

    ``position_rad`` is unwrapped (continuous since the actuator started); ``received_s``
    the link-clock arrival time of the FEEDBACK frame.
    """

    node_id: int
    cycle: int
    position_rad: float
    velocity_rad_s: float
    current_a: float
    status: FeedbackStatus
    received_s: float


@dataclass(frozen=True, slots=True)
class CommandRecord:
    """The COMMAND one ``cycle()`` call sent: answering ``cycle``, the torques as applied
    (after limits), when it left, and whether python-can accepted it."""

    cycle: int
    tau_sun_nm: float
    tau_ring_nm: float
    sent_s: float
    sent: bool


@dataclass(frozen=True, slots=True)
class CycleTiming:
    """When things happened, s on the link clock (NaN = did not happen).

    ``sync_s`` arrival of this cycle's SYNC; ``feedback_s`` arrival of the later of the
    two FEEDBACKs; ``command_s`` when this call's COMMAND (answering the previous cycle)
    left; ``latency_s`` = ``command_s`` − the previous cycle's ``feedback_s``, the host's
    reaction time; ``deadline_s`` the latest this call could have returned;
    ``returned_s`` when it did.
    """

    sync_s: float
    feedback_s: float
    command_s: float
    latency_s: float
    deadline_s: float
    returned_s: float


@dataclass(frozen=True, slots=True)
class CycleResult:
    """What one ``cycle()`` call saw: the new cycle's feedback, the command it sent, timing
    and events. ``sun`` / ``ring`` are ``None`` when that FEEDBACK is missing."""

    cycle: int
    sun: MotorFeedback | None
    ring: MotorFeedback | None
    command: CommandRecord | None
    timing: CycleTiming
    events: tuple[CycleEvent, ...]

    @property
    def ok(self) -> bool:
        """Both feedbacks present and nothing went wrong."""
        return self.sun is not None and self.ring is not None and not self.events

    def events_of(self, kind: type) -> list[CycleEvent]:
        return [e for e in self.events if isinstance(e, kind)]


@dataclass
class ActuatorStats:
    """Counts over the actuator's life (start-up cycles included)."""

    cycles: int = 0
    missing_feedback: int = 0
    late_feedback: int = 0
    late_commands: int = 0
    deadline_missed: int = 0
    skipped_cycles: int = 0
    no_sync: int = 0
    limit_clipped: int = 0
    velocity_limited: int = 0
    bus_errors: int = 0
    bus_off: int = 0
    tx_overflows: int = 0
    foreign_frames: int = 0
    subscriber_errors: int = 0


# --------------------------------------------------------------------------- limits


@dataclass(frozen=True, slots=True)
class MotorLimits:
    """One motor's limits and the parameters written to its controller at start.

    ``torque_nm`` is the host's torque limit; the torque actually allowed is also capped
    by ``current_a · torque_constant_nm_per_a`` (see :attr:`max_torque_nm`).
    """

    torque_nm: float
    current_a: float
    velocity_rad_s: float
    torque_constant_nm_per_a: float

    def __post_init__(self) -> None:
        for name in ("torque_nm", "current_a", "velocity_rad_s", "torque_constant_nm_per_a"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name}: must be a finite number > 0, got {v!r}")

    @property
    def max_torque_nm(self) -> float:
        return min(self.torque_nm, self.current_a * self.torque_constant_nm_per_a)

    @classmethod
    def from_config(cls, m: MotorConfig) -> MotorLimits:
        return cls(m.torque_limit_nm, m.current_limit_a, m.velocity_limit_rad_s, m.torque_constant_nm_per_a)


@dataclass(frozen=True, slots=True)
class ActuatorLimits:
    sun: MotorLimits
    ring: MotorLimits


# --------------------------------------------------------------------------- actuator

_SYNC_ID = protocol.frame_id(FunctionCode.SYNC)
_M = protocol.CYCLE_MODULUS
_NAN = math.nan


@dataclass
class _Collect:
    """The state of one wait for a cycle (kept in one object for the receive loop)."""

    target: int
    sync_s: float = _NAN
    started_s: float = _NAN
    sun: protocol.Feedback | None = None
    sun_s: float = _NAN
    ring: protocol.Feedback | None = None
    ring_s: float = _NAN
    events: list[CycleEvent] = field(default_factory=list)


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
        heartbeat_period_ms: int = 100,
        feedback_timeout_s: float | None = None,
        sync_timeout_s: float | None = None,
        startup_timeout_s: float = 1.0,
        param_timeout_s: float = 0.1,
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
        self.heartbeat_period_ms = int(heartbeat_period_ms)
        self._check_against_protocol()
        self.stats = ActuatorStats()
        self._last: CycleResult | None = None
        self._latest_sync_cycle: int | None = None
        self._expected_sync_s = _NAN
        self._deadline_s = _NAN
        self._settle_pending = False
        self._reported_missing: dict[int, int] = {}  # node_id -> last cycle reported missing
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

    # ---------------------------------------------------------------- construction

    @classmethod
    def from_config(cls, link: CanLink, cfg: Config, *, period_s: float | None = None, **kwargs: object) -> Actuator:
        """Both proxies and the actuator from a :class:`~dmadrive.config.Config`
        (node ids, limits, watchdog and heartbeat settings; period from the experiment
        section unless ``period_s`` is given)."""
        c = cfg.controller
        sun = MotorController(link, cfg.actuator.sun.node_id, "sun", heartbeat_timeout_s=c.heartbeat_timeout_s)
        ring = MotorController(link, cfg.actuator.ring.node_id, "ring", heartbeat_timeout_s=c.heartbeat_timeout_s)
        limits = ActuatorLimits(MotorLimits.from_config(cfg.actuator.sun), MotorLimits.from_config(cfg.actuator.ring))
        return cls(
            link,
            sun,
            ring,
            limits,
            cfg.experiment.period_s if period_s is None else period_s,
            watchdog_cycles=c.watchdog_cycles,
            heartbeat_period_ms=round(c.heartbeat_period_s * 1e3),
            **kwargs,  # type: ignore[arg-type]
        )

    def _check_against_protocol(self) -> None:
        """Refuse limits the wire cannot carry now, not at the first cycle."""
        for role, lim in (("sun", self.limits.sun), ("ring", self.limits.ring)):
            field_name = "TauSun" if role == "sun" else "TauRing"
            try:
                protocol.check_range(protocol.Command(0, lim.max_torque_nm, 0.0) if role == "sun" else protocol.Command(0, 0.0, lim.max_torque_nm))
            except protocol.OutOfRange as exc:
                raise UserError(
                    f"actuator.{role}.torque_limit_nm: {lim.max_torque_nm:g} N·m exceeds COMMAND.{field_name} "
                    f"range [{exc.minimum:g}, {exc.maximum:g}] N·m"
                ) from None
            for param, value, name in (
                (Param.CURRENT_LIMIT_A, lim.current_a, "current_limit_a"),
                (Param.TORQUE_CONSTANT_NM_PER_A, lim.torque_constant_nm_per_a, "torque_constant_nm_per_a"),
                (Param.VELOCITY_LIMIT_RAD_S, lim.velocity_rad_s, "velocity_limit_rad_s"),
            ):
                self._check_param(param, value, f"actuator.{role}.{name}")
        self._check_param(Param.WATCHDOG_CYCLES, self.watchdog_cycles, "controller.watchdog_cycles")
        self._check_param(Param.HEARTBEAT_PERIOD_MS, self.heartbeat_period_ms, "controller.heartbeat_period_s (in ms)")

    @staticmethod
    def _check_param(param: Param, value: float, name: str) -> None:
        lo, hi, unit = protocol.param_range(param)
        if not lo <= value <= hi:
            raise UserError(f"{name}: must be in [{lo:g}, {hi:g}] {unit} for the controller, got {value!r}")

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
        if not self._open:
            raise ActuatorError("cycle() outside `async with actuator:` (not started, or already stopped)")
        return await self._cycle(tau_sun_nm, tau_ring_nm)

    async def _cycle(self, tau_sun_nm: float, tau_ring_nm: float) -> CycleResult:
        prev = self._last
        assert prev is not None
        events: list[CycleEvent] = []
        tau_sun, tau_ring = self._limit(tau_sun_nm, tau_ring_nm, prev, events)
        frame = protocol.encode(protocol.Command(prev.cycle, tau_sun, tau_ring))
        sent = self.link.send(frame)
        t_cmd = frame.timestamp
        command = CommandRecord(prev.cycle, tau_sun, tau_ring, t_cmd, sent)
        self._settle_stats()
        col = await self._collect((prev.cycle + 1) % _M, events)
        if col.sync_s == col.sync_s and col.sync_s < t_cmd and col.target == (prev.cycle + 1) % _M:
            events.append(LateCommand(prev.cycle, t_cmd - col.sync_s))
        return self._finish(col, command, t_cmd - prev.timing.feedback_s)

    def _settle_stats(self) -> None:
        """Size the frames for the bus load (~10 µs each) while the cycle is idle.

        Not right after the COMMAND: on a thread-based bus the receiving side (python-can's
        reader, or an in-process simulated controller) needs the interpreter then, so
        this work would delay the COMMAND's delivery. Halfway to the next SYNC instead."""
        if self.link.stepped:
            self.link.stats.settle()
            return
        if self._settle_pending:
            return
        self._settle_pending = True
        delay = 0.5 * self.period_s
        asyncio.get_running_loop().call_later(delay, self._settle_now)

    def _settle_now(self) -> None:
        self._settle_pending = False
        self.link.stats.settle()

    def _limit(
        self, tau_sun_nm: float, tau_ring_nm: float, prev: CycleResult, events: list[CycleEvent]
    ) -> tuple[float, float]:
        lim = self.limits
        tau_sun = _clip("tau_sun_nm", tau_sun_nm, lim.sun.max_torque_nm, events)
        tau_ring = _clip("tau_ring_nm", tau_ring_nm, lim.ring.max_torque_nm, events)
        # Speed above the limit: no more drive on either motor (they act on one output).
        over = False
        for motor, fb, ml in ((self.sun, prev.sun, lim.sun), (self.ring, prev.ring, lim.ring)):
            if fb is not None and abs(fb.velocity_rad_s) > ml.velocity_rad_s:
                events.append(VelocityLimitExceeded(motor.node_id, motor.role, fb.velocity_rad_s, ml.velocity_rad_s))
                over = True
        if over:
            self.stats.velocity_limited += 1
            if tau_sun != 0.0:
                events.append(LimitClipped("tau_sun_nm", tau_sun, 0.0))
            if tau_ring != 0.0:
                events.append(LimitClipped("tau_ring_nm", tau_ring, 0.0))
            tau_sun = tau_ring = 0.0
        return tau_sun, tau_ring

    async def _collect(self, target: int, events: list[CycleEvent]) -> _Collect:
        """Receive until SYNC(target) and both FEEDBACK(target) are in, or the deadline."""
        link = self.link
        now = link.clock.now
        col = _Collect(target, events=events)
        expected = self._expected_sync_s
        deadline = (expected if expected == expected else now() + self.period_s) + self.sync_timeout_s
        while True:
            if col.sun is not None and col.ring is not None and col.started_s == col.started_s:
                # Complete; but if the host is behind, newer cycles wait in the queue:
                # take what is there so that we answer the newest SYNC, not a stale one.
                if not link.pending:
                    break
                frame = await link.recv(0)
            else:
                remaining = deadline - now()
                frame = await link.recv(remaining if remaining > 0 else 0)
                if frame is None:
                    if remaining <= 0 or now() >= deadline:
                        break
                    continue
            if frame is None:
                break
            if self._take(frame, col):
                # the cycle started (or restarted on a newer one): feedback deadline
                deadline = col.started_s + self.feedback_timeout_s
        self._deadline_s = deadline
        return col

    def _take(self, frame: can.Message, col: _Collect) -> bool:
        """Account one received frame into ``col``; True when it (re)starts the cycle."""
        aid = frame.arbitration_id
        t = frame.timestamp
        if aid == _SYNC_ID:
            msg = self._decode(frame)
            if not isinstance(msg, protocol.Sync):
                return False
            self._latest_sync_cycle = msg.cycle
            d = protocol.cycle_delta(msg.cycle, col.target)
            if d == 0:
                col.sync_s = t
                if col.started_s != col.started_s:
                    col.started_s = t
                    return True
                return False
            if d > 0:
                self._skip_to(col, msg.cycle, t)
                col.sync_s = t
                return True
            return False
        if aid == self._fb_sun_id or aid == self._fb_ring_id:
            msg = self._decode(frame)
            if not isinstance(msg, protocol.Feedback):
                return False
            d = protocol.cycle_delta(msg.cycle, col.target)
            started = False
            if d > 0:
                # A FEEDBACK of a newer cycle without its SYNC (lost, or not yet seen).
                self._skip_to(col, msg.cycle, t)
                started = True
            elif d < 0:
                motor = self.sun if aid == self._fb_sun_id else self.ring
                if self._reported_missing.get(motor.node_id) == msg.cycle:
                    col.events.append(LateFeedback(motor.node_id, motor.role, msg.cycle))
                    self.stats.late_feedback += 1
                return False
            elif col.started_s != col.started_s:
                col.started_s = t  # FEEDBACK before (or instead of) its SYNC
                started = True
            if aid == self._fb_sun_id:
                col.sun, col.sun_s = msg, t
            else:
                col.ring, col.ring_s = msg, t
            return started
        if aid in self._proxy_ids:
            return False  # heartbeats and parameter replies: the proxies' listeners have them
        if self._decoder.decode(frame) is None and self._decoder.last_error is not None:
            self.stats.foreign_frames += 1
        return False

    def _skip_to(self, col: _Collect, cycle: int, t: float) -> None:
        skipped = (cycle - col.target) % _M
        events = col.events
        # One event per call however many SYNCs were waiting: from the first cycle
        # expected to the one answered.
        for i, e in enumerate(events):
            if isinstance(e, DeadlineMissed):
                events[i] = DeadlineMissed(e.expected_cycle, cycle, e.skipped + skipped)
                break
        else:
            events.append(DeadlineMissed(col.target, cycle, skipped))
            self.stats.deadline_missed += 1
        self.stats.skipped_cycles += skipped
        col.target = cycle
        col.started_s = t
        col.sync_s = _NAN
        col.sun = col.ring = None
        col.sun_s = col.ring_s = _NAN

    def _decode(self, frame: can.Message) -> protocol.Message | None:
        try:
            return protocol.decode(frame)
        except protocol.DecodeError:
            self.link.stats.decode_errors += 1
            return None

    def _finish(self, col: _Collect, command: CommandRecord | None, latency_s: float) -> CycleResult:
        events = col.events
        now = self.link.clock.now()
        stats = self.stats
        prev = self._last
        if col.started_s != col.started_s:
            # Nothing of the new cycle arrived: it did not happen as far as we know. Keep
            # the previous cycle number so the next COMMAND still answers the latest SYNC.
            events.append(NoSync(col.target))
            stats.no_sync += 1
            cycle = prev.cycle if prev is not None else col.target
            self._expected_sync_s = (self._expected_sync_s if self._expected_sync_s == self._expected_sync_s else now) + self.period_s
        else:
            cycle = col.target
            if col.sync_s != col.sync_s:
                events.append(NoSync(col.target))
                stats.no_sync += 1
            self._expected_sync_s = (col.sync_s if col.sync_s == col.sync_s else col.started_s) + self.period_s
        sun = self._feedback(self.sun, col.sun, col.sun_s, self.limits.sun, col, events)
        ring = self._feedback(self.ring, col.ring, col.ring_s, self.limits.ring, col, events)
        for motor in (self.sun, self.ring):
            motor.check_heartbeat(now)
            if motor._events:
                events.extend(motor.take_events())
        if self.link._events:
            self._link_events(events)
        feedback_s = max(col.sun_s, col.ring_s) if sun is not None and ring is not None else _NAN
        timing = CycleTiming(
            col.sync_s,
            feedback_s,
            command.sent_s if command is not None else _NAN,
            latency_s,
            self._deadline_s,
            now,
        )
        result = CycleResult(cycle, sun, ring, command, timing, tuple(events))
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
        col: _Collect,
        events: list[CycleEvent],
    ) -> MotorFeedback | None:
        if fb is None:
            if col.started_s == col.started_s:
                events.append(MissingFeedback(motor.node_id, motor.role, col.target))
                self._reported_missing[motor.node_id] = col.target
            return None
        if int(fb.status) & _FB_FAULT:  # int: an IntFlag ``&`` builds a member per call
            motor.note_feedback_fault()
        if abs(fb.current_a) > lim.current_a:
            events.append(CurrentLimitExceeded(motor.node_id, motor.role, fb.current_a, lim.current_a))
        position = self._unwrap[motor.node_id].update(fb.position_rad)
        return MotorFeedback(motor.node_id, fb.cycle, position, fb.velocity_rad_s, fb.current_a, fb.status, t)

    def _link_events(self, events: list[CycleEvent]) -> None:
        for ev in self.link.take_events():
            if isinstance(ev, ErrorFrameEvent):
                events.append(BusOff(ev.timestamp_s, ev.description) if ev.bus_off else BusErrorEvent(ev.timestamp_s, ev.description))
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
        self.link.flush()
        self._open = True
        try:
            await self._start()
        except BaseException:
            self._open = False
            self._closed = True
            self.make_safe()
            raise
        return self

    async def _start(self) -> None:
        link = self.link
        deadline = link.clock.now() + self.startup_timeout_s
        # Ask both for their state now (a STATE_REQUEST is answered by a HEARTBEAT at
        # once); DISABLE is harmless in every state and leaves no motor enabled from
        # a previous run.
        self.sun.disable()
        self.ring.disable()
        await self._first_cycle(deadline)
        setup = asyncio.ensure_future(self._configure(deadline))
        syncs: list[tuple[float, int]] = [(self.last.timing.sync_s, self.last.cycle)]
        try:
            while not setup.done():
                res = await self._cycle(0.0, 0.0)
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
        sync: protocol.Sync | None = None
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
                    sync = msg
                    self._latest_sync_cycle = msg.cycle
                    self._expected_sync_s = frame.timestamp  # due now: collect this cycle
                    break
        if sync is None:
            raise ActuatorError(
                f"no SYNC from the sun controller ({self.sun.name}) within {self.startup_timeout_s:g} s: "
                f"is it powered, on this bus, at this bit rate? ({link.bus.channel_info})"
            )
        col = _Collect(sync.cycle, sync_s=self._expected_sync_s, started_s=self._expected_sync_s)
        # the SYNC itself is in: collect the feedbacks of that cycle
        while not (col.sun is not None and col.ring is not None):
            remaining = col.started_s + self.feedback_timeout_s - now()
            frame = await link.recv(remaining if remaining > 0 else 0)
            if frame is None:
                if remaining <= 0:
                    break
                continue
            self._take(frame, col)
        self._deadline_s = col.started_s + self.feedback_timeout_s
        self._finish(col, None, _NAN)

    async def _configure(self, deadline: float) -> None:
        # Both controllers at once; the first failure stops the other and is raised as is.
        tasks = [
            asyncio.ensure_future(self._configure_one(motor, lim, deadline))
            for motor, lim in ((self.sun, self.limits.sun), (self.ring, self.limits.ring))
        ]
        try:
            await asyncio.gather(*tasks)
        finally:
            for t in tasks:
                t.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)

    async def _configure_one(self, motor: MotorController, lim: MotorLimits, deadline: float) -> None:
        now = self.link.clock.now
        remaining = max(deadline - now(), 0.0)
        try:
            if motor.state is None:
                await motor.wait_state(*ControllerState, timeout_s=remaining)
            if motor.protocol_version != protocol.PROTOCOL_VERSION:
                raise ActuatorError(
                    f"{motor.name} speaks protocol version {motor.protocol_version}, this host "
                    f"version {protocol.PROTOCOL_VERSION}: update the firmware or dmadrive"
                )
            if motor.state is ControllerState.BOOT:
                await motor.wait_state(ControllerState.IDLE, ControllerState.FAULT, timeout_s=max(deadline - now(), 0.0))
            if motor.state is ControllerState.FAULT:
                await self._request(motor, StateRequestKind.CLEAR_FAULTS, ControllerState.IDLE, deadline)
            for param, value in (
                (Param.WATCHDOG_CYCLES, self.watchdog_cycles),
                (Param.HEARTBEAT_PERIOD_MS, self.heartbeat_period_ms),
                (Param.TORQUE_CONSTANT_NM_PER_A, lim.torque_constant_nm_per_a),
                (Param.CURRENT_LIMIT_A, lim.current_a),
                (Param.VELOCITY_LIMIT_RAD_S, lim.velocity_rad_s),
            ):
                await motor.set_param(param, value, timeout_s=min(self.param_timeout_s, max(deadline - now(), 0.0)))
            await self._request(motor, StateRequestKind.ENABLE, ControllerState.ENABLED, deadline)
        except MotorError as exc:
            raise ActuatorError(f"start-up failed: {exc}") from None

    async def _request(
        self, motor: MotorController, kind: StateRequestKind, state: ControllerState, deadline: float
    ) -> None:
        """Send a state request until the heartbeat shows ``state`` (it answers at once;
        a lost request is sent again every few periods) or the deadline passes."""
        now = self.link.clock.now
        retry_s = max(5 * self.period_s, 0.02)
        while True:
            motor.request(kind)
            remaining = deadline - now()
            try:
                await motor.wait_state(state, timeout_s=max(min(retry_s, remaining), 0.0))
                return
            except MotorError:
                if now() >= deadline:
                    raise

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

        Time over counted cycles, not the intervals' spread: arrivals jitter and bunch
        on a busy host, while the counter says how many periods really passed. Over the
        second half of start-up only: frames queued in the interface before the link
        started arrive in one burst at first."""
        good = [(t, c) for t, c in syncs if t == t]
        good = good[len(good) // 2 :]
        cycles = sum((b[1] - a[1]) % _M for a, b in zip(good, good[1:]))
        if cycles < 5:
            return
        measured = (good[-1][0] - good[0][0]) / cycles
        self.measured_period_s = measured
        # SYNCs faster than configured are a configuration mistake (1 vs 2 vs 5 ms): every
        # deadline would be wrong. Slower can also be a simulated bench on a loaded machine
        # slipping (its ticks come late); that is reported, the experiment decides.
        if measured < 0.7 * self.period_s:
            raise ActuatorError(
                f"the SYNC period on the bus is {measured * 1e3:.3g} ms (over {cycles} cycles), but the actuator "
                f"was set up for {self.period_s * 1e3:.3g} ms: set the same period on both sides"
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
        if exc_type is None:
            await self._confirm_disabled()

    def make_safe(self) -> bool:
        """Send a zero-torque COMMAND and DISABLE to both controllers, now, without
        awaiting anything. Safe to call at any time, any number of times. Returns whether
        python-can accepted every frame (one retry each)."""
        cycle = self._latest_sync_cycle if self._latest_sync_cycle is not None else 0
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
        """After a normal exit: wait for both heartbeats to say not ENABLED (a STATE_REQUEST
        is answered at once); retry DISABLE once. An unconfirmed stop is logged and left in
        ``stop_unconfirmed`` rather than raised: the torque stream has ended either way,
        and the firmware watchdog zeroes an enabled motor within ``watchdog_cycles``."""
        timeout = max(0.05, 5 * self.period_s)
        off = (ControllerState.IDLE, ControllerState.FAULT, ControllerState.BOOT)
        for motor in (self.sun, self.ring):
            try:
                await motor.wait_state(*off, timeout_s=timeout)
            except MotorError:
                motor.disable()
                try:
                    await motor.wait_state(*off, timeout_s=timeout)
                except MotorError as exc:
                    self.stop_unconfirmed.append(str(exc))
                    log.warning("stop: DISABLE not confirmed: %s", exc)


def _clip(signal: str, value: float, limit: float, events: list[CycleEvent]) -> float:
    if value != value:  # NaN: a broken controller upstream; apply nothing
        events.append(LimitClipped(signal, value, 0.0))
        return 0.0
    if value > limit:
        events.append(LimitClipped(signal, value, limit))
        return limit
    if value < -limit:
        events.append(LimitClipped(signal, value, -limit))
        return -limit
    return float(value)


def _faults(faults: protocol.Fault) -> str:
    return "|".join(f.name or str(int(f)) for f in protocol.Fault if f & faults) or "no fault bits yet"
