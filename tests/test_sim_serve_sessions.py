"""The README's ``sim serve`` workflow as a lab runs it: the server in one process, the
host in another over python-can's stock socketcand client (read from the host's event
loop, ``dmadrive/socketcand_bus.py``) and a pyserial ``socket://`` URL, default thresholds;
two trials in a row on one server at 5 ms and at 1 ms (it resets its bench between hosts),
a host that expects another bench refused with the reason, and SIGTERM mid-trial seen on
the wire by a third client: zero torque, then DISABLE to both controllers.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from dmadrive import protocol
from dmadrive.config import Config
from dmadrive.model import Mode
from sim_backend.serve import bench_mismatch
from sim_backend.serve_process import ServeProcess
from sim_backend.socketcand import BenchQuery, Malformed, Reply, SocketcandSession

START_ANGLE_RAD = -0.3  # a shorter approach than the default, as in test_backends
PERIOD_MS = 5  # the refusal and SIGTERM cases; two trials in a row run at 5 ms and at 1 ms


# --------------------------------------------------------------------------- sans-IO


def test_the_session_passes_a_bench_query_on_before_open() -> None:
    s = SocketcandSession("can0")
    events = s.receive(b"< dmadrive_bench mode=dma period_ms=1.0 start_angle_rad=-0.6 >", 0.0)
    assert events == [BenchQuery({"mode": "dma", "period_ms": "1.0", "start_angle_rad": "-0.6"})]
    bad = SocketcandSession("can0").receive(b"< dmadrive_bench mode >", 0.0)
    assert isinstance(bad[0], Malformed) and isinstance(bad[1], Reply)


def test_bench_mismatch_names_each_difference() -> None:
    cfg = Config()
    cfg.experiment.period_ms = 5.0
    assert bench_mismatch(cfg, Mode.SDA_SUN, {"mode": "sda-sun", "period_ms": "5.0", "start_angle_rad": "-0.6"}) is None
    why = bench_mismatch(cfg, Mode.SDA_SUN, {"mode": "dma", "period_ms": "1", "start_angle_rad": "-0.3"})
    assert why is not None
    assert "mode dma (served: sda-sun)" in why and "period_ms 1 ms (served: 5 ms)" in why
    assert "start_angle_rad -0.3 rad (served: -0.6 rad)" in why


# --------------------------------------------------------------------------- processes


class Listener:
    """A third client on the served bus that records every frame with its arrival time."""

    def __init__(self, port: int) -> None:
        self.bus = can.Bus(interface="socketcand", host="127.0.0.1", port=port, channel="can0")
        self.frames: list[tuple[float, can.Message]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            m = self.bus.recv(0.1)
            if m is not None:
                self.frames.append((time.monotonic(), m))

    def decoded_since(self, t0: float) -> list[object]:
        out = []
        for t, m in list(self.frames):
            if t < t0:
                continue
            try:
                out.append(protocol.decode(m))
            except protocol.DecodeError:
                pass
        return out

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.bus.shutdown()


def start_server(d: Path, period_ms: float) -> Iterator[dict[str, object]]:
    """``dmadrive sim serve`` at ``period_ms`` in its own process, its stdout in a file (the
    ready line, then one latency line per session) and the host's config beside it."""
    (d / "bench.toml").write_text(f"[bench]\nstart_angle_rad = {START_ANGLE_RAD}\n")
    try:
        server = ServeProcess(d / "serve.out", period_ms=period_ms, mode="sda-sun", config=d / "bench.toml")
    except RuntimeError as exc:
        pytest.fail(str(exc))
    info = server.info
    # The host's config, as the README writes it: the served bus and PRMS port, hardware.
    (d / "host.toml").write_text(
        f'[bench]\nstart_angle_rad = {START_ANGLE_RAD}\n[backend]\nkind = "hardware"\n'
        f'[can]\ninterface = "socketcand"\nchannel = "can0"\n'
        f'options = {{host = "127.0.0.1", port = {info["can_port"]}}}\n'
        f'[prms]\nurl = "{info["prms_url"]}"\n'
    )
    listener = Listener(server.can_port)
    try:
        yield {**info, "host_toml": d / "host.toml", "dir": d, "listener": listener, "server": server}
    finally:
        listener.close()
        rc = server.stop()
        assert rc == 0, server.stderr() or rc


def sessions(served: dict[str, object]) -> list[dict[str, object]]:
    """The server's latency line of each session so far (see sim_backend/serve_latency.py)."""
    server = served["server"]
    assert isinstance(server, ServeProcess)
    return server.sessions()


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, object]]:
    yield from start_server(tmp_path_factory.mktemp("serve"), PERIOD_MS)


@pytest.fixture(scope="module")
def served_1ms(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, object]]:
    yield from start_server(tmp_path_factory.mktemp("serve1ms"), 1)


