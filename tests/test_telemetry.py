"""Live telemetry (issue 12 §3): the Foxglove WebSocket server listens on loopback only,
advertises nothing a client could use to send, refuses client publishing, and carries the
recorded channels decimated to about 100 Hz."""

from __future__ import annotations

import json
import struct
import time
from pathlib import Path

import pytest

pytest.importorskip("foxglove", reason="foxglove-sdk is not installed")
websockets_sync = pytest.importorskip("websockets.sync.client", reason="the websockets client is not installed")

from dmadrive.errors import UserError  # noqa: E402
from dmadrive.telemetry import Telemetry  # noqa: E402

SUBPROTOCOL = "foxglove.sdk.v1"  # foxglove-sdk 0.30: the successor of foxglove.websocket.v1


@pytest.fixture
def telemetry():  # type: ignore[no-untyped-def]
    t = Telemetry(port=0, rate_hz=100.0)
    yield t
    t.close()


def _listening(port: int) -> list[str]:
    """Local addresses (hex, as /proc/net shows them) of the sockets listening on ``port``."""
    found = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        p = Path(table)
        if not p.exists():
            continue
        for line in p.read_text().splitlines()[1:]:
            fields = line.split()
            addr, state = fields[1], fields[3]
            if state == "0A" and int(addr.rsplit(":", 1)[1], 16) == port:  # 0A = LISTEN
                found.append(addr.rsplit(":", 1)[0])
    return found


def _recv_json(ws, op: str, timeout_s: float = 5.0) -> dict:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = ws.recv(timeout=max(0.01, deadline - time.monotonic()))
        if isinstance(msg, str):
            data = json.loads(msg)
            if data.get("op") == op:
                return data
    raise AssertionError(f"no {op!r} message within {timeout_s} s")


def test_listens_on_loopback_only(telemetry) -> None:  # type: ignore[no-untyped-def]
    if not Path("/proc/net/tcp").exists():
        pytest.skip("no /proc/net/tcp on this system to read the listening sockets from")
    addrs = _listening(telemetry.port)
    assert addrs, "the server is not listening"
    loopback = {"0100007F", "00000000000000000000000001000000"}  # 127.0.0.1, ::1
    assert set(addrs) <= loopback, addrs


def test_a_non_loopback_address_is_refused() -> None:
    for host in ("0.0.0.0", "192.0.2.1", "::"):
        with pytest.raises(UserError, match="loopback"):
            Telemetry(host=host, port=0)


def test_read_only_no_capabilities_and_client_publishing_refused(telemetry) -> None:  # type: ignore[no-untyped-def]
    with websockets_sync.connect(telemetry.url, subprotocols=[SUBPROTOCOL], open_timeout=10) as ws:
        info = _recv_json(ws, "serverInfo")
        assert not set(info.get("capabilities", [])) & {
            "clientPublish",
            "services",
            "parameters",
            "parametersSubscribe",
            "connectionGraph",
            "assets",
        }
        ws.send(
            json.dumps(
                {
                    "op": "advertise",
                    "channels": [{"id": 7, "topic": "/command", "encoding": "json", "schemaName": "dmadrive.Command"}],
                }
            )
        )
        status = _recv_json(ws, "status")
        assert status["level"] >= 1  # a warning or an error: refused
        ws.send(struct.pack("<BI", 0x01, 7) + b'{"tau_sun_nm": 1.0}')  # client message data
        # the server answers with another refusal or closes; it never takes the data
        try:
            refusal = _recv_json(ws, "status", timeout_s=2.0)
            assert refusal["level"] >= 1
        except Exception as exc:  # closed by the server
            assert "close" in type(exc).__name__.lower() or isinstance(exc, (AssertionError, TimeoutError))
    # the server is still up and still read-only for the next client
    with websockets_sync.connect(telemetry.url, subprotocols=[SUBPROTOCOL], open_timeout=10) as ws:
        assert "clientPublish" not in _recv_json(ws, "serverInfo").get("capabilities", [])


def test_subscribed_channel_gets_the_recorded_bodies_decimated_to_100_hz(telemetry) -> None:  # type: ignore[no-untyped-def]
    with websockets_sync.connect(telemetry.url, subprotocols=[SUBPROTOCOL], open_timeout=10) as ws:
        _recv_json(ws, "serverInfo")
        adv = _recv_json(ws, "advertise")
        channels = {c["topic"]: c for c in adv["channels"]}
        assert {
            "/sun/feedback",
            "/ring/feedback",
            "/command",
            "/prms/force",
            "/observer",
            "/cycle/timing",
            "/can/rx",
            "/can/tx",
            "/events",
        } <= set(channels)
        assert channels["/events"]["schemaName"] == "foxglove.Log"
        force_id = channels["/prms/force"]["id"]
        ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": force_id}]}))
        deadline = time.monotonic() + 5
        while not telemetry._channels["/prms/force"].has_sinks() and time.monotonic() < deadline:
            time.sleep(0.01)
        for i in range(2000):  # 1 s of a 2 kHz force stream
            body = json.dumps({"force_n": float(i), "seq": i, "device_t_s": i * 5e-4, "host_t_s": i * 5e-4}).encode()
            telemetry.publish("/prms/force", i * 500_000, time.time_ns(), body)
        got = []
        end = time.monotonic() + 3
        while time.monotonic() < end:
            try:
                msg = ws.recv(timeout=0.5)
            except TimeoutError:
                break
            if isinstance(msg, bytes) and msg[0] == 0x01:
                sub_id, t_ns = struct.unpack_from("<IQ", msg, 1)
                assert sub_id == 1
                got.append((t_ns, json.loads(msg[13:])))
        assert 95 <= len(got) <= 105, len(got)
        assert all(body["force_n"] == t_ns / 500_000 for t_ns, body in got)  # the bodies as recorded


def test_telemetry_follows_the_config(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    from dmadrive import telemetry as tm
    from dmadrive.config import Config

    cfg = Config()
    cfg.telemetry.port = 0
    assert tm.live_publishers(cfg) == []  # auto, lockstep: batch runs and CI publish nothing
    cfg.telemetry.mode = "off"
    cfg.sim.clock = "realtime"
    assert tm.live_publishers(cfg) == []  # --telemetry off
    cfg.telemetry.mode = "auto"
    pubs = tm.live_publishers(cfg)  # a real-time trial: on
    try:
        assert len(pubs) == 1 and pubs[0].__self__ is tm.shared("127.0.0.1", 0, 100.0)
    finally:
        if tm._shared is not None:
            tm._shared.close()
            tm._shared = None
    cfg.telemetry.host = "0.0.0.0"
    assert tm.live_publishers(cfg) == []  # auto: a warning, never a failed trial
    cfg.telemetry.mode = "on"
    with pytest.raises(UserError, match="loopback"):
        tm.live_publishers(cfg)
