"""What one cycle of the DMA reports: the typed events, the per-cycle result, the counters.

Every cycle returns a :class:`CycleResult`; whatever went wrong in it is one of the
events below in ``CycleResult.events``, never an exception (DESIGN.md, "The cycle"). These
are plain data, shared by the cycle assembler (``cycle.py``, which decides what happened
to a cycle), the limits (``limits.py``) and the async ``Actuator`` (``actuator.py``, which
re-exports every name here).

Units: torques N·m at the motor shafts, positions rad, velocities rad/s, currents A, times
s on the link's clock (NaN = did not happen).
"""

from __future__ import annotations

from dataclasses import dataclass

from .canbus import TxOverflow
from .motor import ControllerFaulted, HeartbeatLost, MotorEvent, StateChanged
from .protocol import FeedbackStatus

__all__ = [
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
    "NoSync",
    "StateChanged",
    "TxOverflow",
    "VelocityLimitExceeded",
]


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
    """A requested value was limited before it reached the bus (a non-finite one is applied as 0)."""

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


@dataclass(slots=True)  # not frozen: built every cycle (0.24 vs 1.0 us); nothing mutates it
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


@dataclass(slots=True)  # not frozen: built every cycle (0.24 vs 1.0 us); nothing mutates it
class CommandRecord:
    """The COMMAND one ``cycle()`` call sent: answering ``cycle``, the torques as applied
    (after limits), when it left, and whether python-can accepted it."""

    cycle: int
    tau_sun_nm: float
    tau_ring_nm: float
    sent_s: float
    sent: bool


@dataclass(slots=True)  # not frozen: built every cycle (0.24 vs 1.0 us); nothing mutates it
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


@dataclass(slots=True)  # not frozen: built every cycle (0.24 vs 1.0 us); nothing mutates it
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
    #: SYNC/FEEDBACK frames of a cycle already in (the first arrival counts)
    duplicate_frames: int = 0
    #: frames of an older cycle than the one waited for (after a skip, or reordered)
    stale_frames: int = 0
    #: FEEDBACKs from further ahead than the time since the last SYNC allows (dropped)
    out_of_order: int = 0
