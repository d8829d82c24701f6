"""The socketcand server on 127.0.0.1, reached by python-can's stock socketcand client.

python-can's client blocks in ``recv`` during its handshake, so clients are opened in a
worker thread with a timeout and every ``recv`` has one: a broken server fails a test, it
never hangs the suite.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import queue
import socket
import threading
import time
from collections.abc import Iterator

import can
import pytest

from sim_backend.socketcand import SocketcandServer, SocketcandThread, run_in_thread

TIMEOUT_S = 10.0
_pool = concurrent.futures.ThreadPoolExecutor(max_workers=4, thread_name_prefix="client-open")


def open_client(port: int, channel: str = "can0") -> can.BusABC:
    future = _pool.submit(can.Bus, interface="socketcand", host="127.0.0.1", port=port, channel=channel)
    return future.result(TIMEOUT_S)


def recv(bus: can.BusABC) -> can.Message:
    msg = bus.recv(TIMEOUT_S)
    assert msg is not None, "no frame within the timeout"
    return msg


def wait_until(condition, what: str) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + TIMEOUT_S
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.005)


@pytest.fixture
def received() -> queue.Queue[can.Message]:
    return queue.Queue()


@pytest.fixture
def server(received: queue.Queue[can.Message]) -> Iterator[SocketcandThread]:
    handle = run_in_thread(port=0, on_frame=received.put)
    try:
        yield handle
    finally:
        handle.stop()


def test_binds_loopback_and_a_free_port(server: SocketcandThread) -> None:
    assert server.server.host == "127.0.0.1"
    assert server.port > 0
    with socket.create_connection(("127.0.0.1", server.port), timeout=TIMEOUT_S) as sock:
        assert sock.recv(256) == b"< hi >"


def test_client_receives_broadcast_frames(server: SocketcandThread) -> None:
    bus = open_client(server.port)
    try:
        assert server.wait_for_clients(1, TIMEOUT_S)
        sent = [
            can.Message(
                timestamp=1700000000.0 + dlc / 4,
                arbitration_id=0x100 + dlc,
                data=bytes(range(1, dlc + 1)),
                is_extended_id=False,
            )
            for dlc in range(9)
        ]
        sent.append(
            can.Message(timestamp=1700000003.000001, arbitration_id=0x18FF00AA, data=b"\x55", is_extended_id=True)
        )
        for frame in sent:
            server.broadcast(frame)
        for frame in sent:
            got = recv(bus)
            assert (got.arbitration_id, got.is_extended_id, got.dlc, bytes(got.data)) == (
                frame.arbitration_id,
                frame.is_extended_id,
                frame.dlc,
                bytes(frame.data),
            )
            assert round(got.timestamp * 1e6) == round(frame.timestamp * 1e6)
            assert got.channel == "can0"
        # The counter is the server thread's; it may lag the bytes the client already read.
        deadline = time.monotonic() + TIMEOUT_S
        while server.stats.frames_out < len(sent) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert server.stats.frames_out == len(sent)
    finally:
        bus.shutdown()


def test_client_sends_arrive_at_on_frame(server: SocketcandThread, received: queue.Queue[can.Message]) -> None:
    bus = open_client(server.port)
    try:
        sent = [
            can.Message(arbitration_id=0x7F0 + dlc, data=bytes([0xA0 + dlc] * dlc), is_extended_id=False)
            for dlc in range(9)
        ]
        sent.append(can.Message(arbitration_id=0x1ABCDEF0, data=b"", is_extended_id=True))
        for frame in sent:
            bus.send(frame)
        for frame in sent:
            got = received.get(timeout=TIMEOUT_S)
            assert (got.arbitration_id, got.is_extended_id, got.dlc, bytes(got.data)) == (
                frame.arbitration_id,
                frame.is_extended_id,
                frame.dlc,
                bytes(frame.data),
            )
            assert got.timestamp > 0
        assert server.stats.frames_in == len(sent)
        assert server.stats.malformed == 0
    finally:
        bus.shutdown()


def test_two_clients_see_each_others_frames_not_their_own(
    server: SocketcandThread, received: queue.Queue[can.Message]
) -> None:
    a, b = open_client(server.port), open_client(server.port)
    try:
        assert server.wait_for_clients(2, TIMEOUT_S)
        a.send(can.Message(arbitration_id=0x0A1, data=b"\x01", is_extended_id=False))
        assert recv(b).arbitration_id == 0x0A1
        b.send(can.Message(arbitration_id=0x0B2, data=b"\x02", is_extended_id=False))
        assert recv(a).arbitration_id == 0x0B2
        # both reached the bench, and nobody got an echo of its own frame
        assert {received.get(timeout=TIMEOUT_S).arbitration_id for _ in range(2)} == {0x0A1, 0x0B2}
        assert a.recv(0.1) is None and b.recv(0.1) is None
    finally:
        a.shutdown()
        b.shutdown()


def test_a_client_that_disconnects_can_come_back(server: SocketcandThread, received: queue.Queue[can.Message]) -> None:
    for round_ in range(3):
        bus = open_client(server.port)
        try:
            assert server.wait_for_clients(1, TIMEOUT_S)
            server.broadcast(can.Message(arbitration_id=0x300 + round_, is_extended_id=False))
            assert recv(bus).arbitration_id == 0x300 + round_
            bus.send(can.Message(arbitration_id=0x400 + round_, is_extended_id=False))
            assert received.get(timeout=TIMEOUT_S).arbitration_id == 0x400 + round_
        finally:
            bus.shutdown()
        wait_until(lambda: server.server.connections == 0, "the server to see the disconnect")
    assert server.clients == 0
    assert server.stats.connections == 3


def _read_until(sock: socket.socket, token: bytes) -> bytes:
    data = b""
    while token not in data:
        chunk = sock.recv(4096)
        assert chunk, f"connection closed before {token!r}; got {data!r}"
        data += chunk
    return data


def test_garbage_is_counted_and_the_server_keeps_going(
    server: SocketcandThread, received: queue.Queue[can.Message]
) -> None:
    with socket.create_connection(("127.0.0.1", server.port), timeout=TIMEOUT_S) as raw:
        assert _read_until(raw, b"< hi >") == b"< hi >"
        raw.sendall(b"GET / HTTP/1.1\r\n\r\n")
        assert b"< error " in _read_until(raw, b">")
        raw.sendall(b"< open can0 >")
        assert _read_until(raw, b"< ok >").endswith(b"< ok >")
        raw.sendall(b"< rawmode >")
        _read_until(raw, b"< ok >")
        raw.sendall(b"< send 123 2 zz >")
        assert b"syntax error in send" in _read_until(raw, b">")
        # the same connection still works: a good frame reaches the bench
        raw.sendall(b"< send 123 1 7f >")
        frame = received.get(timeout=TIMEOUT_S)
        assert (frame.arbitration_id, bytes(frame.data)) == (0x123, b"\x7f")
        assert server.stats.malformed == 2
        # and so does a python-can client beside it, which sees the raw client's frames
        bus = open_client(server.port)
        try:
            assert server.wait_for_clients(2, TIMEOUT_S)
            raw.sendall(b"< send 0AB 0 >")
            assert recv(bus).arbitration_id == 0x0AB
            server.broadcast(can.Message(arbitration_id=0x5, data=b"\x01\x02", is_extended_id=False, timestamp=3.5))
            assert b"< frame 005 3.500000 0102 >" in _read_until(raw, b"0102 >")
        finally:
            bus.shutdown()


def test_wrong_channel_is_refused(server: SocketcandThread) -> None:
    with pytest.raises(can.CanError, match="could not open bus"):
        open_client(server.port, channel="can1")
    bus = open_client(server.port)  # the server is still fine
    bus.shutdown()


def test_bcmmode_stops_frames(server: SocketcandThread) -> None:
    with socket.create_connection(("127.0.0.1", server.port), timeout=TIMEOUT_S) as raw:
        _read_until(raw, b"< hi >")
        raw.sendall(b"< open can0 >")
        _read_until(raw, b"< ok >")
        raw.sendall(b"< rawmode >")
        _read_until(raw, b"< ok >")
        raw.sendall(b"< echo >")  # proof we read "< ok >": receiving starts now
        _read_until(raw, b"< echo >")
        wait_until(lambda: server.clients == 1, "the raw client to receive")
        raw.sendall(b"< bcmmode >")
        _read_until(raw, b"< ok >")
        wait_until(lambda: server.clients == 0, "the client to leave raw mode")


def test_a_client_that_does_not_read_is_skipped_not_waited_for(received: queue.Queue[can.Message]) -> None:
    handle = run_in_thread(port=0, on_frame=received.put, max_buffered_bytes=4096)
    stalled = socket.socket()
    try:
        stalled.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        stalled.connect(("127.0.0.1", handle.port))
        stalled.sendall(b"< open can0 >< rawmode >")
        assert handle.wait_for_clients(1, TIMEOUT_S)
        frame = can.Message(arbitration_id=0x123, data=bytes(8), is_extended_id=False)
        deadline = time.monotonic() + TIMEOUT_S
        while handle.stats.dropped == 0:
            assert time.monotonic() < deadline, "a client that never reads was never skipped"
            for _ in range(1000):
                handle.broadcast(frame)
            time.sleep(0.001)
        bus = open_client(handle.port)
        try:
            assert handle.wait_for_clients(2, TIMEOUT_S)
            handle.broadcast(can.Message(arbitration_id=0x456, is_extended_id=False))
            assert recv(bus).arbitration_id == 0x456
        finally:
            bus.shutdown()
        # stop() does not wait forever for a client that never drains: it aborts it
        handle.stop()
        assert handle.server.connections == 0
    finally:
        handle.stop()
        stalled.close()


def test_stop_is_clean_and_frees_the_port(received: queue.Queue[can.Message]) -> None:
    before = set(threading.enumerate())
    handle = run_in_thread(port=0, on_frame=received.put)
    port = handle.port
    bus = open_client(port)
    try:
        assert handle.wait_for_clients(1, TIMEOUT_S)
        handle.stop()
        handle.stop()  # idempotent
        handle.broadcast(can.Message(arbitration_id=1, is_extended_id=False))  # ignored after stop
        assert not any(t.name.startswith("socketcand") for t in threading.enumerate() if t not in before)
        with pytest.raises(OSError):
            socket.create_connection(("127.0.0.1", port), timeout=TIMEOUT_S).close()
    finally:
        bus.shutdown()


def test_busy_port_is_reported(server: SocketcandThread) -> None:
    with pytest.raises(OSError, match=f"127.0.0.1:{server.port}"):
        run_in_thread(port=server.port)


async def test_async_server_with_broadcast_from_another_thread() -> None:
    got: list[can.Message] = []
    async with SocketcandServer(port=0, on_frame=got.append, clock=lambda: 42.0) as srv:
        bus = await asyncio.to_thread(open_client, srv.port)
        try:
            assert await srv.wait_for_clients(1, TIMEOUT_S)
            # the real-time bench calls broadcast from its own thread
            sender = threading.Thread(
                target=srv.broadcast, args=(can.Message(arbitration_id=0x77, data=b"\x07", is_extended_id=False),)
            )
            sender.start()
            sender.join(TIMEOUT_S)
            frame = await asyncio.to_thread(recv, bus)
            assert (frame.arbitration_id, bytes(frame.data), frame.timestamp) == (0x77, b"\x07", 42.0)
            await asyncio.to_thread(bus.send, can.Message(arbitration_id=0x78, is_extended_id=False))
            deadline = time.monotonic() + TIMEOUT_S
            while not got:
                assert time.monotonic() < deadline
                await asyncio.sleep(0.005)
            assert (got[0].arbitration_id, got[0].timestamp) == (0x78, 42.0)
        finally:
            bus.shutdown()
    assert srv.connections == 0
    assert asyncio.all_tasks() == {asyncio.current_task()}


async def test_stop_closes_connected_clients() -> None:
    srv = SocketcandServer(port=0)
    await srv.start()
    reader, writer = await asyncio.open_connection("127.0.0.1", srv.port)
    assert await reader.readexactly(6) == b"< hi >"
    await asyncio.wait_for(srv.stop(), TIMEOUT_S)
    assert await asyncio.wait_for(reader.read(), TIMEOUT_S) == b""  # EOF
    writer.close()
    assert srv.connections == 0


def test_bad_arguments_are_named() -> None:
    with pytest.raises(ValueError, match="channel"):
        SocketcandServer(channel="can 0")
    with pytest.raises(ValueError, match="port"):
        SocketcandServer(port=70000)
    with pytest.raises(RuntimeError, match="not started"):
        SocketcandServer().broadcast(can.Message())


_CLIENT_SCRIPT = """
import sys, can
bus = can.Bus(interface="socketcand", host="127.0.0.1", port=int(sys.argv[1]), channel="can0")
bus.send(can.Message(arbitration_id=0x321, data=b"\\x0a\\x0b", is_extended_id=False))
msg = bus.recv(10.0)
print(f"{msg.arbitration_id:X} {bytes(msg.data).hex()}" if msg else "none", flush=True)
bus.shutdown()
"""


def test_python_can_client_in_another_process(server: SocketcandThread, received: queue.Queue[can.Message]) -> None:
    import subprocess
    import sys

    proc = subprocess.Popen([sys.executable, "-c", _CLIENT_SCRIPT, str(server.port)], stdout=subprocess.PIPE, text=True)
    try:
        frame = received.get(timeout=TIMEOUT_S * 3)  # its send proves it has read "< ok >"
        assert (frame.arbitration_id, bytes(frame.data)) == (0x321, b"\x0a\x0b")
        server.broadcast(can.Message(arbitration_id=0x654, data=b"\x01", is_extended_id=False))
        out, _ = proc.communicate(timeout=TIMEOUT_S * 3)
    finally:
        proc.kill()
        proc.wait()
    assert out.strip() == "654 01"


def test_a_stalled_server_loop_drops_broadcasts_instead_of_queueing_them_forever() -> None:
    handle = run_in_thread(port=0, max_pending_frames=10)
    release = threading.Event()
    try:
        # Stall the server's loop: the bench's clock thread must not wait for it.
        handle._loop.call_soon_threadsafe(release.wait, TIMEOUT_S)
        time.sleep(0.05)
        frame = can.Message(arbitration_id=0x123, data=bytes(8), is_extended_id=False)
        for _ in range(100):
            handle.broadcast(frame)
        assert handle.stats.dropped >= 90
        assert len(handle.server._pending) <= 10
    finally:
        release.set()
        handle.stop()
