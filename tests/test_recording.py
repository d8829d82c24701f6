"""A trial's recording read back by the stock tools: trial.mcap by the ``mcap`` reader,
can.log by python-can's LogReader and can-utils' log2asc; the recorder's promises (flushed
by time, a full queue counted, nothing invalid in the JSON); a run killed with SIGKILL keeps
its data up to the last flush and ``dmadrive runs recover`` makes it whole."""

from __future__ import annotations

import asyncio
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import can
import numpy as np
import pytest
from mcap.reader import make_reader

import dmadrive
from dmadrive.channels import CHANNELS
from dmadrive.config import Config
from dmadrive.experiments import TrialSpec, run_trial
from dmadrive.mcap_log import read_mcap
from dmadrive.model import Mode
from dmadrive.prms import PrmsSample
from dmadrive.record import load_run, read_csv
from dmadrive.recording import TrialRecorder

SYNC_ID, COMMAND_ID = 0x010, 0x020
ROOT = Path(__file__).resolve().parents[1]


def fast_config() -> Config:
    cfg = Config()
    cfg.bench.start_angle_rad = -0.35
    cfg.experiment.record_after_contact_s = 0.1
    cfg.sim.faults.can_error_frame_every = 400  # error frames on the bus: they belong in the logs
    return cfg


@pytest.fixture(scope="module")
def trial(tmp_path_factory: pytest.TempPathFactory) -> tuple[object, Path]:
    out = tmp_path_factory.mktemp("rec")
    res = asyncio.run(run_trial(fast_config(), TrialSpec(Mode.SDA_SUN, None, 0.001), out))
    assert res.status == "completed", res.reason
    return res, Path(res.run_dir)


def _messages(path: Path) -> list[tuple[str, object]]:
    with open(path, "rb") as f:
        reader = make_reader(f)
        return [(channel.topic, message) for _, channel, message in reader.iter_messages(log_time_order=False)]


