"""What a command's figures mean for a lab script: the verdict and its exit code.

Kept apart from the measuring code (``cli/bus.py``, ``dmadrive/timing.py``) so that the
rules for "did it work" are in one short place.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

#: events that mean a controller or the bus stopped doing its job during the timing run
FAULT_EVENTS = ("ControllerFaulted", "BusOff", "HeartbeatLost", "SendFailed")


@dataclass(frozen=True)
class Verdict:
    """``ok`` decides the exit code (0 or 1); ``text`` is the one line a person reads."""

    ok: bool
    text: str


def timing_verdict(report: Any) -> Verdict:
    """The timing run passed when it held the issue's bounds (:func:`dmadrive.timing.verdict`:
    host_late, p99 latency against the echo baseline, bus load) and nothing faulted: a fault
    is a failure whatever the figures."""
    faults = {k: v for k, v in report.events.items() if k in FAULT_EVENTS}
    if report.cycles == 0:
        return Verdict(False, "FAIL: no complete cycle (no SYNC with both FEEDBACKs reached the host)")
    text = report.verdict
    if faults:
        text = "FAIL: " + text.split(": ", 1)[-1] + "; " + ", ".join(f"{k} {v}" for k, v in sorted(faults.items()))
    return Verdict(bool(report.passed) and not faults, text)


def scan_verdict(controllers: list[dict[str, Any]]) -> Verdict:
    """A scan succeeds when both the sun and the ring controller answered."""
    roles = {c["role"] for c in controllers}
    missing = [r for r in ("sun", "ring") if r not in roles]
    if missing:
        return Verdict(False, f"FAIL: not heard: {' and '.join(missing)} (check power, wiring, bit rate, node ids)")
    return Verdict(True, "OK: sun and ring answered")
