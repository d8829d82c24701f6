"""The limit step (dmadrive/limits.py): every non-finite torque becomes zero, never a limit."""

from __future__ import annotations

import math

import pytest

from dmadrive import control
from dmadrive.config import Config
from dmadrive.events import LimitClipped, MotorFeedback, VelocityLimitExceeded
from dmadrive.limits import (
    ActuatorLimits,
    MotorLimits,
    clamp_torque_nm,
    clip_torque_nm,
    limit_torques,
    torque_limits_nm,
)
from dmadrive.protocol import FeedbackStatus


@pytest.mark.parametrize(
    ("value", "applied"),
    [(0.1, 0.1), (0.5, 0.2), (-0.5, -0.2), (math.nan, 0.0), (math.inf, 0.0), (-math.inf, 0.0), (-0.0, -0.0)],
)
def test_clamp(value: float, applied: float) -> None:
    assert clamp_torque_nm(value, 0.2) == applied


def test_clip_reports_only_what_it_changed() -> None:
    events: list = []
    assert clip_torque_nm("tau_sun_nm", 0.1, 0.2, events) == 0.1 and events == []
    assert clip_torque_nm("tau_sun_nm", -math.inf, 0.2, events) == 0.0
    assert events == [LimitClipped("tau_sun_nm", -math.inf, 0.0)]


def test_the_torque_limit_is_defined_once_for_control_and_actuator() -> None:
    cfg = Config()
    cfg.actuator.ring.current_limit_a = 1.0  # now the current limit binds
    sun, ring = torque_limits_nm(cfg)
    s = cfg.actuator.sun
    assert sun == min(s.torque_limit_nm, s.current_limit_a * s.torque_constant_nm_per_a)
    assert ring == pytest.approx(1.0 * cfg.actuator.ring.torque_constant_nm_per_a)
    assert ActuatorLimits.from_config(cfg).ring.max_torque_nm == ring
    # and the control law limits its output with the same figures (two formulas, one limit)
    assert control.torque_limit_nm(cfg) == (sun, ring)


def _fb(node: int, velocity: float) -> MotorFeedback:
    return MotorFeedback(node, 0, 0.0, velocity, 0.0, FeedbackStatus(0), 0.0)


def test_one_motor_over_speed_zeroes_both_and_a_nan_speed_counts_as_over() -> None:
    lim = ActuatorLimits(MotorLimits(0.2, 8.0, 50.0, 0.03), MotorLimits(0.2, 8.0, 50.0, 0.03))
    for velocity in (60.0, math.nan):
        events: list = []
        feedback = (("sun", _fb(1, velocity), lim.sun), ("ring", _fb(2, 1.0), lim.ring))
        (s, r), over = limit_torques(0.1, -0.1, lim, feedback, events)
        assert (s, r, over) == (0.0, 0.0, True)
        assert isinstance(events[0], VelocityLimitExceeded) and events[0].role == "sun"
    events = []
    (s, r), over = limit_torques(0.1, -0.1, lim, (("sun", None, lim.sun), ("ring", _fb(2, 1.0), lim.ring)), events)
    assert (s, r, over, events) == (0.1, -0.1, False, [])
