"""A stalled host may make a trial fail, never make it hit harder (issue 10).

Lockstep trials with the host's loop stalled for 5, 20, 50 and 200 ms at several points of
the approach, the last just before the cut-off, at the default safety settings (watchdog
20 ms, lost-controller 10 cycles, lease 2 cycles). Judged by the simulated plant, not by the
host (which stops looking when it aborts): the tip speed at the exact first touch at most
1.10 × the planned speed, the PRMS peak force, over the trial and a 1 s coast after it, at
most 1.15 × the passive model's peak at the planned speed.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from dmadrive.config import Config
from dmadrive.control import Controller
from dmadrive.experiments.stall_check import CONTACT_SPEED_RATIO, PEAK_FORCE_RATIO, StallOutcome, run_stall_trial
from dmadrive.experiments.trial import LOST_CONTROLLER_CYCLES
from dmadrive.model.params import Mode

STALLS_MS = (5, 20, 50, 200)


def stall_points(mode: Mode, gamma: float | None, period_s: float) -> dict[str, float]:
    """Where the stall starts, s after the start of the approach."""
    traj = Controller(Config(), mode, gamma, period_s).trajectory
    return {
        "accelerating": 0.3 * traj.accel_time_s,
        "cruising": 0.5 * (traj.accel_time_s + traj.t_cutoff_s),
        "2 cycles before the cut-off": traj.t_cutoff_s - 2 * period_s,
        "just before the cut-off": traj.t_cutoff_s - period_s,
    }


def check(o: StallOutcome) -> None:
    where = f"{o.mode} T={o.period_s * 1e3:g} ms, {o.stall_ms:g} ms stall at {o.stall_at_s:.3f} s ({o.status})"
    if o.contact_speed_m_s == o.contact_speed_m_s:  # it touched
        assert o.speed_ratio <= CONTACT_SPEED_RATIO, f"{where}: contact at {o.contact_speed_m_s:.3f} m/s"
    assert o.force_ratio <= PEAK_FORCE_RATIO, f"{where}: peak {o.peak_force_n:.1f} N vs {o.model_peak_force_n:.1f} N"
    # the stall happened, and the firmware (not the host) ended the torque during it
    assert o.cycles_without_command >= int(o.stall_ms * 1e-3 / o.period_s) - 1, where
    if o.stall_ms * 1e-3 >= 3 * o.period_s:
        assert o.lease_expiries >= 1, where


def test_defaults_are_the_issues_safety_settings() -> None:
    cfg = Config()
    assert cfg.controller.watchdog_ms == 20.0 and cfg.controller.watchdog_cycles is None
    assert cfg.controller.hold_cycles == 2 and LOST_CONTROLLER_CYCLES == 10


@pytest.mark.parametrize("stall_ms", STALLS_MS)
@pytest.mark.parametrize("point", list(stall_points(Mode.DMA, None, 1e-3)))
async def test_dma_survives_a_host_stall_anywhere_in_the_approach(tmp_path: Path, point: str, stall_ms: int) -> None:
    at_s = stall_points(Mode.DMA, None, 1e-3)[point]
    check(await run_stall_trial(Config(), Mode.DMA, None, 1e-3, stall_ms, at_s, tmp_path))


@pytest.mark.parametrize("stall_ms", STALLS_MS)
@pytest.mark.parametrize(
    ("mode", "period_ms"), [(Mode.SDA_SUN, 1.0), (Mode.SDA_RING, 1.0), (Mode.SDA_SUN, 5.0), (Mode.DMA, 5.0)]
)
async def test_a_stall_just_before_the_cut_off_does_not_push_into_the_target(
    tmp_path: Path, mode: Mode, period_ms: float, stall_ms: int
) -> None:
    period_s = period_ms * 1e-3
    at_s = stall_points(mode, None, period_s)["just before the cut-off"]
    o = await run_stall_trial(Config(), mode, None, period_s, stall_ms, at_s, tmp_path)
    check(o)
    if stall_ms >= 50:  # longer than the watchdog: the controllers faulted and the trial says so
        assert o.status == "aborted" and "WATCHDOG" in (o.reason or "")
        # and names the cause: the host was not running, not a bus or controller problem
        assert "the host was not running for" in (o.reason or ""), o.reason


async def test_without_the_envelope_the_same_check_fails(tmp_path: Path) -> None:
    """The check can fail: protocol-1 firmware (torque held until the watchdog) with its old
    20-cycle watchdog (100 ms at 5 ms) pushes into the target through a stall before the
    cut-off; the same trial with the envelope passes."""
    cfg = Config()
    cfg.controller.watchdog_cycles = 20
    at_s = stall_points(Mode.SDA_SUN, None, 5e-3)["just before the cut-off"]
    without = await run_stall_trial(cfg, Mode.SDA_SUN, None, 5e-3, 50, at_s, tmp_path, envelope=False)
    assert not without.safe and without.force_ratio > PEAK_FORCE_RATIO
    with_envelope = await run_stall_trial(cfg, Mode.SDA_SUN, None, 5e-3, 50, at_s, tmp_path, envelope=True)
    assert with_envelope.safe and with_envelope.peak_force_n < without.peak_force_n / 1.15


def test_host_stall_config_when_and_how_long() -> None:
    from dmadrive.config import SimFaultsConfig
    from dmadrive.errors import UserError
    from dmadrive.experiments.host_stall import HostStall

    traj = Controller(Config(), Mode.SDA_SUN, None, 1e-3).trajectory
    assert HostStall.from_config(SimFaultsConfig(), traj) is None
    stall = HostStall.from_config(SimFaultsConfig(host_stall_ms=50, host_stall_phase=0.5), traj)
    assert stall is not None and stall.duration_s == 0.05 and stall.at_s == 0.5 * traj.t_cutoff_s
    assert not stall.due(0.1) and stall.due(0.5 * traj.t_cutoff_s) and not stall.due(0.6)  # once
    with pytest.raises(UserError, match="give one, not both"):
        HostStall.from_config(SimFaultsConfig(host_stall_ms=5, host_stall_at_s=0.1, host_stall_phase=0.5), traj)
