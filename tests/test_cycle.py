"""The sans-IO cycle assembler (dmadrive/cycle.py): frames and times in, cycles out.

No event loop, no clock, no bus: every case is fed by hand, h11 style.
"""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dmadrive import protocol
from dmadrive.cycle import CycleAssembler, estimate_period_s
from dmadrive.events import DeadlineMissed, LateCommand, LateFeedback, MissingFeedback, NoSync
from dmadrive.protocol import FeedbackStatus

T = 0.001  # period, s
SUN, RING = 1, 2


def fb(node: int, cycle: int) -> protocol.Feedback:
    return protocol.Feedback(node, cycle % protocol.CYCLE_MODULUS, 0.1 * node, 0.0, 0.0, FeedbackStatus(0))


def assembler() -> CycleAssembler:
    """An assembler that has seen cycle 10 complete, its SYNC at 10 ms."""
    asm = CycleAssembler(SUN, RING, T, feedback_timeout_s=0.6 * T, sync_timeout_s=T)
    asm.begin_at_sync(10, 0.010)
    asm.feedback("sun", fb(SUN, 10), 0.0101)
    asm.feedback("ring", fb(RING, 10), 0.0102)
    assert asm.complete
    done = asm.finish()
    assert done.cycle == 10 and done.events == []
    return asm


def test_a_complete_cycle_has_no_events_and_its_times() -> None:
    asm = assembler()
    asm.begin(11, command_cycle=10, command_s=0.0103)
    assert asm.deadline_s == pytest.approx(0.011 + T)  # due at 11 ms, one period of grace
    asm.sync(11, 0.0110)
    assert not asm.complete
    assert asm.deadline_s == pytest.approx(0.011 + 0.6 * T)  # started: the feedback deadline
    asm.feedback("ring", fb(RING, 11), 0.0111)
    asm.feedback("sun", fb(SUN, 11), 0.0112)
    assert asm.complete
    done = asm.finish()
    assert (done.cycle, done.events, done.sync_s, done.feedback_s) == (11, [], 0.0110, 0.0112)
    assert done.sun == fb(SUN, 11) and done.ring == fb(RING, 11)
    assert asm.expected_sync_s == pytest.approx(0.012)


def test_a_backlog_is_skipped_to_the_newest_sync_and_counted_once() -> None:
    asm = assembler()
    asm.begin(11, command_cycle=10, command_s=0.0103)
    # the host was paused 5 ms: cycles 11..15 wait in the queue, in order
    for k in range(11, 16):
        t = 0.0155 + (k - 11) * 1e-6
        asm.sync(k, t)
        asm.feedback("sun", fb(SUN, k), t)
        asm.feedback("ring", fb(RING, k), t)
    done = asm.finish()
    assert done.cycle == 15
    assert done.events == [DeadlineMissed(11, 15, 4)]
    assert asm.stats.deadline_missed == 1 and asm.stats.skipped_cycles == 4
    assert done.sun == fb(SUN, 15) and done.ring == fb(RING, 15)
    # and the next wait is for the cycle after the newest one
    asm.begin(done.cycle + 1, command_cycle=done.cycle, command_s=0.0156)
    assert asm.target == 16


def test_a_skip_over_the_counter_wrap() -> None:
    asm = CycleAssembler(SUN, RING, T, 0.6 * T, T)
    asm.begin_at_sync(254, 0.0)
    asm.feedback("sun", fb(SUN, 254), 0.0)
    asm.feedback("ring", fb(RING, 254), 0.0)
    asm.finish()
    asm.begin(255, command_cycle=254, command_s=0.0001)
    for k in (255, 256, 257):
        asm.sync(k % protocol.CYCLE_MODULUS, 0.003)
    asm.feedback("sun", fb(SUN, 1), 0.003)
    asm.feedback("ring", fb(RING, 1), 0.003)
    done = asm.finish()
    assert done.cycle == 1 and done.events == [DeadlineMissed(255, 1, 2)]


def test_duplicates_keep_the_first_arrival_and_are_counted() -> None:
    asm = assembler()
    asm.begin(11, command_cycle=10, command_s=0.0103)
    asm.sync(11, 0.0110)
    asm.sync(11, 0.0114)  # the same SYNC again, later
    asm.feedback("sun", fb(SUN, 11), 0.0111)
    asm.feedback("sun", protocol.Feedback(SUN, 11, 9.9, 0.0, 0.0, FeedbackStatus(0)), 0.0113)
    asm.feedback("ring", fb(RING, 11), 0.0112)
    done = asm.finish()
    assert done.events == [] and done.sync_s == 0.0110
    assert done.sun == fb(SUN, 11) and done.sun_s == 0.0111
    assert asm.stats.duplicate_frames == 2


