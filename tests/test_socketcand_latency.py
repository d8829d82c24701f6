"""The socketcand path tuned for latency: the server's sockets without Nagle, the host's
client read from its event loop (no reader thread) and opened with ``tcp_tune``, and the
probe that measures SYNC -> COMMAND at a served bench.

Behaviour only; the figures are printed by ``scripts/benchmarks/sim_serve_latency.py``.
"""

from __future__ import annotations

import asyncio
import math
import socket
import threading
import time
from collections.abc import Iterator

import can
import pytest

from dmadrive import protocol
from dmadrive.backend import open_bus
from dmadrive.canbus import CanLink, ReceiveFailed
from dmadrive.config import CanConfig
from dmadrive.socketcand_bus import SocketcandBus
from sim_backend.serve_latency import HISTOGRAM_BINS, LatencyProbe, percentile
from sim_backend.socketcand import SocketcandThread, run_in_thread

TIMEOUT_S = 10.0


@pytest.fixture
def server() -> Iterator[SocketcandThread]:
    handle = run_in_thread(port=0, rawmode_grace_s=0.0)
    try:
        yield handle
    finally:
        handle.stop()


def socketcand_config(port: int, **options: object) -> CanConfig:
    return CanConfig(interface="socketcand", channel="can0", options={"host": "127.0.0.1", "port": port, **options})


async def open_in_thread(cfg: CanConfig) -> can.BusABC:
    # python-can's client blocks in its handshake: never in the loop's thread
    return await asyncio.wait_for(asyncio.to_thread(open_bus, cfg), TIMEOUT_S)


# --------------------------------------------------------------------------- the server


def test_the_servers_sockets_send_without_nagle(server: SocketcandThread) -> None:
    client = socket.create_connection(("127.0.0.1", server.port), timeout=TIMEOUT_S)
    try:
        assert client.recv(16) == b"< hi >"
        (conn,) = list(server.server._connections)
        assert conn.transport is not None
        sock = conn.transport.get_extra_info("socket")
        assert sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY) == 1
    finally:
        client.close()


# --------------------------------------------------------------------------- the host's client


def test_the_host_opens_socketcand_with_tcp_tune_and_a_file_descriptor(server: SocketcandThread) -> None:
    bus = open_bus(socketcand_config(server.port))
    try:
        assert isinstance(bus, SocketcandBus)
        sock = socket.socket(fileno=socket.dup(bus.fileno()))
        try:
            assert sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY) == 1
        finally:
            sock.close()
    finally:
        bus.shutdown()
    # the config may still turn it off (a daemon on a slow link, where Nagle saves packets)
    bus = open_bus(socketcand_config(server.port, tcp_tune=False))
    try:
        sock = socket.socket(fileno=socket.dup(bus.fileno()))
        try:
            assert sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY) == 0
        finally:
            sock.close()
    finally:
        bus.shutdown()


def test_a_socketcand_config_without_host_is_a_user_error() -> None:
    from dmadrive.backend import HardwareBackend
    from dmadrive.config import Config
    from dmadrive.errors import UserError

    cfg = Config()
    cfg.can = CanConfig(interface="socketcand", channel="can0", options={})
    with pytest.raises(UserError, match="cannot open interface 'socketcand'"):
        asyncio.run(HardwareBackend(cfg).open())


async def test_the_link_reads_socketcand_from_its_loop_and_gets_every_frame_of_one_read(
    server: SocketcandThread,
) -> None:
    link = CanLink(await open_in_thread(socketcand_config(server.port)), own_bus=True)
    try:
        link.start()
        assert link._notifier is None, "a reader thread was started for a bus the loop can watch"
        await asyncio.to_thread(server.wait_for_clients, 1, TIMEOUT_S)
        # SYNC and both FEEDBACKs as the bench sends them: one batch, one TCP write, so
        # one read of python-can's brings all three and the socket is then not readable.
        sender = threading.Thread(
            target=lambda: [
                server.broadcast(can.Message(arbitration_id=0x100 + i, data=bytes([i]), is_extended_id=False))
                for i in range(3)
            ]
        )
        sender.start()
        sender.join(TIMEOUT_S)
        got = [await link.recv(TIMEOUT_S) for _ in range(3)]
        assert [m.arbitration_id for m in got if m is not None] == [0x100, 0x101, 0x102]
        # python-can names its reader thread 'Notifier for bus "..."'
        assert not [t.name for t in threading.enumerate() if t.name.startswith("Notifier for bus")]
        # and what the host sends reaches the server
        assert link.send(protocol.encode(protocol.Sync(7)))
    finally:
        link.close()


