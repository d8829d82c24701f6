"""The recorder's backstop: a batch the cycle leaves behind is sent by the back-channel thread,
woken by its kernel timer (timerfd) or, where there is none, by its own timeouts."""

from __future__ import annotations

import pickle
import select
import time
from pathlib import Path

import pytest

from dmadrive import recording
from dmadrive.prms import PrmsSample
from dmadrive.record import read_csv
from dmadrive.recording import TrialRecorder
from dmadrive.recording_wire import HEADER, BatchEncoder


def _sample(i: int) -> PrmsSample:
    return PrmsSample(timestamp_us=1000 * i, seq=i, force_n=0.5 * i, raw=i, status=0)


def _on_disk_after_s(rec: TrialRecorder, folder: Path, n: int, limit_s: float = 1.0) -> float | None:
    """Seconds from now until ``n`` force rows are on disk (None: not within ``limit_s``)."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < limit_s:
        if len(read_csv(folder / "force.csv").get("force_n", [])) == n:
            return time.monotonic() - t0
        time.sleep(0.005)
    return None


def test_the_alarm_goes_off_once_after_its_last_setting() -> None:
    alarm = recording._Alarm()
    if not alarm.ok:
        pytest.skip("no timerfd here")
    try:
        alarm.arm(0.5)
        alarm.arm(0.02)  # replaces the first setting
        t0 = time.monotonic()
        assert select.select([alarm.fd], [], [], 2.0)[0] == [alarm.fd]
        assert 0.015 <= time.monotonic() - t0 < 0.4
        alarm.clear()
        assert select.select([alarm.fd], [], [], 0.05)[0] == []  # one-shot: taken, not again
    finally:
        alarm.close()
    assert not alarm.ok
    alarm.arm(0.01)  # closed: a no-op, never an error


@pytest.mark.parametrize("with_timerfd", [True, False])
def test_a_batch_the_cycle_leaves_behind_is_sent_by_the_thread(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, with_timerfd: bool
) -> None:
    if not with_timerfd:  # a system without timerfd: the thread wakes by its own timeouts
        monkeypatch.setattr(recording._Alarm, "__init__", lambda self: setattr(self, "fd", -1) or None)
        monkeypatch.setattr(recording._Alarm, "ok", False, raising=False)
    rec = TrialRecorder(tmp_path)
    try:
        assert rec.wait_started(60)
        assert rec._alarm.ok is (with_timerfd and recording._Alarm().ok)
        for i in range(3):  # queued, and no COMMAND comes to send them: a stalled cycle
            rec.force(i * 0.001, _sample(i))
        took = _on_disk_after_s(rec, tmp_path, 3)
        print(f"on disk {took} s after the cycle stopped (timerfd: {rec._alarm.ok})")
        # sent within 2 idle_s (the bound of either way), written within the writer's flush period
        assert took is not None and took <= 2 * recording.FLUSH_PERIOD_S
        assert rec.batches == 1  # the thread's one batch
    finally:
        stats = rec.close()
    assert stats["force"] == 3 and stats["queued"] == 3 and stats["dropped"] == 0 and stats["error"] is None


def test_batches_round_trip_through_the_reused_pickler() -> None:
    enc = BatchEncoder()
    events_field: list[object] = ["a"]
    events_field.append(events_field)  # a reference cycle: fast mode cannot, the ordinary pickle can
    batches: list[list[tuple[object, ...]]] = [
        [(1, 10, 0.5, 1000, 7, 1.25)],
        [(2, 11, True, 0.001, 0x10, False, False, False, False, False, False, 1, b"\x01")] * 3,
        [],
        [(3, 12, "phase", {"t_s": 0.1, "name": "approach"})],
    ]
    for batch in batches:
        frame = enc.encode(batch)
        assert HEADER.unpack(frame[: HEADER.size])[0] == len(frame) - HEADER.size
        assert pickle.loads(frame[HEADER.size :]) == batch
    frame = enc.encode([(3, 13, "odd", {"field": events_field})])
    (record,) = pickle.loads(frame[HEADER.size :])
    assert record[3]["field"][0] == "a" and record[3]["field"][1] is record[3]["field"]
    assert pickle.loads(enc.encode(batches[0])[HEADER.size :]) == batches[0]  # and on as before
