"""The cycle assembler: which cycle the host is in, from SYNC and FEEDBACK frames and their times.

Sans-IO, in the manner of h11: no event loop, no clock, no bus. The caller (the async
:class:`~dmadrive.actuator.Actuator`) feeds it what arrived and when, and asks it what
happened; tests feed it by hand. One wait for one cycle goes::

    asm.begin(target=k + 1, command_s=t_cmd)   # COMMAND(k) has just left at t_cmd
    while not asm.complete and now < asm.deadline_s:
        frame = receive(until=asm.deadline_s)
        asm.sync(cycle, t) / asm.feedback("sun", fb, t) / ...
    done = asm.finish()                        # an :class:`Assembled` cycle

What ``finish`` says about the cycle (its ``events``):

- complete: SYNC(k) and both FEEDBACK(k) in (no event);
- late: the COMMAND answering the previous cycle left after this cycle's SYNC arrived
  (:class:`~dmadrive.events.LateCommand`: the controllers had sampled already);
- missing: a FEEDBACK did not come by the deadline (:class:`MissingFeedback`), or the SYNC
  did not (:class:`NoSync`); nothing at all of the cycle: :class:`NoSync` and the previous
  cycle number is kept, so the next COMMAND still answers the newest SYNC seen;
- skipped: a newer SYNC (or a FEEDBACK of a newer cycle) arrived while waiting, because the
  host was paused and a backlog queued up: the wait moves to the newest cycle, and the
  cycles passed over are counted in one :class:`DeadlineMissed`. The host never answers a
  stale cycle.

Duplicated frames (same cycle twice) keep the first arrival and are counted; frames of an
older cycle are stale and dropped (a FEEDBACK already reported missing becomes a
:class:`LateFeedback`); a FEEDBACK from implausibly far ahead (more cycles than the time
since the last SYNC allows) is counted as out of order and dropped, so a broken counter
cannot throw the host forward.

Deadlines (s on the caller's clock): a SYNC may come up to ``sync_timeout_s`` after it
was due (the previous SYNC + one period); once the cycle has started (its SYNC, or one of
its FEEDBACKs, arrived) both FEEDBACKs may take ``feedback_timeout_s`` after that.

:func:`estimate_period_s` judges the SYNC period during start-up from the counters and
arrival times, robust against bursts of queued SYNCs.
"""

from __future__ import annotations

import itertools
import math
import statistics
from collections.abc import Sequence
from dataclasses import dataclass, field

from . import protocol
from .events import (
    ActuatorStats,
    CycleEvent,
    DeadlineMissed,
    LateCommand,
    LateFeedback,
    MissingFeedback,
    NoSync,
)

_M = protocol.CYCLE_MODULUS
_HALF = _M // 2  # protocol.cycle_delta's, which sync and feedback inline
_NAN = math.nan

__all__ = ["Assembled", "CycleAssembler", "estimate_period_s", "median_interval_period_s"]


@dataclass(slots=True)
class Assembled:
    """One cycle as the assembler saw it (times s on the caller's clock, NaN = never).

    ``cycle`` is the cycle to report and to answer next: the newest one seen. ``started``
    is whether anything of it arrived; ``sun`` / ``ring`` its FEEDBACKs (``None`` =
    missing), ``*_s`` their arrival; ``deadline_s`` the latest the wait could have ended;
    ``events`` what went wrong, in the order it was seen."""

    cycle: int
    started: bool
    sync_s: float
    started_s: float
    sun: protocol.Feedback | None
    sun_s: float
    ring: protocol.Feedback | None
    ring_s: float
    deadline_s: float
    events: list[CycleEvent]

    @property
    def feedback_s(self) -> float:
        """Arrival of the later FEEDBACK, when both are in (NaN otherwise)."""
        if self.sun is None or self.ring is None:
            return _NAN
        return max(self.sun_s, self.ring_s)


@dataclass(slots=True)
class _Wait:
    target: int
    command_cycle: int | None
    command_s: float
    sync_s: float = _NAN
    started_s: float = _NAN
    sun: protocol.Feedback | None = None
    sun_s: float = _NAN
    ring: protocol.Feedback | None = None
    ring_s: float = _NAN
    events: list[CycleEvent] = field(default_factory=list)


