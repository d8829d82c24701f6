"""How late the host's COMMANDs reach a served bench: SYNC -> COMMAND latency per session.

The firmware takes only a COMMAND that carries the latest SYNC's counter
(``controller._on_command``, PROTOCOL.md): one that reaches the bench after the next SYNC
is stale and feeds no watchdog. Over ``dmadrive sim serve`` the COMMAND makes a round
trip through two TCP stacks and two Python processes, so this is the figure that decides
whether a period holds. :class:`LatencyProbe` measures it at three points, from the moment
the bench handed the SYNC to the server (all times ``time.perf_counter`` s):

* ``written``: when the server had written the SYNC to the clients' sockets;
* ``socket``: when the server read the COMMAND off the client's socket;
* ``bench``: when the bench's thread took it to the controllers (what the firmware sees).
  ``socket - written`` is the host's share: two TCP hops and the host's own work. With
  the server in the bench's own thread (:mod:`.socketcand_bridge`) ``bench - socket`` is
  nearly nil; with a server on another thread it is that hand-over.

Only the first COMMAND for each SYNC counts. A COMMAND is *late* when it reaches the bench
after the next SYNC went out (the firmware drops it as stale); a cycle is *unanswered*
when none arrived at all. Cycles before the host's first COMMAND and after its last are
not the host's (the bench ticks whether a host is there or not) and are not counted.

Pure bookkeeping over numbers, no I/O, no clock of its own (dict stores, atomic under
the GIL should the server run in another thread than the bench). Its memory is bounded
however long a session runs (a lab may leave a host on the served bench all day): a
cycle's times are kept one by one only while a COMMAND could still match it (two counter
wraps); then they become counts per whole microsecond, which the summary ranks by the same
nearest-rank rule (to the microsecond it prints).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import asdict, dataclass
from typing import Any

from dmadrive.protocol import CYCLE_MODULUS
from dmadrive.quantiles import percentile, percentile_of_counts

__all__ = ["HISTOGRAM_BINS", "LatencyProbe", "LatencySummary", "percentile"]

#: 0.1 ms bins of the histogram below its open last bin (so 0 .. 3 ms, then >= 3 ms)
HISTOGRAM_BINS = 30

#: a SYNC's times are held one by one for this many SYNCs after it (no COMMAND can match it
#: once its counter is reused, one wrap later; the second wrap is a margin for a server
#: thread that looked its counter up just before), then counted per microsecond
_LIVE_SYNCS = 2 * CYCLE_MODULUS


def _us(dt_s: float) -> int:
    return round(dt_s * 1e6)


@dataclass(frozen=True, slots=True)
class LatencySummary:
    """One session's SYNC -> COMMAND latencies, ms, and what became of its cycles."""

    cycles: int
    on_time: int
    late: int
    unanswered: int
    p50_ms: float
    p99_ms: float
    max_ms: float
    socket_p50_ms: float
    socket_p99_ms: float
    socket_max_ms: float
    written_p50_ms: float = math.nan
    written_p99_ms: float = math.nan
    written_max_ms: float = math.nan
    #: COMMANDs at the bench by latency: counts per 0.1 ms bin from 0, the last bin open
    histogram_0_1ms: tuple[int, ...] = ()

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready: NaN (nothing measured) becomes None."""
        return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in asdict(self).items()}

    def line(self) -> str:
        """One line for a log: counts, then p50/p99/max at the bench and at the socket."""

        def ms(v: float) -> str:
            return "-" if math.isnan(v) else f"{v:.3f}"

        return (
            f"{self.cycles} cycles: {self.on_time} on time, {self.late} late, {self.unanswered} unanswered; "
            f"SYNC->COMMAND at the bench p50 {ms(self.p50_ms)} p99 {ms(self.p99_ms)} max {ms(self.max_ms)} ms, "
            f"off the socket p50 {ms(self.socket_p50_ms)} p99 {ms(self.socket_p99_ms)} "
            f"max {ms(self.socket_max_ms)} ms; SYNC written p50 {ms(self.written_p50_ms)} "
            f"p99 {ms(self.written_p99_ms)} max {ms(self.written_max_ms)} ms"
        )

    def histogram_line(self, width: int = 40) -> str:
        """The histogram as text bars, one line per 0.1 ms bin that has counts."""
        h = self.histogram_0_1ms
        top = max(h, default=0)
        rows = []
        for i, n in enumerate(h):
            if not n:
                continue
            label = f">= {i / 10:.1f}" if i == len(h) - 1 else f"{i / 10:.1f}-{(i + 1) / 10:.1f}"
            rows.append(f"  {label:>9} ms {n:>6} {'#' * max(1, round(width * n / top))}")
        return "\n".join(rows)


class LatencyProbe:
    """Records one session's SYNCs and the COMMANDs answering them (see the module
    docstring). Counters wrap (``CYCLE_MODULUS``): a COMMAND is matched to the latest SYNC
    that carried its counter."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Forget everything: a new session starts."""
        self._sync_t: dict[int, float] = {}  # counter -> when its latest SYNC went out
        self._sync_index: dict[int, int] = {}  # counter -> that SYNC's ordinal in the session
        self._syncs = 0
        self._latest: int | None = None
        # the live SYNCs (the latest _LIVE_SYNCS), by ordinal, in s
        self._arrived: dict[int, float] = {}  # ordinal -> first arrival off the socket
        self._written: dict[int, float] = {}  # ordinal -> when the SYNC's batch was written
        self._taken: dict[int, tuple[float, bool]] = {}  # ordinal -> (first at the bench, late)
        self._first_taken: int | None = None  # ordinals of the host's first and last COMMAND
        self._last_taken: int | None = None
        # the older ones, as counts per whole µs: at the bench, and off the socket and
        # written within the host's COMMANDs; the "tail" ones were after its last COMMAND
        # when they were counted (they join the rest if another COMMAND comes)
        self._done_bench: Counter[int] = Counter()
        self._done_late = 0
        self._done_socket: Counter[int] = Counter()
        self._done_written: Counter[int] = Counter()
        self._tail_socket: Counter[int] = Counter()
        self._tail_written: Counter[int] = Counter()

    def sync(self, cycle: int, t_s: float) -> None:
        """The bench put the SYNC of ``cycle`` on the bus at ``t_s``."""
        self._sync_t[cycle] = t_s
        self._sync_index[cycle] = self._syncs
        self._syncs += 1
        self._latest = cycle
        if self._syncs > _LIVE_SYNCS:
            self._count_done(self._syncs - 1 - _LIVE_SYNCS)

    def _count_done(self, index: int) -> None:
        """The SYNC of ordinal ``index`` can no longer be answered: its times become counts."""
        taken = self._taken.pop(index, None)
        arrived = self._arrived.pop(index, None)
        written = self._written.pop(index, None)
        if taken is not None:
            self._done_bench[_us(taken[0])] += 1
            self._done_late += taken[1]
        first, last = self._first_taken, self._last_taken
        if first is None or last is None or index < first:
            return  # before the host's first COMMAND (none can come for it now): not the host's
        socket, wrote = (
            (self._done_socket, self._done_written) if index <= last else (self._tail_socket, self._tail_written)
        )
        if arrived is not None:
            socket[_us(arrived)] += 1
        if written is not None:
            wrote[_us(written)] += 1

    def written(self, t_s: float) -> None:
        """The server's loop wrote a batch of frames to its clients at ``t_s``: the first
        write after a SYNC is that SYNC's."""
        index = self._syncs - 1
        if index >= 0 and index not in self._written and self._latest is not None:
            self._written[index] = t_s - self._sync_t[self._latest]

    def arrived(self, cycle: int, t_s: float) -> None:
        """A COMMAND for ``cycle`` came off a client's socket at ``t_s``."""
        index = self._sync_index.get(cycle)
        if index is not None and index not in self._arrived:
            self._arrived[index] = t_s - self._sync_t[cycle]

    def taken(self, cycle: int, t_s: float) -> None:
        """The bench's thread handed a COMMAND for ``cycle`` to the controllers at ``t_s``."""
        index = self._sync_index.get(cycle)
        if index is not None and index not in self._taken:
            self._taken[index] = (t_s - self._sync_t[cycle], cycle != self._latest)
            if self._first_taken is None or index < self._first_taken:
                self._first_taken = index
            if self._last_taken is None or index > self._last_taken:
                self._last_taken = index
                if self._tail_socket or self._tail_written:  # counted ones before it: the host's after all
                    self._done_socket.update(self._tail_socket)
                    self._done_written.update(self._tail_written)
                    self._tail_socket.clear()
                    self._tail_written.clear()

    def summary(self) -> LatencySummary:
        taken = dict(self._taken)
        first, last = self._first_taken, self._last_taken
        if first is None or last is None:
            nan = math.nan
            return LatencySummary(0, 0, 0, 0, nan, nan, nan, nan, nan, nan)
        at_bench = Counter(dict(self._done_bench))
        at_bench.update(_us(dt) for dt, _ in taken.values())
        late = self._done_late + sum(1 for _, is_late in taken.values() if is_late)
        at_socket = Counter(dict(self._done_socket))
        at_socket.update(_us(dt) for i, dt in list(self._arrived.items()) if first <= i <= last)
        written = Counter(dict(self._done_written))
        written.update(_us(dt) for i, dt in list(self._written.items()) if first <= i <= last)
        bins = [0] * (HISTOGRAM_BINS + 1)
        for us, n in at_bench.items():
            bins[min(us // 100, HISTOGRAM_BINS) if us >= 0 else 0] += n
        cycles = last - first + 1
        n_taken = at_bench.total()

        def ms(counts: Counter[int], q: float) -> float:
            return percentile_of_counts(counts, q) * 1e-3

        def max_ms(counts: Counter[int]) -> float:
            return max(counts) * 1e-3 if counts else math.nan

        return LatencySummary(
            cycles=cycles,
            on_time=n_taken - late,
            late=late,
            unanswered=cycles - n_taken,
            p50_ms=ms(at_bench, 0.5),
            p99_ms=ms(at_bench, 0.99),
            max_ms=max_ms(at_bench),
            socket_p50_ms=ms(at_socket, 0.5),
            socket_p99_ms=ms(at_socket, 0.99),
            socket_max_ms=max_ms(at_socket),
            written_p50_ms=ms(written, 0.5),
            written_p99_ms=ms(written, 0.99),
            written_max_ms=max_ms(written),
            histogram_0_1ms=tuple(bins),
        )