def test_older_frames_are_stale_and_a_counter_from_too_far_ahead_is_dropped() -> None:
    asm = assembler()
    asm.begin(11, command_cycle=10, command_s=0.0103)
    asm.sync(9, 0.0105)  # reordered: an older SYNC
    asm.feedback("sun", fb(SUN, 10), 0.0105)  # the previous cycle's, again
    assert asm.stats.stale_frames == 2
    asm.sync(11, 0.0110)
    # 0.1 ms after its SYNC, a FEEDBACK claiming cycle 40: no time for 29 more cycles
    asm.feedback("ring", fb(RING, 40), 0.0111)
    assert asm.stats.out_of_order == 1 and asm.target == 11
    asm.feedback("sun", fb(SUN, 11), 0.0112)
    asm.feedback("ring", fb(RING, 11), 0.0112)
    done = asm.finish()
    assert done.cycle == 11 and done.events == []


def test_a_newer_feedback_without_its_sync_moves_the_wait_when_time_allows() -> None:
    asm = assembler()
    asm.begin(11, command_cycle=10, command_s=0.0103)
    # SYNC 11 and 12 lost; the host was late: FEEDBACK of cycle 12 at 12.1 ms
    asm.feedback("sun", fb(SUN, 12), 0.0121)
    asm.feedback("ring", fb(RING, 12), 0.0122)
    done = asm.finish()
    assert done.cycle == 12
    assert done.events == [DeadlineMissed(11, 12, 1), NoSync(12)]


def test_a_missing_feedback_then_its_late_arrival() -> None:
    asm = assembler()
    asm.begin(11, command_cycle=10, command_s=0.0103)
    asm.sync(11, 0.0110)
    asm.feedback("sun", fb(SUN, 11), 0.0111)
    assert not asm.complete
    done = asm.finish()  # the caller's deadline passed
    assert done.cycle == 11 and done.ring is None and done.events == [MissingFeedback(RING, "ring", 11)]
    assert math.isnan(done.feedback_s)
    asm.begin(12, command_cycle=11, command_s=0.0117)
    asm.feedback("ring", fb(RING, 11), 0.0118)  # the missing one, late
    asm.sync(12, 0.0120)
    asm.feedback("sun", fb(SUN, 12), 0.0121)
    asm.feedback("ring", fb(RING, 12), 0.0121)
    done = asm.finish()
    assert done.events == [LateFeedback(RING, "ring", 11)] and asm.stats.late_feedback == 1


def test_nothing_of_a_cycle_keeps_the_previous_number() -> None:
    asm = assembler()
    asm.begin(11, command_cycle=10, command_s=0.0103)
    done = asm.finish()  # nothing arrived by the deadline
    assert done.cycle == 10 and not done.started and done.events == [NoSync(11)]
    assert asm.stats.no_sync == 1
    assert asm.expected_sync_s == pytest.approx(0.012)  # the next one is due a period later
    asm.begin(11, command_cycle=10, command_s=0.0121)
    assert asm.deadline_s == pytest.approx(0.013)


def test_a_command_sent_after_the_next_sync_is_late() -> None:
    asm = assembler()
    asm.begin(11, command_cycle=10, command_s=0.0113)  # left 0.3 ms after SYNC 11 arrived
    asm.sync(11, 0.0110)
    asm.feedback("sun", fb(SUN, 11), 0.0111)
    asm.feedback("ring", fb(RING, 11), 0.0111)
    done = asm.finish()
    (late,) = done.events
    assert isinstance(late, LateCommand) and late.cycle == 10 and late.late_s == pytest.approx(0.0003)


def test_a_late_command_is_not_reported_for_a_skipped_cycle() -> None:
    # the wait moved on (a backlog): the late COMMAND's cycle is counted in DeadlineMissed
    asm = assembler()
    asm.begin(11, command_cycle=10, command_s=0.0160)
    for k in (11, 12, 13):
        asm.sync(k, 0.0155)
    asm.feedback("sun", fb(SUN, 13), 0.0155)
    asm.feedback("ring", fb(RING, 13), 0.0155)
    assert asm.finish().events == [DeadlineMissed(11, 13, 2)]


# --------------------------------------------------------------------------- the period