def test_mcap_opens_in_the_stock_reader_with_every_channel_and_the_right_counts(trial) -> None:  # type: ignore[no-untyped-def]
    res, run = trial
    with open(run / "trial.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        topics = {c.topic: c for c in summary.channels.values()}
        assert set(topics) == set(CHANNELS)
        for c in topics.values():
            schema = summary.schemas[c.schema_id]
            assert schema.encoding == "jsonschema" and c.message_encoding == "json"
            assert json.loads(schema.data)["type"] == "object"
        assert summary.schemas[topics["/events"].schema_id].name == "foxglove.Log"
        stats_counts = {summary.channels[cid].topic: n for cid, n in summary.statistics.channel_message_counts.items()}
    msgs = _messages(run / "trial.mcap")
    counts: dict[str, int] = {}
    for topic, _ in msgs:
        counts[topic] = counts.get(topic, 0) + 1
    assert counts == {t: n for t, n in stats_counts.items() if n}
    # one message per cycle on the cycle channels (no frame was lost in this trial)
    for topic in ("/sun/feedback", "/ring/feedback", "/observer", "/cycle/timing", "/command"):
        assert counts[topic] == res.cycles, topic
    assert counts["/prms/force"] == len(read_csv(run / "force.csv")["force_n"])
    # both directions of the bus
    rx = [json.loads(m.data) for t, m in msgs if t == "/can/rx"]
    tx = [json.loads(m.data) for t, m in msgs if t == "/can/tx"]
    assert sum(f["id"] == SYNC_ID and not f["error"] for f in rx) >= res.cycles
    assert sum(f["id"] == COMMAND_ID for f in tx) >= res.cycles
    assert not any(f["id"] == SYNC_ID for f in tx)
    assert any(f["error"] for f in rx)
    assert counts["/events"] >= 2  # contact and detection at least


def test_log_time_is_device_time_and_publish_time_host_wall_clock(trial) -> None:  # type: ignore[no-untyped-def]
    _, run = trial
    status = json.loads((run / "status.json").read_text())
    t0 = status["started_at"]
    msgs = _messages(run / "trial.mcap")
    force = [(m, json.loads(m.data)) for t, m in msgs if t == "/prms/force"]
    for m, body in force[:50]:
        assert m.log_time == round(body["device_t_s"] * 1e9)  # the PRMS's own clock
    from datetime import datetime

    start_ns = datetime.fromisoformat(t0).timestamp() * 1e9
    pubs = np.array([m.publish_time for _, m in msgs], dtype=float)
    assert np.all(pubs >= start_ns - 1e9) and np.all(pubs <= time.time_ns())
    # the controllers' samples carry the cycle's SYNC instant (the bench clock)
    timing = [(m, json.loads(m.data)) for t, m in msgs if t == "/cycle/timing"]
    for m, body in timing[:50]:
        assert m.log_time == round(body["sync_s"] * 1e9)


def test_can_log_frame_for_frame_with_python_can(trial) -> None:  # type: ignore[no-untyped-def]
    _, run = trial
    logged = list(can.LogReader(str(run / "can.log")))
    recorded = [(t, json.loads(m.data)) for t, m in _messages(run / "trial.mcap") if t in ("/can/rx", "/can/tx")]
    assert len(logged) == len(recorded) > 0
    for frame, (_, body) in zip(logged, recorded, strict=True):
        if body["error"]:
            # python-can's reader keeps the error class in the id (it flags only bus errors)
            assert frame.is_extended_id and (frame.arbitration_id & 0x1FFFFFFF) == body["id"]
        else:
            assert frame.arbitration_id == body["id"]
        assert frame.data.hex() == body["data"]
    assert sum(1 for _, b in recorded if b["id"] == COMMAND_ID) > 0  # the host's own frames are in can.log


def test_can_log_reads_in_can_utils_log2asc(trial, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    log2asc = shutil.which("log2asc")
    if log2asc is None:
        print("log2asc not installed (apt-get install can-utils): skipped")
        pytest.skip("can-utils' log2asc is not installed (apt-get install -y can-utils)")
    _, run = trial
    asc = tmp_path / "out.asc"
    subprocess.run([log2asc, "-I", str(run / "can.log"), "-O", str(asc), "can0"], check=True, timeout=60)
    lines = asc.read_text().splitlines()
    data_lines = [ln for ln in lines if " Rx " in ln]
    error_lines = [ln for ln in lines if "ErrorFrame" in ln]
    frames = list(can.LogReader(str(run / "can.log")))
    errors = sum(1 for f in frames if f.is_extended_id and f.arbitration_id < 0x100)
    assert len(data_lines) + len(error_lines) == len(frames)
    assert len(error_lines) == errors > 0


def test_events_reach_events_jsonl_and_the_log_channel(trial) -> None:  # type: ignore[no-untyped-def]
    _, run = trial
    events = [json.loads(line) for line in (run / "events.jsonl").read_text().splitlines()]
    kinds = [e["kind"] for e in events]
    assert "contact" in kinds and "detection" in kinds
    assert "BusErrorEvent" in kinds  # each cycle's typed events too, not only the counts
    logs = [json.loads(m.data) for t, m in _messages(run / "trial.mcap") if t == "/events"]
    assert len(logs) == len(events)
    assert {log["level"] for log in logs if log["message"].startswith("BusErrorEvent")} == {3}  # WARNING


def test_load_run_gives_the_mcap_channels_as_arrays(trial) -> None:  # type: ignore[no-untyped-def]
    res, run = trial
    data = dmadrive.load_run(run)
    assert data["mcap"]["complete"] is True
    ch = data["channels"]
    cyc = load_run(run)["cycles"]
    np.testing.assert_array_equal(ch["/sun/feedback"]["velocity_rad_s"], cyc["sun_velocity_rad_s"])
    np.testing.assert_array_equal(ch["/observer"]["link_speed_rad_s"], cyc["link_speed_rad_s"])
    assert ch["/prms/force"]["force_n"].dtype == float
    assert len(ch["/cycle/timing"]["log_time_s"]) == res.cycles


# ------------------------------------------------------------------ the recorder alone


def _sample(i: int) -> PrmsSample:
    return PrmsSample(timestamp_us=1000 * i, seq=i, force_n=0.5 * i, raw=i, status=0)


def test_streams_are_flushed_by_time_without_new_rows(tmp_path: Path) -> None:
    rec = TrialRecorder(tmp_path)
    try:
        assert rec.wait_started(60)  # the promise is the running writer's (its start is off the trial's path)
        t0 = time.monotonic()
        rec.force(0.001, _sample(1))
        rec.event("phase", {"t_s": 0.001, "name": "approach"})
        seen_after = None
        while time.monotonic() - t0 < 1.0:  # nothing else comes: a stalled loop
            rows = read_csv(tmp_path / "force.csv").get("force_n", [])
            content = read_mcap(tmp_path / "trial.mcap")
            if len(rows) == 1 and (tmp_path / "events.jsonl").read_text() and len(content.messages) == 2:
                seen_after = time.monotonic() - t0
                break
            time.sleep(0.005)
        print(f"on disk {seen_after} s after the last row")
        assert seen_after is not None and seen_after <= 0.1
        assert not content.complete  # read while still being written: no summary, all data
    finally:
        rec.close()
    assert read_mcap(tmp_path / "trial.mcap").complete


def _stopped(rec: TrialRecorder) -> int:
    """The writer's pid, once it runs, stopped (SIGSTOP): a writer that takes nothing."""
    assert rec.wait_started(60) and rec.writer_pid is not None
    os.kill(rec.writer_pid, signal.SIGSTOP)
    return rec.writer_pid


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def _wait_gone(pid: int, timeout_s: float) -> float:
    """Seconds until ``pid`` is gone (at most ``timeout_s``)."""
    t0 = time.monotonic()
    while _alive(pid) and time.monotonic() - t0 < timeout_s:
        time.sleep(0.01)
    return time.monotonic() - t0


def test_a_full_pipe_is_counted_not_waited_for(tmp_path: Path) -> None:
    rec = TrialRecorder(tmp_path, queue_limit=2_000)  # not attached: a real-time producer
    pid = _stopped(rec)
    n = 60_000  # well over the pipe (1 MiB) and the backlog (2 000 records)
    try:
        slowest = 0.0
        for i in range(n):
            t0 = time.perf_counter()
            rec.force(i * 0.001, _sample(i))
            slowest = max(slowest, time.perf_counter() - t0)
    finally:
        os.kill(pid, signal.SIGCONT)
    print(f"slowest producer call {slowest * 1e3:.2f} ms; {rec.dropped} of {n} dropped")
    assert slowest < 0.5  # a blocking write would never return: the writer is stopped
    assert rec.dropped > 0
    stats = rec.close()
    assert stats["error"] is None
    assert stats["dropped"] == rec.dropped and stats["force"] + stats["dropped"] == n
    assert len(read_csv(tmp_path / "force.csv")["force_n"]) == stats["force"]
    events = [json.loads(line) for line in (tmp_path / "events.jsonl").read_text().splitlines()]
    assert events == [{"kind": "recording_queue_full", "dropped": stats["dropped"]}]


class _Link:
    """What :meth:`TrialRecorder.attach` reads of a :class:`CanLink`."""

    def __init__(self, stepped: bool) -> None:
        self.stepped = stepped

    def add_tap(self, tap: object) -> object:
        return lambda: None


def test_in_lockstep_a_full_pipe_is_waited_for_and_nothing_dropped(tmp_path: Path) -> None:
    rec = TrialRecorder(tmp_path, queue_limit=2_000)
    rec.attach(_Link(stepped=True))  # virtual time: no deadline to miss, so the cycle waits
    pid = _stopped(rec)
    resume = threading.Timer(0.5, os.kill, (pid, signal.SIGCONT))
    resume.start()
    n = 60_000
    t0 = time.perf_counter()
    for i in range(n):
        rec.force(i * 0.001, _sample(i))
    waited_s = time.perf_counter() - t0
    resume.join()
    stats = rec.close()
    print(f"{n} records in {waited_s:.2f} s with the writer stopped for the first 0.5 s; {stats}")
    assert waited_s >= 0.3 and stats["producer_waits"] > 0
    assert stats["dropped"] == 0 and stats["force"] == n and stats["error"] is None


def test_the_writer_is_another_process_deaf_to_the_trials_signals(tmp_path: Path) -> None:
    rec = TrialRecorder(tmp_path)
    assert rec.wait_started(60) and rec.writer_pid is not None
    pid = rec.writer_pid
    assert pid != os.getpid()
    rec.force(0.001, _sample(1))
    time.sleep(0.2)  # it has set itself up by now
    assert os.getsid(pid) != os.getsid(0)  # not in the trial's session: a Ctrl-C to the group passes it by
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        os.kill(pid, sig)
    rec.force(0.002, _sample(2))
    time.sleep(0.2)
    assert _alive(pid)  # still running
    stats = rec.close()
    assert stats["error"] is None and stats["force"] == 2
    assert _wait_gone(pid, 5.0) < 5.0
    assert read_mcap(tmp_path / "trial.mcap").complete


def test_a_writer_that_dies_is_said_and_counted_and_the_producer_goes_on(tmp_path: Path) -> None:
    rec = TrialRecorder(tmp_path)
    assert rec.wait_started(60) and rec.writer_pid is not None
    for i in range(100):
        rec.force(i * 0.001, _sample(i))
    time.sleep(0.3)  # sent and written
    os.kill(rec.writer_pid, signal.SIGKILL)
    _wait_gone(rec.writer_pid, 10.0)
    t0 = time.perf_counter()
    for i in range(100, 5_100):
        rec.force(i * 0.001, _sample(i))
        if i % 100 == 0:
            time.sleep(0.001)  # batches go out by time as well as by count
    assert time.perf_counter() - t0 < 5.0
    stats = rec.close()
    print(stats)
    assert (
        stats["error"] is not None and "writer process" in stats["error"] and "ended during the trial" in stats["error"]
    )
    assert stats["dropped"] >= 5_000  # every record after the death at least
    assert len(read_csv(tmp_path / "force.csv")["force_n"]) == 100  # what it wrote before stays


def test_a_writer_that_hangs_at_close_is_killed_and_said(tmp_path: Path) -> None:
    rec = TrialRecorder(tmp_path, close_timeout_s=1.0)
    rec.force(0.001, _sample(1))
    _stopped(rec)
    t0 = time.monotonic()
    stats = rec.close()
    took = time.monotonic() - t0
    print(f"close took {took:.2f} s: {stats['error']}")
    assert took < 10.0
    assert stats["error"] is not None and "did not finish within 1 s" in stats["error"]


_KILLED_PRODUCER = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    from dmadrive.prms import PrmsSample
    from dmadrive.recording import TrialRecorder

    if __name__ == "__main__":
        rec = TrialRecorder(Path(sys.argv[1]))
        assert rec.wait_started(60)
        n = int(sys.argv[2])
        for i in range(n):
            rec.force(i * 0.001, PrmsSample(timestamp_us=1000 * i, seq=i, force_n=0.5 * i, raw=i, status=0))
        time.sleep(0.2)  # the batch goes out by time (the backstop), the writer may still be at it
        print(rec.writer_pid, flush=True)
        time.sleep(60)
""")


def test_when_the_trials_process_is_killed_the_writer_writes_what_it_got_and_exits(tmp_path: Path) -> None:
    script = tmp_path / "producer.py"
    script.write_text(_KILLED_PRODUCER)
    folder = tmp_path / "run"
    folder.mkdir()
    n = 20_000
    proc = subprocess.Popen([sys.executable, str(script), str(folder), str(n)], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        writer_pid = int(proc.stdout.readline())
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(30)
        gone_after_s = _wait_gone(writer_pid, 5.0)
    finally:
        proc.kill()
        proc.wait()
    print(f"writer gone {gone_after_s:.2f} s after its trial's process")
    assert gone_after_s < 2.0  # EOF, flush, exit: it does not outlive its trial for long
    assert len(read_csv(folder / "force.csv")["force_n"]) == n  # all it received, written
    content = read_mcap(folder / "trial.mcap")
    assert not content.complete and len(content.messages) == n  # a killed trial's: recover makes it whole


def test_unmeasured_values_are_json_null_never_nan(tmp_path: Path) -> None:
    nan = math.nan
    fb = SimpleNamespace(cycle=3, position_rad=1.0, velocity_rad_s=nan, current_a=math.inf, status=0, received_s=nan)
    res = SimpleNamespace(
        cycle=3,
        sun=fb,
        ring=None,
        command=SimpleNamespace(cycle=2, tau_sun_nm=0.0, tau_ring_nm=0.0, sent_s=nan, sent=True),
        timing=SimpleNamespace(
            sync_s=nan, feedback_s=nan, command_s=nan, latency_s=nan, deadline_s=nan, returned_s=nan
        ),
        events=(),
    )
    meas = SimpleNamespace(position_rad=1.0, velocity_rad_s=0.0, current_a=0.0)
    rec = TrialRecorder(tmp_path)
    rec.cycle(res, meas, meas, (0.0, 0.0), 0.1, nan, nan)
    rec.close()

    def refuse(token: str) -> None:
        raise AssertionError(f"{token} in JSON")

    content = read_mcap(tmp_path / "trial.mcap")
    bodies = {content.channels[m.channel_id].topic: json.loads(m.data, parse_constant=refuse) for m in content.messages}
    assert bodies["/sun/feedback"]["velocity_rad_s"] is None and bodies["/sun/feedback"]["current_a"] is None
    assert "/ring/feedback" not in bodies  # a missing FEEDBACK is not invented
    assert bodies["/observer"]["link_speed_rad_s"] is None
    assert bodies["/cycle/timing"]["sync_s"] is None


# ------------------------------------------------------------------ SIGKILL mid-trial


_CHILD = textwrap.dedent("""
    import asyncio, sys
    from pathlib import Path
    from dmadrive.config import Config
    from dmadrive.experiments import TrialSpec, run_trial
    from dmadrive.model import Mode

    if __name__ == "__main__":
        cfg = Config()
        cfg.experiment.record_after_contact_s = 5.0  # a long trial: it is killed long before its end
        asyncio.run(run_trial(cfg, TrialSpec(Mode.SDA_SUN, None, 0.001), Path(sys.argv[1])))
""")


def test_sigkill_mid_trial_keeps_data_to_the_last_flush_and_recover_makes_it_whole(tmp_path: Path) -> None:
    script = tmp_path / "child.py"
    script.write_text(_CHILD)
    out = tmp_path / "runs"
    proc = subprocess.Popen([sys.executable, str(script), str(out)], cwd=tmp_path)
    try:
        deadline = time.monotonic() + 120
        mcap_path = None
        while time.monotonic() < deadline and proc.poll() is None:
            found = list(out.glob("*/trial.mcap"))
            if found and found[0].stat().st_size > 150_000:  # well into the approach
                mcap_path = found[0]
                break
            time.sleep(0.01)
        assert mcap_path is not None, "the child never got going"
        time.sleep(0.3)
        t_kill_ns = time.time_ns()
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait(timeout=30)
    run = mcap_path.parent
    before = read_mcap(mcap_path)
    assert not before.complete and before.messages
    lost_ms = (t_kill_ns - max(m.publish_time for m in before.messages)) / 1e6
    print(f"SIGKILL: last recorded message {lost_ms:.1f} ms before the kill; {len(before.messages)} messages kept")
    assert 0 <= lost_ms <= 100
    assert json.loads((run / "status.json").read_text())["status"] == "running"
    cycles = read_csv(run / "cycles.csv")
    assert len(cycles["t_s"]) > 100

    cli = subprocess.run(
        [sys.executable, "-m", "dmadrive", "runs", "recover", str(run), "--json"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert cli.returncode == 0, cli.stderr
    report = json.loads(cli.stdout)
    assert report["status"] == "recovered" and report["mcap"]["messages"] == len(before.messages)
    status = json.loads((run / "status.json").read_text())
    assert status["status"] == "recovered" and status["previous_status"] == "running"
    with open(mcap_path, "rb") as f:  # whole now: the seeking reader finds summary and index
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == len(before.messages)
        assert sum(1 for _ in reader.iter_messages()) == len(before.messages)
    assert (run / "trial.mcap.truncated").exists()
    frames = list(can.LogReader(str(run / "can.log")))  # no half line left to trip the reader
    assert len(frames) > 100
    again = subprocess.run(
        [sys.executable, "-m", "dmadrive", "runs", "recover", str(run)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert again.returncode == 0 and "nothing to recover" in again.stdout


def test_live_publishers_get_the_recorded_bodies_decimated_and_every_event(tmp_path: Path) -> None:
    got: list[tuple[str, int, int, bytes]] = []
    rec = TrialRecorder(tmp_path, publishers=[lambda *m: got.append(m)], publish_rate_hz=100.0)
    for i in range(1000):  # 1 s of device time at 1 kHz
        rec.force(i * 0.001, _sample(i))
        if i % 250 == 0:
            rec.event("phase", {"t_s": i * 0.001, "n": i})
    stats = rec.close()  # every message the writer kept for them has been handed on by now
    assert stats["error"] is None and stats["force"] == 1000
    force = [m for m in got if m[0] == "/prms/force"]
    assert len(force) == 100  # one per 10 ms of device time
    assert [m[1] for m in force] == [i * 10_000_000 for i in range(100)]
    content = read_mcap(tmp_path / "trial.mcap")
    recorded = {(m.log_time, m.data) for m in content.messages}
    assert all((m[1], m[3]) in recorded for m in got)  # the same bodies as trial.mcap's
    assert len([m for m in got if m[0] == "/events"]) == 4  # events: never decimated


def test_an_event_field_that_does_not_pickle_is_recorded_as_its_text(tmp_path: Path) -> None:
    rec = TrialRecorder(tmp_path)
    lock = threading.Lock()  # no pickle for a lock
    rec.event("odd", {"t_s": 0.001, "what": lock, "n": 3})
    rec.force(0.002, _sample(2))
    stats = rec.close()
    assert stats["error"] is None and stats["dropped"] == 0 and stats["force"] == 1
    events = [json.loads(line) for line in (tmp_path / "events.jsonl").read_text().splitlines()]
    assert events == [{"kind": "odd", "t_s": 0.001, "what": str(lock), "n": 3}]
