"""Shared fixtures.

Every async test runs on the event loop the CLI runs on (:func:`dmadrive.rt.new_event_loop`,
timers in microseconds), not asyncio's default (``epoll``, whole milliseconds): a real-time
test of the cycle on the default loop tests a host that wakes up to 1 ms late at every
missing frame, which no command of dmadrive is.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Mapping

import pytest

from dmadrive import rt


def pytest_asyncio_loop_factories(
    config: pytest.Config, item: pytest.Item
) -> Mapping[str, Callable[[], asyncio.AbstractEventLoop]]:
    return {"rt": rt.new_event_loop}
