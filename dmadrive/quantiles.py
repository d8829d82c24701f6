"""Nearest-rank quantiles, the one definition for the timing figures (``dmadrive timing``,
the served bench's latency probe).

Nearest rank, not interpolation: the p99 of 10 000 cycles is a latency that some cycle
really had. Pure: no I/O, nothing imported beyond the standard library, so the simulated
bench's processes can use it without the driver.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import TypeVar

__all__ = ["percentile", "percentile_of_counts"]

_V = TypeVar("_V", bound=float)


def percentile(values: Iterable[float], q: float) -> float:
    """The ``q`` quantile (0..1) of ``values`` (any order) by the nearest-rank rule; NaN for
    none. Already sorted input costs one linear pass (Timsort finds the run)."""
    s = sorted(values)
    if not s:
        return math.nan
    return s[min(len(s), max(1, math.ceil(q * len(s)))) - 1]


def percentile_of_counts(counts: Mapping[_V, int], q: float) -> _V | float:
    """:func:`percentile` of a multiset given as value -> how many times it occurred (a
    histogram of exact values, which stays small where the values repeat); NaN for none."""
    n = sum(counts.values())
    if n <= 0:
        return math.nan
    rank = min(n, max(1, math.ceil(q * n)))
    seen = 0
    for value in sorted(counts):
        seen += counts[value]
        if seen >= rank:
            return value
    return math.nan  # (not reached: the counts sum to n)
