"""The fast rows of the fault matrix (issue 10 §4), each with its own assertion on the figures
that decide it; the real-time signal rows run in ``scripts/fault_matrix.py`` only.

Each trial row is one lockstep trial (about 0.5 s of CPU); the bad-configuration rows are
a ``dmadrive`` subprocess each (about 1 s); the fuzz rows feed 100 000 CAN frames and 2 MB
of PRMS bytes."""

from __future__ import annotations

import asyncio
import math
import tempfile
from pathlib import Path

import pytest

from dmadrive.config import Config
from dmadrive.experiments.fault_matrix import (
    HOST_CYCLES,
    LEASE_CYCLES,
    PRMS_PEAK_TOLERANCE,
    ROWS,
    Row,
    RowSpec,
    run_faulted_trial,
    run_row,
)
from dmadrive.experiments.stall_check import CONTACT_SPEED_RATIO, PEAK_FORCE_RATIO
from sim_backend.faults import WireFaults

FAST = [s for s in ROWS if s.fast]


def _run(spec: RowSpec, tmp_path: Path) -> Row:
    return asyncio.run(run_row(spec, tmp_path))


def _hit_within_limits(row: Row) -> None:
    planned, model = row.figures["planned_speed_m_s"], row.figures["model_peak_force_n"]
    assert row.peak_force_n is not None and row.peak_force_n <= PEAK_FORCE_RATIO * model
    if row.contact_speed_m_s is not None and math.isfinite(row.contact_speed_m_s):
        assert row.contact_speed_m_s <= CONTACT_SPEED_RATIO * planned


def test_every_row_is_bounded_in_time_and_named_once() -> None:
    names = [s.name for s in ROWS]
    assert len(names) == len(set(names))
    assert all(0 < s.timeout_s <= 120 for s in ROWS)
    assert {s.name for s in ROWS if not s.fast} == {
        "SIGINT mid-trial",
        "SIGTERM mid-trial",
        "SIGKILL mid-trial",
        "host stall 50 ms at phase 0.98 (real time, 5 ms)",
        "host stall 200 ms at phase 0.5 (real time, 5 ms)",
    }


@pytest.mark.parametrize(
    "spec",
    [s for s in FAST if s.name in ("sun silent", "ring silent", "bus-off", "over-current mid-trial")],
    ids=lambda s: s.name,
)
def test_a_fault_the_host_detects_zeroes_the_torque_within_three_cycles(spec: RowSpec, tmp_path: Path) -> None:
    row = _run(spec, tmp_path)
    assert row.figures["status"] == "aborted"
    assert row.cycles_to_zero_torque is not None and row.cycles_to_zero_torque <= HOST_CYCLES
    assert row.error and "\n" not in row.error and "=" not in row.error  # a sentence, not an event's repr
    assert row.data_lost_ms == 0
    _hit_within_limits(row)
    assert row.passed, row.observed


@pytest.mark.parametrize(
    "spec", [s for s in FAST if s.name.startswith(("host stall", "host stops"))], ids=lambda s: s.name
)
def test_a_host_that_is_gone_loses_its_torque_within_the_lease(spec: RowSpec, tmp_path: Path) -> None:
    row = _run(spec, tmp_path)
    assert row.cycles_to_zero_torque is not None and row.cycles_to_zero_torque <= LEASE_CYCLES
    _hit_within_limits(row)
    assert row.passed, row.observed


@pytest.mark.parametrize(
    "spec",
    [
        s
        for s in FAST
        if s.name.startswith(("frame loss", "error frame", "late feedback", "duplicated", "out-of-order"))
    ],
    ids=lambda s: s.name,
)
def test_lost_or_spoilt_cycles_command_zero_torque(spec: RowSpec, tmp_path: Path) -> None:
    row = _run(spec, tmp_path)
    assert row.figures["nonzero_commands_on_incomplete"] == 0
    if spec.name.startswith("frame loss"):
        assert row.figures["incomplete_cycles"] > 0 and row.figures["wire"]["dropped"] > 0
    if spec.name == "out-of-order cycle counters":
        assert row.figures["wire"]["reordered"] > 0 and row.figures["events"].get("LateFeedback", 0) > 0
    if spec.name == "duplicated cycle counters":
        assert row.figures["wire"]["duplicated"] > 0
    if spec.name.startswith("error frame"):
        assert row.figures["events"].get("BusErrorEvent", 0) > 0
    if spec.name.startswith("error frame burst"):
        assert row.figures["wire"]["error_frames"] == 200
    _hit_within_limits(row)
    assert row.passed, row.observed


