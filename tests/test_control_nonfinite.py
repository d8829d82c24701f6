"""Issue 10 §0.1: every path from a NaN or a missing measurement leads to zero torque, never
to a limit. ``min(L, max(-L, nan))`` is −L: without the guard a lost SYNC (NaN time)
commanded full reverse torque."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dmadrive.config import Config
from dmadrive.control import (
    Controller,
    MotorMeasurement,
    TorqueAllocator,
    cycle_data_complete,
)

NON_FINITE = (math.nan, math.inf, -math.inf)
FIELDS = (
    "t_s",
    "sun.position_rad",
    "sun.velocity_rad_s",
    "sun.current_a",
    "ring.position_rad",
    "ring.velocity_rad_s",
    "ring.current_a",
)
MODES = (("sda-sun", None), ("sda-ring", None), ("dma", 0.3))


def _driving_controller(mode: str, gamma: float | None) -> tuple[Controller, float]:
    """A controller some way into its approach, where it commands a non-zero torque
    (so a zero afterwards is the guard, not the trajectory)."""
    ctl = Controller(Config(), mode, gamma, 1e-3)
    rest = MotorMeasurement(0.0, 0.0, 0.0)
    ctl.update(0.0, rest, rest)  # the start: defines the time origin and the angle offsets
    t = 0.2
    tau = ctl.update(t, rest, rest)  # behind the trajectory: the PD pushes
    assert tau != (0.0, 0.0)
    return ctl, t


def _call(ctl: Controller, values: dict[str, float]) -> tuple[float, float]:
    sun = MotorMeasurement(values["sun.position_rad"], values["sun.velocity_rad_s"], values["sun.current_a"])
    ring = MotorMeasurement(values["ring.position_rad"], values["ring.velocity_rad_s"], values["ring.current_a"])
    return ctl.update(values["t_s"], sun, ring)


@pytest.mark.parametrize("mode,gamma", MODES)
@pytest.mark.parametrize("field", FIELDS)
@pytest.mark.parametrize("bad", NON_FINITE)
def test_each_non_finite_field_gives_exactly_zero_torque(
    mode: str, gamma: float | None, field: str, bad: float
) -> None:
    ctl, t = _driving_controller(mode, gamma)
    values = dict.fromkeys(FIELDS, 0.0)
    values["t_s"] = t + 1e-3
    values[field] = bad
    assert _call(ctl, values) == (0.0, 0.0)
    assert (ctl.tau_sun_nm, ctl.tau_ring_nm) == (0.0, 0.0)
    # The next complete cycle drives again: one bad cycle costs one period of torque.
    values[field] = 0.0
    values["t_s"] = t + 2e-3
    assert _call(ctl, values) != (0.0, 0.0)


@pytest.mark.parametrize("missing", ("sun", "ring", "both"))
def test_a_missing_measurement_gives_zero_torque(missing: str) -> None:
    ctl, t = _driving_controller("dma", 0.3)
    rest = MotorMeasurement(0.0, 0.0, 0.0)
    sun = None if missing in ("sun", "both") else rest
    ring = None if missing in ("ring", "both") else rest
    assert ctl.update(t + 1e-3, sun, ring) == (0.0, 0.0)


def test_a_lost_sync_at_the_start_does_not_become_the_trajectory_origin() -> None:
    """A NaN first time would make every later time NaN (t − t0): the trial would never
    move, or worse. The start is the first complete cycle."""
    ctl = Controller(Config(), "sda-sun", None, 1e-3)
    rest = MotorMeasurement(0.0, 0.0, 0.0)
    assert ctl.update(math.nan, rest, rest) == (0.0, 0.0)
    assert ctl.t_contact_s is None
    ctl.update(10.0, rest, rest)
    assert ctl.t_contact_s == pytest.approx(10.0 + ctl.trajectory.t_contact_s)


def test_a_bad_cycle_does_not_release_or_set_the_cut_off_latch() -> None:
    ctl = Controller(Config(), "sda-sun", None, 1e-3)
    rest = MotorMeasurement(0.0, 0.0, 0.0)
    ctl.update(0.0, rest, rest)
    # Past the contact angle, with a NaN time: nothing latches on garbage...
    far = MotorMeasurement(1e3, math.nan, 0.0)
    assert ctl.update(0.1, far, rest) == (0.0, 0.0)
    assert not ctl.cutoff.active
    # ...and a latched cut-off stays latched through a bad cycle and after it.
    past = MotorMeasurement(0.61 * 297, 0.0, 0.0)
    assert ctl.update(0.2, past, rest) == (0.0, 0.0)
    assert ctl.cutoff.active
    assert ctl.update(math.nan, rest, rest) == (0.0, 0.0)
    assert ctl.update(0.3, rest, rest) == (0.0, 0.0)


finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)
non_finite = st.sampled_from(NON_FINITE)


@settings(max_examples=300, deadline=None)
@given(
    mode_i=st.integers(0, len(MODES) - 1),
    values=st.lists(finite, min_size=7, max_size=7),
    bad=st.lists(st.tuples(st.integers(0, 6), non_finite), min_size=1, max_size=7),
)
def test_property_any_non_finite_input_gives_exactly_zero(
    mode_i: int, values: list[float], bad: list[tuple[int, float]]
) -> None:
    """Whatever the finite values around it, one or more non-finite inputs (at the first
    call or later) give exactly (0.0, 0.0)."""
    mode, gamma = MODES[mode_i]
    ctl = Controller(Config(), mode, gamma, 1e-3)
    rest = MotorMeasurement(0.0, 0.0, 0.0)
    v = dict(zip(FIELDS, values, strict=True))
    for i, x in bad:
        v[FIELDS[i]] = x
    assert _call(ctl, v) == (0.0, 0.0)  # as the first call
    ctl.update(0.0, rest, rest)
    assert _call(ctl, v) == (0.0, 0.0)  # mid-trial


@settings(max_examples=300, deadline=None)
@given(
    mode_i=st.integers(0, len(MODES) - 1),
    values=st.lists(st.floats(-1e6, 1e6, allow_nan=False), min_size=4, max_size=4),
    bad_i=st.integers(0, 3),
    bad=non_finite,
)
def test_property_allocator_refuses_non_finite_inputs(mode_i: int, values: list[float], bad_i: int, bad: float) -> None:
    mode, gamma = MODES[mode_i]
    alloc = TorqueAllocator(Config(), mode, gamma)
    values[bad_i] = bad
    assert alloc.allocate(*values) == (0.0, 0.0)


@settings(max_examples=300, deadline=None)
@given(values=st.lists(st.floats(-1e300, 1e300, allow_nan=False), min_size=4, max_size=4))
def test_property_allocator_output_is_finite_and_within_the_limits(values: list[float]) -> None:
    """Finite but absurd inputs (an overflow inside) never give NaN or more than the limit."""
    alloc = TorqueAllocator(Config(), "dma", 0.3)
    tau_s, tau_r = alloc.allocate(*values)
    assert math.isfinite(tau_s) and math.isfinite(tau_r)
    assert abs(tau_s) <= alloc.limit_sun_nm and abs(tau_r) <= alloc.limit_ring_nm


def test_cycle_data_complete() -> None:
    m = MotorMeasurement(1.0, 2.0, 3.0)
    assert cycle_data_complete(0.0, m, m)
    assert not cycle_data_complete(0.0, None, m)
    assert not cycle_data_complete(math.nan, m, m)
    assert not cycle_data_complete(0.0, m, MotorMeasurement(1.0, math.inf, 3.0))
    # +inf and −inf in different fields sum to NaN: still refused
    assert not cycle_data_complete(math.inf, m, MotorMeasurement(-math.inf, 0.0, 0.0))
