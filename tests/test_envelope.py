"""dmadrive.envelope: the watchdog in cycles, the per-trial speed limits and the armed cut-off
cycle, computed from the planned approach (pure functions)."""

from __future__ import annotations

import math

import pytest

from dmadrive.config import Config
from dmadrive.control import Controller
from dmadrive.envelope import SPEED_FLOOR_SHARE, cutoff_after_cycles, plan_envelope, watchdog_cycles_for
from dmadrive.errors import UserError
from dmadrive.model.params import Mode


@pytest.mark.parametrize(
    ("period_ms", "cycles"), [(0.5, 40), (1.0, 20), (2.0, 10), (5.0, 4), (3.0, 7), (10.0, 3), (20.0, 3)]
)
def test_watchdog_is_the_same_time_at_every_period(period_ms: float, cycles: int) -> None:
    assert watchdog_cycles_for(20.0, period_ms * 1e-3, hold_cycles=2) == cycles


def test_watchdog_stays_longer_than_the_lease_and_fits_the_wire() -> None:
    assert watchdog_cycles_for(20.0, 5e-3, hold_cycles=6) == 7
    with pytest.raises(UserError, match=r"controller\.watchdog_ms: 300 ms is 600 cycles"):
        watchdog_cycles_for(300.0, 0.5e-3, hold_cycles=2)
    with pytest.raises(UserError, match=r"controller\.watchdog_ms: must be > 0"):
        watchdog_cycles_for(math.nan, 1e-3, hold_cycles=2)


def test_actuator_from_config_converts_ms_to_cycles() -> None:
    from dmadrive.actuator import Actuator
    from dmadrive.canbus import CanLink
    from sim_backend.bench import free_lockstep_bus

    for period_ms, cycles in ((1.0, 20), (5.0, 4)):
        cfg = Config()
        cfg.experiment.period_ms = period_ms
        link = CanLink(free_lockstep_bus(cfg))
        act = Actuator.from_config(link, cfg)
        assert (act.watchdog_cycles, act.hold_cycles) == (cycles, 2)
    cfg = Config()
    cfg.controller.watchdog_cycles = 100  # an explicit count still wins
    assert Actuator.from_config(CanLink(free_lockstep_bus(cfg)), cfg).watchdog_cycles == 100


@pytest.mark.parametrize("period_s", [1e-3, 2e-3, 5e-3, 0.7e-3])
def test_cutoff_cycle_is_the_first_whose_torque_would_reach_past_the_planned_cutoff(period_s: float) -> None:
    c = Controller(Config(), Mode.SDA_SUN, None, period_s)
    k = cutoff_after_cycles(c.trajectory, period_s)
    t_cut = c.trajectory.t_cutoff_s
    assert k * period_s <= t_cut + 1e-9  # SYNC k is not later than the cut-off instant ...
    assert (k + 1) * period_s > t_cut + 1e-9  # ... and its torque would be held past it
    # on the planned trajectory the cut-off distance is not yet reached at SYNC k - 1 + T
    theta, _, _ = c.trajectory.sample(k * period_s)
    assert theta <= c.trajectory.cutoff_angle_rad + 1e-9


@pytest.mark.parametrize("period_s", [0.7e-3, 1.3e-3, 3e-3])
def test_cutoff_cycle_agrees_with_the_host_cutoff_on_the_planned_trajectory(period_s: float) -> None:
    # (periods where the cut-off instant is not on a SYNC: on one, the two are a float tie)
    c = Controller(Config(), Mode.DMA, 0.5, period_s)
    traj = c.trajectory
    k = 0
    while not c.cutoff.update(k * period_s, *traj.sample(k * period_s)[:2]):
        k += 1
    assert cutoff_after_cycles(traj, period_s) == k


def test_speed_limits_are_1_2_times_the_planned_peak_with_a_floor() -> None:
    cfg = Config()
    for mode, gamma in ((Mode.SDA_SUN, None), (Mode.DMA, 0.5), (Mode.DMA, 1.0), (Mode.SDA_RING, None)):
        c = Controller(cfg, mode, gamma, 1e-3)
        env = plan_envelope(c.trajectory, c.allocator, 1e-3)
        ws, wr = c.allocator.motor_speeds_rad_s(c.trajectory.link_speed_rad_s)
        assert env.planned_peak_sun_rad_s == pytest.approx(abs(ws))
        assert env.planned_peak_ring_rad_s == pytest.approx(abs(wr))
        v = c.trajectory.link_speed_rad_s
        for limit, peak, r in (
            (env.speed_limit_sun_rad_s, abs(ws), c.allocator.r_s),
            (env.speed_limit_ring_rad_s, abs(wr), c.allocator.r_r),
        ):
            expected = max(1.2 * peak, SPEED_FLOOR_SHARE * v / r)
            assert expected <= limit <= expected + 0.1  # rounded up to the wire's 0.1 rad/s
    c = Controller(cfg, Mode.SDA_SUN, None, 1e-3)
    env = plan_envelope(c.trajectory, c.allocator, 1e-3)
    assert env.speed_limit_sun_rad_s == pytest.approx(419.3)  # 1.2 x 349.4 rad/s at 0.4 m/s
    assert env.speed_limit_ring_rad_s == pytest.approx(81.0)  # locked ring: 10 % of 809 rad/s


def test_speed_limit_is_clamped_to_the_wire_and_the_ratio_is_checked() -> None:
    cfg = Config()
    cfg.experiment.speed_m_s = 0.55
    c = Controller(cfg, Mode.SDA_RING, None, 1e-3)  # ring at 1113 rad/s: 1.2 x is off the wire
    assert plan_envelope(c.trajectory, c.allocator, 1e-3).speed_limit_ring_rad_s == 1300.0
    with pytest.raises(UserError, match="speed_envelope_ratio"):
        plan_envelope(c.trajectory, c.allocator, 1e-3, speed_ratio=0.9)
