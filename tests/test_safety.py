"""ISO/TS 15066 body regions, permissible speed and limit checks (MODEL.md §5)."""

from __future__ import annotations

import math

import pytest

from dmadrive.errors import UserError
from dmadrive.model import TargetParams
from dmadrive.model.collision import simulate_collision
from dmadrive.safety import (
    BODY_REGIONS,
    body_region,
    check_peak,
    permissible_speed_m_s,
    reduced_mass_kg,
    region_target,
    simulated_permissible_speed_m_s,
)


def test_table_a2() -> None:
    assert len(BODY_REGIONS) == 12
    hand = body_region("hand")
    assert (hand.stiffness_n_per_m, hand.effective_mass_kg, hand.quasi_static_limit_n) == (75_000.0, 0.6, 140.0)
    assert body_region("chest").stiffness_n_per_m == 25_000.0
    assert body_region("lower-leg").effective_mass_kg == 75.0


def test_transient_limit_is_twice_except_skull_and_face() -> None:
    for region in BODY_REGIONS.values():
        factor = 1.0 if region.name in ("skull", "face") else 2.0
        assert region.transient_limit_n == factor * region.quasi_static_limit_n
    assert body_region("skull").transient_limit_n == 130.0


def test_names_are_forgiving_about_case_and_separators() -> None:
    assert body_region("Upper_Arm").name == "upper-arm"
    assert body_region(" lower leg ").name == "lower-leg"


def test_unknown_region_lists_the_valid_names() -> None:
    with pytest.raises(UserError) as info:
        body_region("knee")
    message = str(info.value)
    assert "'knee'" in message and "\n" not in message
    for name in BODY_REGIONS:
        assert name in message


def test_permissible_speed_formula() -> None:
    # skull, m_R = 5 kg: μ = 1/(1/4.4 + 1/5), v = 130 / √(μ · 150 000)
    mu = 1.0 / (1 / 4.4 + 1 / 5.0)
    assert reduced_mass_kg(4.4, 5.0) == pytest.approx(mu)
    assert permissible_speed_m_s(body_region("skull"), 5.0) == pytest.approx(130.0 / math.sqrt(mu * 150_000.0))
    # a heavier robot may go slower, never faster
    hand = body_region("hand")
    assert permissible_speed_m_s(hand, 20.0) < permissible_speed_m_s(hand, 5.0)


def test_energy_behind_the_formula() -> None:
    # at the permissible speed the reduced mass's kinetic energy fills the spring K to F_max
    region, m_r = body_region("chest"), 12.0
    v = permissible_speed_m_s(region, m_r)
    energy = 0.5 * reduced_mass_kg(region.effective_mass_kg, m_r) * v**2
    assert energy == pytest.approx(region.transient_limit_n**2 / (2 * region.stiffness_n_per_m))


def test_check_peak() -> None:
    hand = body_region("hand")
    assert check_peak(279.0, hand).within_limit
    over = check_peak(281.0, hand)
    assert not over.within_limit and over.limit_n == 280.0 and over.ratio == pytest.approx(281 / 280)
    assert check_peak(139.0, hand, transient=False).limit_n == 140.0
    with pytest.raises(UserError, match="peak force"):
        check_peak(float("nan"), hand)


def test_region_target_keeps_the_soft_layer() -> None:
    t = region_target(body_region("abdomen"), TargetParams(k_h=1.0, m_h=0.5, k_d=2e5, c_d=20.0))
    assert (t.k_h, t.m_h, t.k_d, t.c_d) == (10_000.0, 0.5, 2e5, 20.0)


def test_simulated_speed_reaches_the_limit_linear_case() -> None:
    # without gravity the peak is proportional to the speed: one run predicts the answer
    region, m_r = body_region("hand"), 5.0
    v = simulated_permissible_speed_m_s(m_r, region)
    target = region_target(region)
    at_one = simulate_collision(m_r, target, 1.0).peak_force_n
    assert v == pytest.approx(region.transient_limit_n / at_one, rel=1e-6)


def test_simulated_speed_with_gravity() -> None:
    region, m_r = body_region("back"), 5.0
    v = simulated_permissible_speed_m_s(m_r, region, gravity=True)
    peak = simulate_collision(m_r, region_target(region), v, gravity=True).peak_force_n
    assert peak == pytest.approx(region.transient_limit_n, rel=1e-3)
    # the weight helps: a falling mass must arrive slower than a horizontal one
    assert v < simulated_permissible_speed_m_s(m_r, region)


def test_simulated_speed_zero_when_the_weight_alone_exceeds_the_limit() -> None:
    # 20 kg set down on the skull target: about twice its weight, 390 N > 130 N
    assert simulated_permissible_speed_m_s(20.0, body_region("skull"), gravity=True) == 0.0
