"""Nearest-rank quantiles, the one definition for the timing figures (``dmadrive timing``,
the served bench's latency probe).

Nearest rank, not interpolation: the p99 of 10 000 cycles is a latency that some cycle
really had. Pure: no I/O, nothing imported beyond the standard library, so the simulated
bench's processes can use it without the driver.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

__all__ = ["percentile"]


def percentile(values: Iterable[float], q: float) -> float:
    """The ``q`` quantile (0..1) of ``values`` (any order) by the nearest-rank rule; NaN for
    none. Already sorted input costs one linear pass (Timsort finds the run)."""
    s = sorted(values)
    if not s:
        return math.nan
    return s[min(len(s), max(1, math.ceil(q * len(s)))) - 1]
