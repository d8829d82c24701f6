"""Every fault path of the simulated bench, injected from the config's [sim.faults], seen
by a whole trial: the trial either rides through it (counted) or stops safely and says why."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from dmadrive.config import Config
from dmadrive.experiments import TrialSpec, run_trial
from dmadrive.model import Mode
from dmadrive.record import load_run


def trial(tmp_path: Path, **faults: object):  # type: ignore[no-untyped-def]
    cfg = Config()
    cfg.bench.start_angle_rad = -0.3
    cfg.experiment.record_after_contact_s = 0.12
    for k, v in faults.items():
        setattr(cfg.sim.faults, k, v)
    return asyncio.run(run_trial(cfg, TrialSpec(Mode.SDA_SUN, None, 0.001), tmp_path))


def assert_aborted_safely(res, why: str) -> None:  # type: ignore[no-untyped-def]
    assert res.status == "aborted"
    assert why in (res.reason or ""), res.reason
    run = load_run(res.run_dir)
    assert run["status"]["status"] == "aborted"
    assert why in run["status"]["reason"]
    assert len(run["cycles"]["t_s"]) > 10  # what was recorded before the fault is kept


def test_silent_controller_aborts_the_trial(tmp_path: Path) -> None:
    res = trial(tmp_path, silent="ring", silent_at_s=0.3)
    assert_aborted_safely(res, "ring controller lost")
    assert res.events.get("MissingFeedback", 0) >= 10


@pytest.mark.parametrize(("fault", "bit"), [("over-current", "OVER_CURRENT"), ("over-temperature", "OVER_TEMPERATURE")])
def test_controller_fault_aborts_the_trial(tmp_path: Path, fault: str, bit: str) -> None:
    res = trial(tmp_path, controller_fault=fault, fault_role="sun", fault_at_s=0.3)
    # a sentence naming the controller and the fault bit (not the event's repr)
    assert_aborted_safely(res, "sun controller faulted")
    assert bit in res.reason


def test_bus_off_aborts_the_trial(tmp_path: Path) -> None:
    res = trial(tmp_path, bus_off_at_s=0.3)
    assert res.status == "aborted"
    assert any(w in (res.reason or "") for w in ("bus-off", "controller lost")), res.reason


def test_lost_frames_are_counted_and_the_trial_rides_through(tmp_path: Path) -> None:
    res = trial(tmp_path, can_drop_rate=0.01)
    assert res.status == "completed", res.reason
    assert res.missed_cycles > 0
    assert res.peak_force_n == pytest.approx(res.model_peak_force_n, rel=0.05)


def test_feedback_later_than_the_deadline_stops_the_trial_before_it_moves(tmp_path: Path) -> None:
    # The cycle's feedback deadline is 0.6 T: a controller whose FEEDBACK always arrives
    # 0.8 ms after SYNC at T = 1 ms cannot be controlled, so the trial never starts moving.
    res = trial(tmp_path, feedback_delay_s=0.0008)
    assert res.status == "aborted"
    assert "feedback" in (res.reason or "").lower()


def test_error_frames_surface_as_events(tmp_path: Path) -> None:
    res = trial(tmp_path, can_error_frame_every=200)
    assert res.status == "completed", res.reason
    assert res.events.get("BusErrorEvent", 0) > 0


def test_corrupt_serial_bytes_are_counted_and_resynchronised(tmp_path: Path) -> None:
    res = trial(tmp_path, prms_corrupt_rate=0.02)
    assert res.status == "completed", res.reason
    assert res.prms["crc_errors"] > 0
    assert res.peak_force_n == pytest.approx(res.model_peak_force_n, rel=0.05)


def test_serial_dropouts_show_as_gaps(tmp_path: Path) -> None:
    res = trial(tmp_path, prms_drop_rate=0.01)
    assert res.prms["gaps"] > 0 and res.prms["lost"] > 0


def test_prms_stall_loses_samples_but_not_the_trial(tmp_path: Path) -> None:
    res = trial(tmp_path, prms_stall_at_s=0.3, prms_stall_s=0.02)
    assert res.status == "completed", res.reason
    assert res.prms["lost"] >= 35  # 20 ms at 2 kHz