async def test_a_server_that_closes_ends_the_link_s_receive_without_spinning() -> None:
    handle = run_in_thread(port=0, rawmode_grace_s=0.0)
    link = CanLink(await open_in_thread(socketcand_config(handle.port)), own_bus=True)
    try:
        link.start()
        await asyncio.to_thread(handle.wait_for_clients, 1, TIMEOUT_S)
        await asyncio.to_thread(handle.stop)
        deadline = time.monotonic() + TIMEOUT_S
        while not any(isinstance(e, ReceiveFailed) for e in link.take_events()):
            assert time.monotonic() < deadline, "the link never noticed the server had gone"
            await asyncio.sleep(0.01)
        assert link._reader_fd is None  # no longer watched: end of file is always readable
        # the loop is not spinning on the dead socket: a short sleep is a short sleep
        t0 = time.process_time()
        await asyncio.sleep(0.2)
        assert time.process_time() - t0 < 0.1
    finally:
        link.close()


# --------------------------------------------------------------------------- the probe


def test_percentile_is_nearest_rank() -> None:
    assert math.isnan(percentile([], 0.5))
    assert percentile([1.0, 2.0, 3.0, 4.0], 0.5) == 2.0
    assert percentile([float(i) for i in range(1, 101)], 0.99) == 99.0
    assert percentile([5.0], 0.99) == 5.0


def test_the_probe_times_commands_against_their_sync_and_counts_late_ones() -> None:
    p = LatencyProbe()
    p.sync(0, 10.000)  # before the host: never answered, not the host's
    p.sync(1, 10.001)
    p.written(10.0011)
    p.arrived(1, 10.0013)
    p.taken(1, 10.0014)  # 0.4 ms, on time
    p.taken(1, 10.0016)  # a second copy changes nothing
    p.sync(2, 10.002)
    # no COMMAND for cycle 2
    p.sync(3, 10.003)
    p.sync(4, 10.004)
    p.arrived(3, 10.0041)
    p.taken(3, 10.0042)  # after SYNC 4 went out: stale for the firmware, 1.2 ms
    p.taken(4, 10.0047)  # 0.7 ms
    p.sync(5, 10.005)  # after the host's last COMMAND: not counted
    s = p.summary()
    assert (s.cycles, s.on_time, s.late, s.unanswered) == (4, 2, 1, 1)
    assert s.p50_ms == pytest.approx(0.7) and s.max_ms == pytest.approx(1.2)
    assert s.socket_max_ms == pytest.approx(1.1)
    assert s.written_p50_ms == pytest.approx(0.1)
    assert len(s.histogram_0_1ms) == HISTOGRAM_BINS + 1 and sum(s.histogram_0_1ms) == 3
    assert s.histogram_0_1ms[4] == 1 and s.histogram_0_1ms[7] == 1 and s.histogram_0_1ms[12] == 1
    assert "1 late" in s.line() and "#" in s.histogram_line()
    assert s.as_dict()["late"] == 1
    p.reset()
    empty = p.summary()
    assert empty.cycles == 0 and empty.as_dict()["p50_ms"] is None


def test_the_probe_matches_a_wrapped_counter_to_its_latest_sync() -> None:
    p = LatencyProbe()
    for k in range(protocol.CYCLE_MODULUS + 1):  # counter 0 comes twice
        p.sync(k % protocol.CYCLE_MODULUS, k * 0.001)
        p.taken(k % protocol.CYCLE_MODULUS, k * 0.001 + 0.0003)
    s = p.summary()
    # the second counter 0 is its own cycle, on time: not the first 0's, 256 ms late
    assert (s.cycles, s.on_time, s.late, s.unanswered) == (protocol.CYCLE_MODULUS + 1, protocol.CYCLE_MODULUS + 1, 0, 0)
    assert s.max_ms == pytest.approx(0.3)


def test_percentile_of_counts_ranks_as_percentile_of_the_values() -> None:
    import random

    from dmadrive.quantiles import percentile_of_counts

    rng = random.Random(7)
    for _ in range(200):
        values = [rng.randint(0, 30) for _ in range(rng.randint(1, 60))]
        counts = {v: values.count(v) for v in set(values)}
        for q in (0.0, 0.01, 0.5, 0.9, 0.99, 1.0):
            assert percentile_of_counts(counts, q) == percentile(values, q)
    assert math.isnan(percentile_of_counts({}, 0.5))


