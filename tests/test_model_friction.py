"""Drive-train friction reduced to the tip (MODEL.md §1)."""

from __future__ import annotations

import pytest

from dmadrive.model import ActuatorParams, MotorParams
from dmadrive.model.friction import single_drive_tip_friction, tip_coulomb_n, tip_damping_n_s_per_m, tip_friction

BENCH = ActuatorParams()
L = 0.34


def test_sda_sun_matches_model_md_figures() -> None:
    # MODEL.md: "for SDA-sun about 57 N·s/m and 17 N at the tip"
    f = tip_friction(BENCH, L, 0.0)
    assert f.damping_n_s_per_m == pytest.approx(57.2, abs=0.1)
    assert f.coulomb_n == pytest.approx(16.6, abs=0.1)


def test_sda_ring_is_the_ring_path_alone() -> None:
    f = tip_friction(BENCH, L, 1.0)
    n_r = BENCH.ring.reduction
    assert f.damping_n_s_per_m == pytest.approx(BENCH.ring.viscous_nms * n_r**2 / L**2)
    assert f.coulomb_n == pytest.approx(BENCH.ring.coulomb_nm * n_r / L)


def test_power_balance_at_any_gamma() -> None:
    # the tip force times tip speed equals the power the motors' friction absorbs
    gamma, tip_speed = 0.3, 0.7
    link_speed = tip_speed / L
    w_s = (1 - gamma) * link_speed / BENCH.sun.r
    w_r = gamma * link_speed / BENCH.ring.r
    viscous_power = BENCH.sun.viscous_nms * w_s**2 + BENCH.ring.viscous_nms * w_r**2
    coulomb_power = BENCH.sun.coulomb_nm * abs(w_s) + BENCH.ring.coulomb_nm * abs(w_r)
    assert tip_damping_n_s_per_m(BENCH, L, gamma) * tip_speed**2 == pytest.approx(viscous_power)
    assert tip_coulomb_n(BENCH, L, gamma) * tip_speed == pytest.approx(coulomb_power)


def test_frictionless_motors_give_no_tip_friction() -> None:
    act = ActuatorParams(MotorParams(1e-5, 100, 0.0, 0.0), MotorParams(1e-5, 200, 0.0, 0.0))
    f = tip_friction(act, L, 0.5)
    assert (f.damping_n_s_per_m, f.coulomb_n) == (0.0, 0.0)


def test_single_drive() -> None:
    f = single_drive_tip_friction(1e-4, 0.02, 100.0, 0.5)
    assert f.damping_n_s_per_m == pytest.approx(1e-4 * 100**2 / 0.25)
    assert f.coulomb_n == pytest.approx(0.02 * 100 / 0.5)


def test_bad_link_length_is_named() -> None:
    with pytest.raises(ValueError, match="link length: must be > 0, got 0"):
        tip_friction(BENCH, 0.0, 0.5)