def host_run(served: dict[str, object], *argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "dmadrive",
            "run",
            *argv,
            "--config",
            str(served["host_toml"]),
            "--yes",
            "--out",
            str(Path(str(served["dir"])) / "runs"),
            "--no-plots",
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_a_host_that_expects_another_bench_is_refused_with_the_reason(served: dict[str, object]) -> None:
    out = host_run(served, "dma", "--period-ms", str(PERIOD_MS))
    assert out.returncode == 2, out.stderr
    err = json.loads(out.stdout)
    assert "refuses this trial" in err["error"] and "mode dma (served: sda-sun)" in err["error"]
    out = host_run(served, "sda-sun", "--period-ms", "1")
    assert out.returncode == 2 and "period_ms 1 ms (served: 5 ms)" in json.loads(out.stdout)["error"]


def two_trials_in_a_row(served: dict[str, object], period_ms: float) -> None:
    before = len(sessions(served))
    results = []
    for _ in range(2):
        out = host_run(served, "sda-sun", "--period-ms", str(period_ms))
        data = json.loads(out.stdout)
        assert out.returncode == (0 if data.get("status") == "completed" else 1), out.stderr
        results.append(data["trials"][0])
    # the server's view of each trial: how late the COMMANDs reached its controllers
    deadline = time.monotonic() + 10
    while len(sessions(served)) < before + 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    latency = sessions(served)[before:]
    for i, r in enumerate(results):
        # The second trial starts from the start angle again (the server reset its plant):
        # it approaches at the planned 0.4 m/s and its peak matches the passive model.
        # shown when the test fails: a stalled machine shows as missed cycles, a slow
        # transport as late COMMANDs at the bench
        lat = latency[i] if i < len(latency) else {}
        print(
            f"T = {period_ms} ms, trial {r['status']} ({r['reason']}): v_c {r['contact_speed_m_s']} m/s, "
            f"peak {r['peak_force_n']} N, model {r['model_peak_force_n']} N, missed {r['missed_cycles']} of "
            f"{r['cycles']} cycles; at the bench {lat.get('late')} of {lat.get('cycles')} COMMANDs late, "
            f"SYNC->COMMAND p50 {lat.get('p50_ms')} p99 {lat.get('p99_ms')} max {lat.get('max_ms')} ms"
        )
    for r in results:
        assert r["status"] == "completed", r["reason"]
        # a trial can complete without a contact speed (cycles missed around the contact)
        assert r["contact_speed_m_s"] is not None, f"no contact speed: {r['missed_cycles']} cycles missed"
        assert 0.3 < r["contact_speed_m_s"] <= 0.43
        assert abs(r["peak_force_n"] - r["model_peak_force_n"]) <= 0.10 * r["model_peak_force_n"]


def test_two_trials_in_a_row_on_one_server_both_complete(served: dict[str, object]) -> None:
    two_trials_in_a_row(served, PERIOD_MS)


def test_two_trials_in_a_row_on_one_server_at_1_ms_both_complete(served_1ms: dict[str, object]) -> None:
    # The case, with the default thresholds (watchdog 20 ms, the firmware's rule
    # that a COMMAND must carry the latest SYNC's counter). Real time on a shared machine:
    # when it fails, the printed latencies say whether the transport or the host was late.
    two_trials_in_a_row(served_1ms, 1)


def test_sigterm_mid_trial_sends_zero_torque_then_disable_on_the_wire(served: dict[str, object]) -> None:
    listener = served["listener"]
    assert isinstance(listener, Listener)
    out_dir = Path(str(served["dir"])) / "sigterm"
    t0 = time.monotonic()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "dmadrive",
            "run",
            "sda-sun",
            "--period-ms",
            str(PERIOD_MS),
            "--config",
            str(served["host_toml"]),
            "--yes",
            "--out",
            str(out_dir),
            "--no-plots",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        # Wait for the approach: COMMANDs with torque on the wire.
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            moving = [c for c in listener.decoded_since(t0) if isinstance(c, protocol.Command) and c.tau_sun_nm != 0]
            if len(moving) > 20:
                break
            time.sleep(0.02)
        else:
            pytest.fail("the trial never started its approach")
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 143, err
    time.sleep(0.3)  # the listener's last frames
    seen = listener.decoded_since(t0)
    commands = [i for i, m in enumerate(seen) if isinstance(m, protocol.Command)]
    last = seen[commands[-1]]
    assert isinstance(last, protocol.Command) and (last.tau_sun_nm, last.tau_ring_nm) == (0.0, 0.0)
    disabled = {
        m.node_id
        for m in seen[commands[-1] :]
        if isinstance(m, protocol.StateRequest) and m.request is protocol.StateRequestKind.DISABLE
    }
    assert {1, 2} <= disabled
    (trial,) = out_dir.glob("*/*/status.json")
    status = json.loads(trial.read_text())
    assert (status["status"], status["reason"]) == ("aborted", "terminated")
    assert f"run folder: {trial.parent.parent}" in err


def test_the_bench_is_fresh_after_the_host_that_drove_it_leaves(served: dict[str, object]) -> None:
    # A host enables the sun controller and sends no COMMAND: its firmware watchdog faults
    # it. Left as it was, the next host would find it in FAULT (and the link wherever the
    # last trial left it); the server resets its bench when that host leaves instead.
    listener = served["listener"]
    assert isinstance(listener, Listener)

    def sun_beats(since: float) -> list[protocol.Heartbeat]:
        return [m for m in listener.decoded_since(since) if isinstance(m, protocol.Heartbeat) and m.node_id == 1]

    host = can.Bus(interface="socketcand", host="127.0.0.1", port=int(served["can_port"]), channel="can0")
    try:
        t0 = time.monotonic()
        while time.monotonic() < t0 + 10 and not any(b.faults & protocol.Fault.WATCHDOG for b in sun_beats(t0)):
            host.send(protocol.encode(protocol.StateRequest(1, protocol.StateRequestKind.ENABLE)))
            time.sleep(0.25)
        assert any(b.faults & protocol.Fault.WATCHDOG for b in sun_beats(t0)), "the watchdog never tripped"
    finally:
        host.shutdown()
    t_left = time.monotonic()
    time.sleep(1.0)
    beats = sun_beats(t_left + 0.3)
    assert beats, "no heartbeat after the host left"
    assert {b.state for b in beats} <= {protocol.ControllerState.BOOT, protocol.ControllerState.IDLE}
    assert not any(b.faults for b in beats)
