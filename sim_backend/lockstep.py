"""The lockstep bus: the simulated bench as a python-can bus that runs in virtual time.

The host's driver talks to it like to any :class:`can.BusABC`. The difference is time:
``recv(timeout)`` never blocks in wall time. When no frame is pending, virtual time moves
forward instead — to the next event of the bench (a tick, a held-back late frame) or by
``timeout``, whichever comes first — and the plant advances with it. So the plant moves
one period per cycle once the host has sent its command (the host asks for the next
frame only after sending), or the command's deadline passes in virtual time when the host
does not send (the watchdog then counts a silent cycle). Deterministic for a given seed,
and as fast as the host's code allows.

The driver recognises such a bus by ``stepped = True`` and reads its clock from
:meth:`LockstepBus.clock`; it calls ``recv`` from the event loop directly (no Notifier
thread), since a call never waits.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import can

from .core import BenchCore

#: How far ``recv(timeout=None)`` may run virtual time without a frame before it gives up.
IDLE_LIMIT_S = 10.0


class LockstepBus(can.BusABC):
    """A python-can bus whose far side is a :class:`BenchCore`, in virtual time."""

    stepped = True

    def __init__(
        self,
        core: BenchCore,
        *,
        first_tick_s: float | None = None,
        channel: str = "lockstep",
        **kwargs: Any,
    ) -> None:
        self.core = core
        self.channel_info = f"dmadrive lockstep bench ({channel})"
        self._now_s = 0.0
        self._period_s = core.period_s
        # The controllers boot first (heartbeats only); the sun's SYNC timer starts after.
        # Tick k is at first + k·T, computed rather than accumulated so that virtual time
        # does not drift by rounding over long runs.
        self._first_tick_s = first_tick_s if first_tick_s is not None else self._period_s
        self._tick_index = 0
        self._next_tick_s = self._first_tick_s
        self._rx: deque[can.Message] = deque()
        self._state = can.BusState.ACTIVE
        super().__init__(channel=channel, **kwargs)
        self._rx.extend(core.poll(self._now_s))

    # -- clock -------------------------------------------------------------------------
    def clock(self) -> float:
        """Virtual time in seconds."""
        return self._now_s

    @property
    def period_s(self) -> float:
        return self._period_s

    # -- python-can ----------------------------------------------------------------------
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        msg.timestamp = self._now_s
        self._rx.extend(self.core.deliver(msg, self._now_s))

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if not self._rx:
            self._advance(IDLE_LIMIT_S if timeout is None else max(0.0, timeout))
        if self._rx:
            msg = self._rx.popleft()
            return msg
        return None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.recv(timeout), False

    @property
    def state(self) -> can.BusState:
        return can.BusState.ERROR if self.core.faults.bus_off else self._state

    @state.setter
    def state(self, new_state: can.BusState) -> None:
        self._state = new_state

    def shutdown(self) -> None:
        super().shutdown()

    # -- time ----------------------------------------------------------------------------
    def _advance(self, timeout_s: float) -> None:
        """Run virtual time forward until a frame is pending or ``timeout_s`` has passed."""
        deadline = self._now_s + timeout_s
        core = self.core
        while not self._rx:
            nxt = self._next_tick_s
            held = core.faults.next_release_s()
            if held is not None and held < nxt:
                if held > deadline:
                    break
                self._now_s = max(self._now_s, held)
                self._rx.extend(core.due_late_frames(self._now_s))
                continue
            if nxt > deadline:
                break
            self._now_s = nxt
            self._tick_index += 1
            self._next_tick_s = self._first_tick_s + self._tick_index * self._period_s
            self._rx.extend(core.tick(nxt, nxt))  # plant time is virtual time
            self._rx.extend(core.due_late_frames(nxt))
        if not self._rx:
            self._now_s = max(self._now_s, deadline)

    def run_for(self, duration_s: float) -> list[can.Message]:
        """Advance virtual time by ``duration_s`` and return every frame the bench sent
        (for tests of the bench alone, without a host)."""
        end = self._now_s + duration_s + 1e-12  # include a tick that lands on the end
        out: list[can.Message] = []
        while True:
            out.extend(self._rx)
            self._rx.clear()
            if self._now_s >= end:
                break
            self._advance(end - self._now_s)
            if not self._rx and self._now_s >= end:
                break
        return out