class CycleAssembler:
    """SYNC and FEEDBACK frames in, with their times; assembled cycles out. See the module
    docstring.

    :param sun_node_id, ring_node_id: the controllers' node ids (for the events).
    :param period_s: the SYNC period, s.
    :param feedback_timeout_s: how long after a cycle started both FEEDBACKs may take, s.
    :param sync_timeout_s: how long after it was due a SYNC may take, s.
    :param stats: counters to update (``deadline_missed``, ``skipped_cycles``,
        ``no_sync``, ``late_feedback``, ``duplicate_frames``, ``stale_frames``,
        ``out_of_order``); a fresh :class:`ActuatorStats` if not given.
    """

    def __init__(
        self,
        sun_node_id: int,
        ring_node_id: int,
        period_s: float,
        feedback_timeout_s: float,
        sync_timeout_s: float,
        stats: ActuatorStats | None = None,
    ) -> None:
        self.sun_node_id = sun_node_id
        self.ring_node_id = ring_node_id
        self.period_s = period_s
        self.feedback_timeout_s = feedback_timeout_s
        self.sync_timeout_s = sync_timeout_s
        self.stats = stats if stats is not None else ActuatorStats()
        #: the counter of the newest SYNC seen (None before the first)
        self.latest_sync_cycle: int | None = None
        #: when the next SYNC is due, s (NaN before the first cycle)
        self.expected_sync_s = _NAN
        #: the current wait's deadline, s
        self.deadline_s = _NAN
        self._cycle: int | None = None  # the last finished cycle's number
        self._wait: _Wait | None = None
        #: SYNC or a FEEDBACK of the target cycle in, and both FEEDBACKs: nothing more to
        #: wait for (the caller still feeds what is already queued, to catch a backlog).
        #: An attribute, not a property, since the cycle reads it after every frame: each
        #: call that changes the wait sets it (False for a new or finished wait; after a
        #: SYNC or FEEDBACK: both FEEDBACKs in and ``started_s`` not NaN).
        self.complete = False
        self._reported_missing: dict[str, int] = {}  # role -> last cycle reported missing

    # ---------------------------------------------------------------- a wait

    def begin(
        self, target: int, *, command_cycle: int | None = None, command_s: float = _NAN, now_s: float = _NAN
    ) -> None:
        """Start waiting for cycle ``target``. ``command_cycle`` / ``command_s``: the
        COMMAND that has just left, answering that cycle, and when (for
        :class:`LateCommand`). ``now_s`` is used for the deadline only before the first
        cycle (when no SYNC is due yet)."""
        self._wait = _Wait(target % _M, command_cycle, command_s)
        self.complete = False
        expected = self.expected_sync_s
        due = expected if expected == expected else now_s + self.period_s
        self.deadline_s = due + self.sync_timeout_s

    def begin_at_sync(self, cycle: int, t_s: float) -> None:
        """Start the very first wait from a SYNC already received (start-up): collect its
        FEEDBACKs, whatever its number."""
        self.latest_sync_cycle = cycle
        self.expected_sync_s = t_s
        self._wait = _Wait(cycle % _M, None, _NAN, sync_s=t_s, started_s=t_s)
        self.complete = False
        self.deadline_s = t_s + self.feedback_timeout_s

    @property
    def target(self) -> int:
        """The cycle being waited for (it moves forward on a backlog)."""
        assert self._wait is not None, "begin() first"
        return self._wait.target

    # ---------------------------------------------------------------- frames in

    def sync(self, cycle: int, t_s: float) -> None:
        """A SYNC(``cycle``) arrived at ``t_s``."""
        w = self._wait
        assert w is not None, "begin() first"
        self.latest_sync_cycle = cycle
        d = (cycle - w.target + _HALF) % _M - _HALF  # protocol.cycle_delta, inline (every cycle)
        if d == 0:
            if w.sync_s == w.sync_s:
                self.stats.duplicate_frames += 1  # the first arrival is the cycle's time
                return
            w.sync_s = t_s
            if w.started_s != w.started_s:
                self._started(w, t_s)
        elif d > 0:
            self._skip_to(w, cycle, t_s)
            w.sync_s = t_s
        else:
            self.stats.stale_frames += 1
            return
        self.complete = w.sun is not None and w.ring is not None and w.started_s == w.started_s  # (see complete)

    def feedback(self, role: str, fb: protocol.Feedback, t_s: float) -> None:
        """A FEEDBACK arrived at ``t_s`` from the ``"sun"`` or ``"ring"`` controller."""
        w = self._wait
        assert w is not None, "begin() first"
        d = (fb.cycle - w.target + _HALF) % _M - _HALF  # protocol.cycle_delta, inline (twice a cycle)
        if d > 0:
            # A FEEDBACK of a newer cycle without its SYNC (lost, or not yet seen): the
            # host is behind. Unless it is further ahead than time allows (a broken
            # counter): at most one cycle more than the periods since the SYNC was due.
            expected = self.expected_sync_s
            if expected == expected and d > 1 + max(0, math.floor((t_s - expected) / self.period_s + 1e-9)):
                self.stats.out_of_order += 1
                return
            self._skip_to(w, fb.cycle, t_s)
        elif d < 0:
            if self._reported_missing.get(role) == fb.cycle:
                w.events.append(LateFeedback(self._node(role), role, fb.cycle))
                self.stats.late_feedback += 1
            else:
                self.stats.stale_frames += 1
            return
        elif w.started_s != w.started_s:
            self._started(w, t_s)  # FEEDBACK before (or instead of) its SYNC
        if role == "sun":
            if w.sun is not None:
                self.stats.duplicate_frames += 1
            else:
                w.sun, w.sun_s = fb, t_s
        elif w.ring is not None:
            self.stats.duplicate_frames += 1
        else:
            w.ring, w.ring_s = fb, t_s
        # (a duplicate too: the wait may have started with it)
        self.complete = w.sun is not None and w.ring is not None and w.started_s == w.started_s  # (see complete)

    # ---------------------------------------------------------------- the end of a wait

    def finish(self) -> Assembled:
        """End the wait (the caller decides when: complete and nothing more queued, or past
        :attr:`deadline_s`) and say what the cycle was."""
        w = self._wait
        assert w is not None, "begin() first"
        self._wait = None
        self.complete = False
        events = w.events
        stats = self.stats
        started = w.started_s == w.started_s
        if not started:
            # Nothing of the new cycle arrived: it did not happen as far as we know. Keep
            # the previous cycle number so the next COMMAND still answers the latest SYNC.
            events.append(NoSync(w.target))
            stats.no_sync += 1
            cycle = self._cycle if self._cycle is not None else w.target
            expected = self.expected_sync_s
            self.expected_sync_s = (expected if expected == expected else self.deadline_s) + self.period_s
        else:
            cycle = w.target
            if w.sync_s != w.sync_s:
                events.append(NoSync(w.target))
                stats.no_sync += 1
            self.expected_sync_s = (w.sync_s if w.sync_s == w.sync_s else w.started_s) + self.period_s
            for role, fb in (("sun", w.sun), ("ring", w.ring)):
                if fb is None:
                    events.append(MissingFeedback(self._node(role), role, w.target))
                    self._reported_missing[role] = w.target
        if (
            w.command_cycle is not None
            and w.sync_s == w.sync_s
            and w.sync_s < w.command_s
            and w.target == (w.command_cycle + 1) % _M
        ):
            events.append(LateCommand(w.command_cycle, w.command_s - w.sync_s))
        self._cycle = cycle
        return Assembled(
            cycle, started, w.sync_s, w.started_s, w.sun, w.sun_s, w.ring, w.ring_s, self.deadline_s, events
        )

    # ---------------------------------------------------------------- inside

    def _node(self, role: str) -> int:
        return self.sun_node_id if role == "sun" else self.ring_node_id

    def _started(self, w: _Wait, t_s: float) -> None:
        w.started_s = t_s
        self.deadline_s = t_s + self.feedback_timeout_s

    def _skip_to(self, w: _Wait, cycle: int, t_s: float) -> None:
        skipped = (cycle - w.target) % _M
        events = w.events
        # One event per wait however many SYNCs were waiting: from the first cycle
        # expected to the one answered.
        for i, e in enumerate(events):
            if isinstance(e, DeadlineMissed):
                events[i] = DeadlineMissed(e.expected_cycle, cycle, e.skipped + skipped)
                break
        else:
            events.append(DeadlineMissed(w.target, cycle, skipped))
            self.stats.deadline_missed += 1
        self.stats.skipped_cycles += skipped
        w.target = cycle
        w.sync_s = _NAN
        w.sun = w.ring = None
        w.sun_s = w.ring_s = _NAN
        self._started(w, t_s)


