"""The served bench's socketcand bus, served by the thread that reads it (as the bench's
runner does), reached by python-can's stock socketcand client.

Every wait has a timeout: a broken server fails a test, it never hangs the suite.
"""

from __future__ import annotations

import concurrent.futures
import socket
import threading
import time
from collections.abc import Callable, Iterator

import can
import pytest

from sim_backend.socketcand_bridge import SocketcandBridge

TIMEOUT_S = 10.0
_pool = concurrent.futures.ThreadPoolExecutor(max_workers=4, thread_name_prefix="client-open")


class Served:
    """A bridge and a thread that serves it the way the bench's runner does: ``recv``
    with a short timeout in a loop, the frames it returns collected."""

    def __init__(self, **options: object) -> None:
        self.bridge = SocketcandBridge(port=0, rawmode_grace_s=0.0, **options)  # type: ignore[arg-type]
        self.got: list[can.Message] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            m = self.bridge.recv(0.01)
            if m is not None:
                self.got.append(m)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(TIMEOUT_S)
        self.bridge.shutdown()


@pytest.fixture
def served() -> Iterator[Served]:
    s = Served()
    try:
        yield s
    finally:
        s.close()


def open_client(port: int, channel: str = "can0") -> can.BusABC:
    future = _pool.submit(can.Bus, interface="socketcand", host="127.0.0.1", port=port, channel=channel)
    return future.result(TIMEOUT_S)


def wait_until(condition: Callable[[], bool], what: str) -> None:
    deadline = time.monotonic() + TIMEOUT_S
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.005)


def frame(arbitration_id: int, data: bytes = b"") -> can.Message:
    return can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False)


def test_frames_go_both_ways_with_the_stock_client(served: Served) -> None:
    bus = open_client(served.bridge.port)
    try:
        wait_until(lambda: served.bridge.clients == 1, "the client to receive")
        served.bridge.send(frame(0x10, b"\x05"))
        m = bus.recv(TIMEOUT_S)
        assert m is not None and (m.arbitration_id, bytes(m.data)) == (0x10, b"\x05")
        bus.send(frame(0x20, b"\x01\x02"))
        wait_until(lambda: any(g.arbitration_id == 0x20 for g in served.got), "the client's frame")
        (g,) = [g for g in served.got if g.arbitration_id == 0x20]
        assert bytes(g.data) == b"\x01\x02"
    finally:
        bus.shutdown()


def test_a_clients_frame_reaches_the_other_clients_not_itself(served: Served) -> None:
    a, b = open_client(served.bridge.port), open_client(served.bridge.port)
    try:
        wait_until(lambda: served.bridge.clients == 2, "both clients to receive")
        a.send(frame(0x21, b"\x07"))
        m = b.recv(TIMEOUT_S)
        assert m is not None and m.arbitration_id == 0x21
        assert a.recv(0.2) is None
    finally:
        a.shutdown()
        b.shutdown()


def test_accepted_sockets_send_without_nagle(served: Served) -> None:
    client = socket.create_connection(("127.0.0.1", served.bridge.port), timeout=TIMEOUT_S)
    try:
        assert client.recv(16) == b"< hi >"
        (c,) = served.bridge._clients
        assert c.sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY) == 1
    finally:
        client.close()


def test_the_bench_query_is_answered_and_the_connection_closed() -> None:
    s = Served(bench_check=lambda expected: None if expected.get("mode") == "dma" else "mode differs")
    try:
        for query, answer in (
            (b"< dmadrive_bench mode=dma >", b"< ok >"),
            (b"< dmadrive_bench mode=sda-sun >", b"< error dmadrive_bench: mode differs >"),
        ):
            client = socket.create_connection(("127.0.0.1", s.bridge.port), timeout=TIMEOUT_S)
            try:
                assert client.recv(16) == b"< hi >"
                client.sendall(query)
                got = b""
                while chunk := client.recv(256):
                    got += chunk
                assert got == answer  # then end of file: closed by the server
            finally:
                client.close()
    finally:
        s.close()


def test_a_wrong_channel_is_refused(served: Served) -> None:
    with pytest.raises(can.CanError):
        open_client(served.bridge.port, channel="can1")


def test_a_client_that_does_not_read_is_skipped_not_waited_for() -> None:
    s = Served(max_buffered_bytes=4096)
    client = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    client.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # fills fast
    client.settimeout(TIMEOUT_S)
    try:
        client.connect(("127.0.0.1", s.bridge.port))
        assert client.recv(16) == b"< hi >"
        client.sendall(b"< open can0 >")
        assert client.recv(16) == b"< ok >"
        client.sendall(b"< rawmode >")
        assert client.recv(16) == b"< ok >"
        client.sendall(b"< echo >")  # proof it read the "< ok >": frames from now on
        wait_until(lambda: s.bridge.clients == 1, "the client to receive")
        # ... and never reads again
        t0 = time.monotonic()
        for _ in range(100_000):  # ~4.5 MB: more than the kernel buffers of both ends
            s.bridge.send(frame(0x30, bytes(8)))
        assert time.monotonic() - t0 < 8.0
        assert s.bridge.stats.dropped > 0
    finally:
        client.close()
        s.close()


def test_a_session_ends_when_the_client_that_drove_the_bus_leaves_not_a_listener(served: Served) -> None:
    ended: list[float] = []
    served.bridge.on_session_end = lambda: ended.append(time.monotonic())
    listener = open_client(served.bridge.port)
    listener.shutdown()
    time.sleep(0.2)
    assert ended == []
    host = open_client(served.bridge.port)
    host.send(frame(0x20, b"\x00"))
    wait_until(lambda: bool(served.got), "the host's frame")
    host.shutdown()
    wait_until(lambda: len(ended) == 1, "the session's end")


def test_the_probe_times_a_command_against_its_sync(served: Served) -> None:
    from dmadrive import protocol

    bus = open_client(served.bridge.port)
    try:
        wait_until(lambda: served.bridge.clients == 1, "the client to receive")
        for k in range(3):
            served.bridge.send(protocol.encode(protocol.Sync(k)))
            sync = bus.recv(TIMEOUT_S)
            assert sync is not None
            bus.send(protocol.encode(protocol.Command(k, 0.0, 0.0)))
            wait_until(lambda k=k: sum(g.arbitration_id == 0x20 for g in served.got) == k + 1, "the COMMAND")
        s = served.bridge.probe.summary()
        assert (s.cycles, s.on_time, s.late, s.unanswered) == (3, 3, 0, 0)
        assert 0 < s.p50_ms < TIMEOUT_S * 1e3
    finally:
        bus.shutdown()


def test_a_busy_port_is_reported(served: Served) -> None:
    with pytest.raises(OSError, match=f"127.0.0.1:{served.bridge.port}"):
        SocketcandBridge(port=served.bridge.port)
