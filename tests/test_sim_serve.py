"""``dmadrive sim serve`` as its own process, reached from other processes with python-can's
stock socketcand client (``dmadrive bus scan``) and a pyserial socket:// URL (``dmadrive prms
stream``); clean shutdown on SIGTERM; a client that leaves and comes back."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from dmadrive import protocol
from sim_backend.serve_process import ServeProcess


@pytest.fixture(params=["realtime", "lockstep"])
def served(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[dict[str, object]]:
    with ServeProcess(tmp_path / "serve.out", clock=request.param) as server:
        yield server.info
    assert server.proc.returncode == 0, server.stderr() or server.proc.returncode


def dmadrive(*args: str, timeout_s: float = 60) -> dict:  # type: ignore[type-arg]
    out = subprocess.run([sys.executable, "-m", "dmadrive", *args], capture_output=True, text=True, timeout=timeout_s)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def test_bus_scan_from_another_process_finds_sun_and_ring(served: dict[str, object]) -> None:
    res = dmadrive(
        "bus",
        "scan",
        "--interface",
        "socketcand",
        "--host",
        "127.0.0.1",
        "--port",
        str(served["can_port"]),
        "--channel",
        "can0",
        "--listen",
        "1.0",
        "--json",
    )
    roles = {c["role"]: c for c in res["controllers"]}
    assert set(roles) == {"sun", "ring"}
    assert roles["sun"]["protocol_version"] == protocol.PROTOCOL_VERSION


def test_prms_stream_from_another_process(served: dict[str, object]) -> None:
    # Without a host commanding cycles, lockstep serve ticks once per period of wall time.
    res = dmadrive("prms", "stream", "--port", str(served["prms_url"]), "--duration", "1", "--json")
    # 2000 samples a second of bench time; a starved bench's clock slips rather than lose
    # samples, so on a loaded machine there are fewer, but none lost.
    assert res["samples"] > 500
    assert res["rate_hz"] == pytest.approx(2000, rel=0.01)  # device timestamps
    assert res["crc_errors"] == 0 and res["lost"] == 0


def test_a_client_that_leaves_and_comes_back_is_served_again(served: dict[str, object]) -> None:
    for _ in range(2):
        bus = can.Bus(interface="socketcand", host="127.0.0.1", port=int(served["can_port"]), channel="can0")
        try:
            seen = set()
            deadline = time.monotonic() + 5
            while time.monotonic() < deadline and not {0x51, 0x52} <= seen:
                m = bus.recv(0.2)
                if m is not None:
                    seen.add(m.arbitration_id)
            assert {
                protocol.frame_id(protocol.FunctionCode.HEARTBEAT, 1),
                protocol.frame_id(protocol.FunctionCode.HEARTBEAT, 2),
            } <= seen
        finally:
            bus.shutdown()


def test_serve_refuses_a_bad_clock() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "dmadrive", "sim", "serve", "--clock", "warp"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert out.returncode == 2
    assert "--clock" in out.stderr


@pytest.mark.skipif(not hasattr(os, "sched_getscheduler"), reason="no scheduling policies on this platform")
def test_a_real_time_server_runs_its_threads_under_the_scheduling_it_reports(tmp_path: Path) -> None:
    with ServeProcess(tmp_path / "serve.out", clock="realtime") as server:
        policies = []
        for tid in os.listdir(f"/proc/{server.proc.pid}/task"):
            try:
                policies.append(os.sched_getscheduler(int(tid)))
            except OSError:  # a thread that ended meanwhile
                pass
    assert server.proc.returncode == 0, server.stderr()
    scheduling = str(server.info["scheduling"])
    print(scheduling, policies)
    if scheduling.startswith("running SCHED_FIFO"):
        # the loop (socketcand forwarding, PRMS bytes) and the bench's clock; threads that
        # hold no interpreter (a numeric library's pool, started at import) may not be
        assert policies.count(os.SCHED_FIFO) >= 2
    else:  # not granted here: it says why, and nothing runs real-time
        assert "SCHED_FIFO" in scheduling and os.SCHED_FIFO not in policies