def _unwrapped(syncs: Sequence[tuple[float, int]], nominal_s: float) -> list[tuple[float, int]]:
    """``(arrival, counter)`` with the counter unwrapped, duplicates and NaN times out.

    Between two SYNCs the counter moved by its difference modulo 256 plus as many whole
    wraps as the time between their arrivals best fits (a gap of more than 256 cycles, a
    host paused for a quarter second at 1 kHz, is not read as a short one)."""
    out: list[tuple[float, int]] = []
    for t, c in syncs:
        if t != t:
            continue
        if not out:
            out.append((t, c))
            continue
        t0, u0 = out[-1]
        d = (c - u0) % _M
        if d == 0:
            continue  # a duplicate: not a cycle
        wraps = max(0, round(((t - t0) / nominal_s - d) / _M))
        out.append((t, u0 + d + wraps * _M))
    return out


#: SYNCs that arrive closer than this after the one before came in one read after a
#: stall (a TCP transport, a reader that was busy), s; at most a tenth of the period.
#: No real SYNC period is that short: a cycle's SYNC and two FEEDBACKs take over 0.3 ms
#: of a 1 Mbit/s bus.
BURST_GAP_S = 100e-6


def _burst_ends(pts: list[tuple[float, int]], nominal_s: float) -> list[tuple[float, int]]:
    """``pts`` without the SYNCs that were queued: of each run of arrivals closer than
    :data:`BURST_GAP_S` (or a tenth of the period) to the next, only the last, the one
    read soonest after it was sent, is kept. The others arrived when the reader got to
    them, not when they were sent, and a burst that fills the first half of the window
    reads as a short period through both estimators below (5 ms measured as 2.4 ms over
    sim serve under load)."""
    gap = min(BURST_GAP_S, 0.1 * nominal_s)
    return [p for p, q in itertools.zip_longest(pts, pts[1:]) if q is None or q[0] - p[0] >= gap]