@pytest.mark.parametrize(
    "spec", [s for s in FAST if s.name.startswith("PRMS ") and "fuzz" not in s.name], ids=lambda s: s.name
)
def test_prms_faults_are_counted_and_a_peak_over_a_gap_is_not_reported(spec: RowSpec, tmp_path: Path) -> None:
    row = _run(spec, tmp_path)
    if "over the peak" in spec.name:
        start, end = row.figures["gap_s"]  # placed from a clean run: it holds the true peak
        assert start <= row.figures["true_peak_t_s"] <= end, (row.figures["gap_s"], row.figures["true_peak_t_s"])
        assert row.figures["status"] == "invalid"
        assert row.figures["host_peak_force_n"] != row.figures["host_peak_force_n"]  # NaN: not measured
        assert "peak_force_n" in row.figures["flags"]
    elif "corrupted" in spec.name:
        # random corruption: a gap over the peak is a matter of where it falls (see the next test)
        assert row.figures["status"] in ("completed", "invalid")
        if row.figures["status"] == "invalid":
            assert "peak_force_n" in row.figures["flags"] and "gap" in (row.error or "")
    else:
        assert row.figures["status"] == "completed"
    assert row.passed, row.observed


def test_random_prms_corruption_never_reports_a_wrong_peak() -> None:
    # Over seeds, 2 % corrupted frames: each trial completes with the plant's own peak, or,
    # where two samples in a row after contact were lost, says the peak was not measured
    # (today seed 0 does). At least one completes.
    statuses = []
    for seed in range(4):
        cfg = Config()
        cfg.sim.seed = seed
        with tempfile.TemporaryDirectory() as tmp:
            tr = asyncio.run(run_faulted_trial(Path(tmp), {"prms_corrupt_rate": 0.02}, cfg=cfg))
        r = tr.result
        assert r.prms["crc_errors"] > 0
        statuses.append(r.status)
        if r.status == "completed":
            assert r.peak_force_n == pytest.approx(tr.backend.peak_force_n, rel=PRMS_PEAK_TOLERANCE)
        else:
            assert r.status == "invalid" and math.isnan(r.peak_force_n) and "gap" in (r.reason or "")
    assert "completed" in statuses, statuses


def test_a_soft_limit_aborts_with_zero_torque(tmp_path: Path) -> None:
    row = _run(next(s for s in FAST if s.name == "soft limit crossed"), tmp_path)
    assert row.figures["status"] == "aborted" and "soft limit" in (row.error or "")
    assert row.cycles_to_zero_torque is not None and row.cycles_to_zero_torque <= HOST_CYCLES
    assert row.passed, row.observed


def test_non_finite_torques_go_out_as_zero_and_over_limit_as_the_limit(tmp_path: Path) -> None:
    row = _run(next(s for s in FAST if s.name == "NaN/inf/over-limit torque"), tmp_path)
    sent, limit = row.figures["sent_tau_sun_nm"], row.figures["limit_nm"]
    assert sent["nan"] == 0.0
    assert sent["10x limit"] == pytest.approx(limit)
    # Never to a limit (before the cycle-core split, actuator._clip tested only NaN and sent +-limit)
    assert sent["+inf"] == 0.0 and sent["-inf"] == 0.0, sent
    assert row.passed, row.observed


@pytest.mark.parametrize("spec", [s for s in FAST if s.name.startswith("bad config")], ids=lambda s: s.name)
def test_bad_configuration_is_one_line_exit_2_nothing_started(spec: RowSpec, tmp_path: Path) -> None:
    row = _run(spec, tmp_path)
    assert row.exit_code == 2
    assert row.error and row.error.startswith("error: ")
    assert row.passed, row.observed


@pytest.mark.parametrize("spec", [s for s in FAST if "fuzz" in s.name], ids=lambda s: s.name)
def test_decoders_never_raise_and_count_every_bad_input(spec: RowSpec, tmp_path: Path) -> None:
    row = _run(spec, tmp_path)
    assert row.figures["raised"] == 0
    if "CAN" in spec.name:
        assert row.figures["frames"] >= 100_000
        assert (
            row.figures["decoded"] + row.figures["unknown_ids"] + row.figures["decode_errors"] == row.figures["frames"]
        )
    else:
        assert row.figures["crc_errors"] > 0 and row.figures["skipped_bytes"] > 0 and row.figures["samples"] > 0
    assert row.passed, row.observed


def test_reorder_fault_sends_the_held_frame_after_the_next_ticks_frames() -> None:
    """The wire fault itself: cycle k's frame arrives after cycle k+1's (not in the same burst)."""
    import can

    w = WireFaults(reorder_every=2, cycle_ids={0x31})

    def fb(cycle: int) -> can.Message:
        return can.Message(arbitration_id=0x31, is_extended_id=False, data=bytes([cycle]))

    assert [m.data[0] for m in w.to_host([fb(0)], 0.0, tick=True)] == [0]
    assert w.to_host([fb(1)], 0.001, tick=True) == []  # held back
    assert w.to_host([], 0.0015) == []  # a reply between ticks does not release it
    assert [m.data[0] for m in w.to_host([fb(2)], 0.002, tick=True)] == [2, 1]
