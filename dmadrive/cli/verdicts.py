"""What a command's figures mean for a lab script: the verdict, its exit code, and plain
words for the cycle events ``dmadrive timing`` counts.

Kept apart from the measuring code (``cli/bus.py``, ``dmadrive/timing.py``) so that the
rules for "did it work" are in one short place.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from .. import actuator, canbus, motor

#: events that mean a controller or the bus stopped doing its job during the timing run
FAULT_EVENTS = ("ControllerFaulted", "BusOff", "HeartbeatLost", "SendFailed")


def _doc(cls: type) -> str:
    return " ".join((cls.__doc__ or "").strip().split("\n\n")[0].split()).replace("``", "")


#: one line per event name, from the event's own docstring (so it stays in step with it)
EVENT_MEANINGS: dict[str, str] = {
    cls.__name__: _doc(cls)
    for cls in (
        actuator.MissingFeedback, actuator.LateFeedback, actuator.LateCommand, actuator.DeadlineMissed,
        actuator.NoSync, actuator.BusErrorEvent, actuator.BusOff, actuator.LimitClipped,
        actuator.VelocityLimitExceeded, actuator.CurrentLimitExceeded, motor.ControllerFaulted,
        motor.HeartbeatLost, motor.StateChanged, canbus.SendFailed,
    )
}


@dataclass(frozen=True)
class Verdict:
    """``ok`` decides the exit code (0 or 1); ``text`` is the one line a person reads."""

    ok: bool
    text: str


def timing_verdict(cycles: int, missed: int, baseline_late_ticks: int, events: dict[str, int]) -> Verdict:
    """The cycle loop kept time when no COMMAND missed its cycle and nothing faulted.

    A missed cycle is a failure whatever its cause; the verdict says whether this machine
    is the likely cause (its bare timer thread was late too, in the same run)."""
    faults = {k: v for k, v in events.items() if k in FAULT_EVENTS}
    if cycles == 0:
        return Verdict(False, "FAIL: no complete cycle (no SYNC with both FEEDBACKs reached the host)")
    if not missed and not faults:
        return Verdict(True, f"OK: every one of {cycles} cycles had its COMMAND in time")
    parts = []
    if missed:
        share = missed / max(cycles, 1)
        parts.append(f"{missed} of {cycles} cycles ({share:.2%}) missed their COMMAND")
    if faults:
        parts.append(", ".join(f"{k} {v}" for k, v in sorted(faults.items())))
    cause = (f"this machine is the likely cause: a bare timer thread was late {baseline_late_ticks} times "
             "over the same time" if baseline_late_ticks else
             "a bare timer thread kept time, so the loop or the bench is the cause")
    return Verdict(False, f"FAIL: {'; '.join(parts)} ({cause})")


def explain_events(events: dict[str, Any]) -> list[str]:
    """``name count: what it means`` per event counted, in name order."""
    return [f"{name} {count}: {EVENT_MEANINGS.get(name, '(no description)')}" for name, count in sorted(events.items())]


def scan_verdict(controllers: list[dict[str, Any]]) -> Verdict:
    """A scan succeeds when both the sun and the ring controller answered."""
    roles = {c["role"] for c in controllers}
    missing = [r for r in ("sun", "ring") if r not in roles]
    if missing:
        return Verdict(False, f"FAIL: not heard: {' and '.join(missing)} (check power, wiring, bit rate, node ids)")
    return Verdict(True, "OK: sun and ring answered")