class _KeepEverything:
    """The probe as it was, holding every cycle's times for the whole session: the reference."""

    def __init__(self) -> None:
        self.sync_t: dict[int, float] = {}
        self.sync_index: dict[int, int] = {}
        self.syncs = 0
        self.latest: int | None = None
        self.arrived_at: dict[int, float] = {}
        self.written_at: dict[int, float] = {}
        self.taken_at: dict[int, tuple[float, bool]] = {}

    def sync(self, cycle: int, t: float) -> None:
        self.sync_t[cycle], self.sync_index[cycle], self.latest = t, self.syncs, cycle
        self.syncs += 1

    def written(self, t: float) -> None:
        i = self.syncs - 1
        if i >= 0 and i not in self.written_at and self.latest is not None:
            self.written_at[i] = t - self.sync_t[self.latest]

    def arrived(self, cycle: int, t: float) -> None:
        i = self.sync_index.get(cycle)
        if i is not None and i not in self.arrived_at:
            self.arrived_at[i] = t - self.sync_t[cycle]

    def taken(self, cycle: int, t: float) -> None:
        i = self.sync_index.get(cycle)
        if i is not None and i not in self.taken_at:
            self.taken_at[i] = (t - self.sync_t[cycle], cycle != self.latest)

    def figures(self) -> dict[str, float]:
        def ms(values: list[float]) -> list[float]:
            return [round(v * 1e6) / 1e3 for v in values]  # the probe counts whole µs

        first, last = min(self.taken_at), max(self.taken_at)
        bench = ms([dt for dt, _ in self.taken_at.values()])
        socket = ms([dt for i, dt in self.arrived_at.items() if first <= i <= last])
        wrote = ms([dt for i, dt in self.written_at.items() if first <= i <= last])
        late = sum(1 for _, is_late in self.taken_at.values() if is_late)
        return {
            "cycles": last - first + 1,
            "late": late,
            "on_time": len(bench) - late,
            "p50_ms": percentile(bench, 0.5),
            "p99_ms": percentile(bench, 0.99),
            "max_ms": max(bench),
            "socket_p50_ms": percentile(socket, 0.5),
            "socket_p99_ms": percentile(socket, 0.99),
            "socket_max_ms": max(socket),
            "written_p50_ms": percentile(wrote, 0.5),
            "written_p99_ms": percentile(wrote, 0.99),
            "written_max_ms": max(wrote),
        }


def test_a_long_session_keeps_bounded_memory_and_the_same_figures() -> None:
    """Hours of a session must not grow the probe (a lab leaves a host on the served bench):
    past two counter wraps a cycle's times become counts, and the summary is what keeping
    every time gives (to the microsecond). The host joins late, falls silent for a while in
    the middle (the SYNCs meanwhile are the host's: it comes back) and leaves well before
    the end (those are not); some COMMANDs never reach the bench, some are late."""
    import random

    rng = random.Random(3)
    probe, ref = LatencyProbe(), _KeepEverything()
    stale: tuple[int, float] | None = None  # a COMMAND that reaches the bench after the next SYNC
    held = 0
    for k in range(20_000):
        t, cycle = k * 0.001, k % protocol.CYCLE_MODULUS
        host = 300 <= k < 19_000 and not 8_000 <= k < 9_500
        # the server's write: its own figure before the host (not counted), in its silence
        # (counted: it comes back) and after it left (not counted), so each rule shows
        w = t + (0.0009 if k < 300 else 0.0007 if k >= 19_000 else 0.0005 if not host else rng.uniform(0.00002, 0.0002))
        for p in (probe, ref):
            p.sync(cycle, t)
            p.written(w)
            if stale is not None:
                p.taken(*stale)
        stale = None
        if host:
            a = t + rng.uniform(0.0001, 0.0008)
            fate = rng.random()
            for p in (probe, ref):
                p.arrived(cycle, a)
            if fate < 0.02:
                pass  # lost on its way to the bench: unanswered
            elif fate < 0.03:
                stale = (cycle, t + 0.0012)
            else:
                b = a + rng.uniform(0.0, 0.0001)
                for p in (probe, ref):
                    p.taken(cycle, b)
        held = max(held, len(probe._taken) + len(probe._arrived) + len(probe._written))
    assert held <= 3 * (2 * protocol.CYCLE_MODULUS + 2)  # the live window, not the session
    got = probe.summary().as_dict()
    want = ref.figures()
    for key, value in want.items():
        assert got[key] == pytest.approx(value, abs=1e-9), key
    assert got["unanswered"] == got["cycles"] - got["on_time"] - got["late"] > 0
    assert got["written_max_ms"] == pytest.approx(0.5)  # the silence's writes: the host's span
    assert sum(probe.summary().histogram_0_1ms) == got["on_time"] + got["late"]
