"""Clocks the driver timestamps with.

Everything that measures time in the driver asks a :class:`Clock` rather than calling
:mod:`time` directly, so the same code runs on the wall clock (hardware, real-time
simulation) and on the virtual time of a lock-stepped simulated bus, where a period
passes in microseconds of wall time and results are deterministic.

Times are seconds as ``float``, on an arbitrary origin: only differences mean anything.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Protocol, runtime_checkable


@runtime_checkable
class Clock(Protocol):
    """A monotonic source of time in seconds (arbitrary origin)."""

    def now(self) -> float:
        """Current time, s. Never decreases."""
        ...


class MonotonicClock:
    """The host's monotonic clock, :func:`time.perf_counter` (sub-microsecond on Linux).

    On Linux it reads CLOCK_MONOTONIC, the clock asyncio's loop and python-can's
    timer-based code also use, so intervals measured here and there agree.
    """

    __slots__ = ()

    def now(self) -> float:
        return time.perf_counter()

    def __repr__(self) -> str:
        return "MonotonicClock()"


class FunctionClock:
    """Adapts a zero-argument callable returning seconds, e.g. a stepped bus's ``clock``."""

    def __init__(self, fn: Callable[[], float]) -> None:
        self.fn = fn
        # `now` is the callable itself: it is read several times per cycle, skip a frame.
        self.now: Callable[[], float] = fn

    def __repr__(self) -> str:
        return f"FunctionClock({self.fn!r})"
