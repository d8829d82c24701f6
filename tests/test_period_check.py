"""The start-up period check against SYNCs read in bursts (a TCP transport such as
``sim serve``, a host busy during start-up): a burst is queuing, not a period; a real
mismatch is still measured as one."""

from __future__ import annotations

import pytest

from dmadrive.cycle import estimate_period_s, median_interval_period_s


def queued_then_regular(period_s: float, n: int, burst: int, read_gap_s: float = 15e-6) -> list[tuple[float, int]]:
    """``n`` SYNCs at ``period_s``; the first ``burst`` sat in a socket while the host was
    busy and were read together, ``read_gap_s`` apart, just after SYNC ``burst - 1``'s time
    plus a stall."""
    stall_s = 3 * period_s
    out = []
    for k in range(n):
        if k < burst:
            t = (burst - 1) * period_s + stall_s + k * read_gap_s
        else:
            t = k * period_s + stall_s + 0.0001 * (k % 3)
        out.append((t, k))
    return out


def test_a_burst_that_fills_the_first_half_is_not_a_short_period() -> None:
    # 5 ms: 14 queued SYNCs read in one go, then 10 on time. Every SYNC of the first half
    # is in the burst and more than half the intervals are bursts: judged by arrival
    # times alone the estimators read 2.46 ms and 0.015 ms, and start-up raised
    # PeriodMismatch (as seen over sim serve: 2.4 ms for 5 ms).
    T = 0.005
    for n, burst in ((24, 14), (30, 18)):
        syncs = queued_then_regular(T, n, burst=burst)
        assert estimate_period_s(syncs, T) == pytest.approx(T, rel=0.05)
        assert median_interval_period_s(syncs, T) == pytest.approx(T, rel=0.05)


def test_a_real_mismatch_is_still_measured_burst_or_not() -> None:
    # the bus runs at 1 ms, the host was set up for 5 ms: 1 ms apart is no burst
    one_ms = [(k * 0.001, k) for k in range(40)]
    assert estimate_period_s(one_ms, 0.005) == pytest.approx(0.001, rel=0.01)
    assert median_interval_period_s(one_ms, 0.005) == pytest.approx(0.001, rel=0.01)
    # and with a burst at the start: the SYNCs after it still say 1 ms
    bursty = queued_then_regular(0.001, 40, burst=10)
    assert estimate_period_s(bursty, 0.005) == pytest.approx(0.001, rel=0.1)
    assert median_interval_period_s(bursty, 0.005) == pytest.approx(0.001, rel=0.1)
    # 0.5 ms on a 1 ms set-up (the shortest case the check is for): measured
    half = [(k * 0.0005, k) for k in range(40)]
    assert estimate_period_s(half, 0.001) == pytest.approx(0.0005, rel=0.01)


def test_a_window_that_is_all_burst_gives_no_estimate_rather_than_a_wrong_one() -> None:
    T = 0.005
    syncs = queued_then_regular(T, 20, burst=20)
    assert estimate_period_s(syncs, T) != estimate_period_s(syncs, T)  # NaN: nothing to judge