def estimate_period_s(syncs: Sequence[tuple[float, int]], nominal_s: float, min_cycles: int = 10) -> float:
    """The SYNC period, s, from ``(arrival s, counter)`` pairs in arrival order; NaN when
    they span fewer than ``min_cycles`` counted cycles.

    A frame can arrive late (queued behind a paused host, bunched with others) but never
    early, so the arrivals that lie lowest against a line of slope ``nominal_s`` are the
    least delayed. The period is the slope between the least delayed SYNC of the first
    half and that of the second half (by counter), not the mean interval nor the span over
    all arrivals: a burst of queued SYNCs at the start has near-zero intervals and would
    read as a short period (0.68 ms for 1 ms, as seen on a loaded machine). SYNCs read in
    one burst count by its last only (:func:`_burst_ends`)."""
    pts = _burst_ends(_unwrapped(syncs, nominal_s), nominal_s)
    if len(pts) < 2 or pts[-1][1] - pts[0][1] < min_cycles:
        return _NAN
    mid = pts[0][1] + (pts[-1][1] - pts[0][1]) / 2
    first = [p for p in pts if p[1] <= mid]
    second = [p for p in pts if p[1] > mid]
    if not first or not second:
        return _NAN

    def lowest(ps: list[tuple[float, int]]) -> tuple[float, int]:
        return min(ps, key=lambda p: p[0] - p[1] * nominal_s)

    (t1, c1), (t2, c2) = lowest(first), lowest(second)
    return (t2 - t1) / (c2 - c1)


def median_interval_period_s(syncs: Sequence[tuple[float, int]], nominal_s: float) -> float:
    """The median over consecutive SYNCs of (time between arrivals / cycles between
    counters), s; NaN for fewer than two. A second opinion for :func:`estimate_period_s`:
    bursts give near-zero intervals, but as long as most intervals are not bursts the
    median is the period. SYNCs read in one burst count by its last only."""
    pts = _burst_ends(_unwrapped(syncs, nominal_s), nominal_s)
    per = [(b[0] - a[0]) / (b[1] - a[1]) for a, b in itertools.pairwise(pts)]
    return statistics.median(per) if per else _NAN