def syncs_with_burst(period_s: float, n: int, burst: int, wrap: bool = False) -> list[tuple[float, int]]:
    """``n`` SYNCs at ``period_s``; the first ``burst`` arrive together (queued behind a
    paused host) at the arrival time of the ``burst``-th one."""
    out = []
    c0 = 250 if wrap else 0
    for k in range(n):
        t = max(k, burst) * period_s + (1e-6 * k if k < burst else 0.0)
        out.append((t, (c0 + k) % protocol.CYCLE_MODULUS))
    return out


def test_a_burst_of_queued_syncs_is_not_a_short_period() -> None:
    syncs = syncs_with_burst(T, 30, burst=8)
    # what the span over the second half gives is fine here; over all it would read short
    span_all = (syncs[-1][0] - syncs[0][0]) / 29
    assert span_all < 0.75 * T
    assert estimate_period_s(syncs, T) == pytest.approx(T, rel=0.02)


def test_the_period_with_jitter_and_a_counter_wrap() -> None:
    jitter = [0.0, 0.3, 0.1, 0.0, 0.6, 0.2, 0.0, 0.1, 0.4, 0.0] * 3
    syncs = [(k * T + jitter[k] * T, (250 + k) % protocol.CYCLE_MODULUS) for k in range(30)]
    assert estimate_period_s(syncs, T) == pytest.approx(T, rel=0.02)


def test_a_real_mismatch_is_measured_as_such() -> None:
    two_ms = [(k * 0.002, k) for k in range(30)]
    assert estimate_period_s(two_ms, 0.001) == pytest.approx(0.002, rel=0.01)
    half_ms = syncs_with_burst(0.0005, 40, burst=6)
    assert estimate_period_s(half_ms, 0.001) == pytest.approx(0.0005, rel=0.05)


def test_too_few_cycles_or_duplicates_give_no_estimate() -> None:
    assert math.isnan(estimate_period_s([(0.0, 1), (0.001, 2)], T))
    dup = [(k * 1e-6, 5) for k in range(50)]  # one SYNC, duplicated
    assert math.isnan(estimate_period_s(dup, T))


def test_a_gap_longer_than_the_counter_is_not_read_as_a_short_one() -> None:
    # 10 SYNCs, then the host hears nothing for 300 cycles (> 256), then 10 more
    syncs = [(k * T, k % protocol.CYCLE_MODULUS) for k in range(10)]
    syncs += [(k * T, k % protocol.CYCLE_MODULUS) for k in range(310, 320)]
    assert estimate_period_s(syncs, T) == pytest.approx(T, rel=0.01)


def test_the_median_interval_is_the_period_while_bursts_are_a_minority() -> None:
    from dmadrive.cycle import median_interval_period_s

    assert median_interval_period_s(syncs_with_burst(T, 30, burst=8), T) == pytest.approx(T, rel=0.01)
    assert median_interval_period_s([(k * 0.002, k) for k in range(20)], 0.001) == pytest.approx(0.002)
    assert math.isnan(median_interval_period_s([(0.0, 1)], T))


# The attribute `complete` is kept up to date by every call that changes the wait; it must
# always say what the wait's state says: SYNC or a FEEDBACK of the target in, both FEEDBACKs.
_FEEDS = st.lists(
    st.tuples(
        st.sampled_from(["sync", "sun", "ring", "finish", "begin"]),
        st.integers(-3, 3),  # cycle offset from the target
        st.sampled_from([0.0, 0.0002, 0.0015, 0.01, math.nan]),  # time offset, s (NaN: SYNCs only)
    ),
    max_size=25,
)


@settings(max_examples=300, deadline=None)
@given(_FEEDS)
def test_complete_is_what_the_wait_holds_after_any_sequence_of_frames(feeds: list[tuple[str, int, float]]) -> None:
    asm = assembler()
    asm.begin(11, command_cycle=10, command_s=0.0105)
    t0 = 0.011
    for kind, offset, dt in feeds:
        w = asm._wait
        if w is None:
            asm.begin((asm.latest_sync_cycle or 0) + 1)
            continue
        cycle = (w.target + offset) % protocol.CYCLE_MODULUS
        if kind == "sync":
            asm.sync(cycle, t0 + dt)
        elif kind in ("sun", "ring"):
            asm.feedback(kind, fb(SUN if kind == "sun" else RING, cycle), t0 + (0.0 if math.isnan(dt) else dt))
        elif kind == "finish":
            asm.finish()
        else:
            asm.begin(cycle, now_s=t0)
        w = asm._wait
        expected = w is not None and w.sun is not None and w.ring is not None and w.started_s == w.started_s
        assert asm.complete == expected
