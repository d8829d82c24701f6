"""What the console shows, computed from the trial channels alone (sans-IO, no textual).

:class:`ConsoleState` takes decoded messages of the channels of :mod:`dmadrive.channels`
(``topic``, ``log_time_ns``, ``body`` dict), from a recording or from live telemetry, and
keeps the rolling traces and figures the console draws. It reads; there is nothing here
that could send anything anywhere.
"""

from __future__ import annotations

import math
import re
from collections import deque
from typing import Any

__all__ = ["ConsoleState", "FeedbackStatusBits"]

#: FEEDBACK status bits, as the console names them. Written out rather than taken from
#: protocol.FeedbackStatus: the console loads nothing that could reach a bus, and protocol
#: imports python-can (tests/test_console.py checks these against protocol.FeedbackStatus).
FeedbackStatusBits = {1: "enabled", 2: "FAULT", 4: "current-limited", 8: "command-missed"}

#: cycle events that mean a cycle was missed or late
_MISS_EVENTS = ("DeadlineMissed", "LateCommand", "MissingFeedback", "NoSync")
_KV = re.compile(r"(\w+)=([^,]+)")
_TRACE_S = 2.0  # seconds of trace the plots keep


class _Trace:
    """The last ``samples`` values of a signal (the plot's window: about ``_TRACE_S`` at
    the signal's rate; a deque's bound is the cheapest window there is)."""

    def __init__(self, rate_hz: float) -> None:
        self.v: deque[float] = deque(maxlen=int(rate_hz * _TRACE_S))

    def add(self, value: Any) -> None:
        if isinstance(value, (int, float)):
            self.v.append(float(value))

    def window(self) -> list[float]:
        return list(self.v)

    @property
    def last(self) -> float:
        return self.v[-1] if self.v else math.nan


class ConsoleState:
    """Rolling traces, controller states, cycle timing, events and the trial result."""

    def __init__(self) -> None:
        self.force = _Trace(2000.0)
        self.speed = {"sun": _Trace(1000.0), "ring": _Trace(1000.0)}
        self.current = {"sun": _Trace(1000.0), "ring": _Trace(1000.0)}
        self.status = {"sun": "no feedback yet", "ring": "no feedback yet"}
        self.peak_force_n = 0.0
        self.estimate_n = math.nan
        self.cycles = 0
        self.missed = 0
        self._cycle_t: deque[tuple[float, int]] = deque(maxlen=2000)
        self._last_cycle: int | None = None
        self._latency_s: deque[float] = deque(maxlen=1000)
        self._frame_bits: deque[tuple[float, int]] = deque()  # the last second's frames
        self._bits = 0
        self.events: deque[tuple[int, str]] = deque(maxlen=200)
        self.events_total = 0
        self.result: dict[str, Any] = {}
        self.trial: str | None = None
        self.messages = 0

    # ------------------------------------------------------------------ input

    def feed(self, topic: str, log_time_ns: int, body: dict[str, Any]) -> None:
        """One message of a trial channel."""
        self.messages += 1
        t = log_time_ns * 1e-9
        if topic == "/prms/force":
            f = body.get("force_n")
            self.force.add(f)
            if isinstance(f, (int, float)) and f > self.peak_force_n:
                self.peak_force_n = float(f)
        elif topic in ("/sun/feedback", "/ring/feedback"):
            role = topic.split("/")[1]
            self.speed[role].add(body.get("velocity_rad_s"))
            self.current[role].add(body.get("current_a"))
            bits = int(body.get("status") or 0)
            self.status[role] = ", ".join(name for bit, name in FeedbackStatusBits.items() if bits & bit) or "idle"
        elif topic == "/cycle/timing":
            # Counted from the cycle counter (wraps at 256), not from the messages: live
            # telemetry sends about one cycle in ten.
            c = body.get("cycle")
            if isinstance(c, int):
                self.cycles += 1 if self._last_cycle is None else (c - self._last_cycle) % 256
                self._last_cycle = c
            self._cycle_t.append((t, self.cycles))
            lat = body.get("latency_s")
            if isinstance(lat, (int, float)):
                self._latency_s.append(float(lat))
        elif topic == "/observer":
            est = body.get("estimate_n")
            self.estimate_n = float(est) if isinstance(est, (int, float)) else math.nan
        elif topic in ("/can/rx", "/can/tx"):
            # worst-case classic frame length: 47 bits of frame + 8 per data byte, stuffing ~20 %
            bits = int((47 + 8 * int(body.get("dlc") or 0)) * 1.2)
            frames = self._frame_bits
            frames.append((t, bits))
            self._bits += bits
            while frames and frames[0][0] < t - 1.0:
                self._bits -= frames.popleft()[1]
        elif topic == "/events":
            self._event(int(body.get("level") or 0), str(body.get("message", "")))

    def _event(self, level: int, message: str) -> None:
        self.events.append((level, message))
        self.events_total += 1
        kind = message.split(":", 1)[0]
        if kind in _MISS_EVENTS:
            self.missed += 1
        if kind == "ControllerFaulted":
            role = "sun" if "sun" in message else "ring" if "ring" in message else None
            if role:
                self.status[role] = "FAULTED"
        if kind == "result":
            for k, v in _KV.findall(message):
                v = v.strip()
                try:
                    self.result[k] = float(v)  # "None"/"nan" (not measured) -> nan
                except ValueError:
                    self.result[k] = v if v not in ("None", "null") else math.nan

    def set_result(self, summary: dict[str, Any]) -> None:
        """The trial's summary (a recorded run's summary.json)."""
        self.result.update(
            {
                k: (math.nan if v is None else v)
                for k, v in summary.items()
                if v is None or isinstance(v, (int, float, str))
            }
        )

    # ------------------------------------------------------------------ figures

    @property
    def rate_hz(self) -> float:
        """Cycles per second of device time over the last second."""
        if len(self._cycle_t) < 2:
            return math.nan
        t_end, n_end = self._cycle_t[-1]
        t0, n0 = next((t, n) for t, n in self._cycle_t if t >= t_end - 1.0)
        return (n_end - n0) / (t_end - t0) if t_end > t0 else math.nan

    @property
    def p99_latency_s(self) -> float:
        if not self._latency_s:
            return math.nan
        ordered = sorted(self._latency_s)
        return ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))]

    def bus_load(self, bitrate_bit_s: float = 1e6) -> float:
        """Share of the bus the recorded frames took over the last second (a recording has
        every frame; live telemetry is decimated, so there it is a lower bound)."""
        if not self._frame_bits:
            return math.nan
        return self._bits / bitrate_bit_s
