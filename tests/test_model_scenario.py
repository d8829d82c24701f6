"""The 1-DOF robot of each mode (MODEL.md §1, §3)."""

from __future__ import annotations

import pytest

from dmadrive.model import ActuatorParams, LinkParams, Mode, TargetParams, gamma_opt
from dmadrive.model.friction import tip_friction
from dmadrive.model.scenario import bench_case, falling_mass_case, mode_gamma, run_case, single_drive_case

ACT, LINK = ActuatorParams(), LinkParams()


def _m_r(j_ref: float) -> float:
    return (LINK.inertia_kgm2 + j_ref) / LINK.length_m**2


def test_effective_masses_of_the_modes() -> None:
    j_s = ACT.sun.inertia_kgm2 * ACT.sun.reduction**2
    j_r = ACT.ring.inertia_kgm2 * ACT.ring.reduction**2
    assert bench_case(ACT, LINK, Mode.SDA_SUN).robot_mass_kg == pytest.approx(_m_r(j_s))
    assert bench_case(ACT, LINK, Mode.SDA_RING).robot_mass_kg == pytest.approx(_m_r(j_r))
    assert bench_case(ACT, LINK, Mode.DMA).robot_mass_kg == pytest.approx(_m_r(1 / (1 / j_s + 1 / j_r)))
    # the DMA is lighter than either SDA, SDA-sun lighter than SDA-ring (MODEL.md §4)
    dma, sun, ring = (bench_case(ACT, LINK, m).robot_mass_kg for m in Mode)
    assert dma < sun < ring


def test_dma_gamma_default_and_friction() -> None:
    case = bench_case(ACT, LINK, "dma")
    assert case.gamma == pytest.approx(gamma_opt(ACT))
    f = tip_friction(ACT, LINK.length_m, case.gamma)
    assert (case.damping_n_s_per_m, case.coulomb_n) == pytest.approx((f.damping_n_s_per_m, f.coulomb_n))
    assert not case.gravity
    off = bench_case(ACT, LINK, "dma", gamma=0.5, friction=False)
    assert (off.damping_n_s_per_m, off.coulomb_n, off.gamma) == (0.0, 0.0, 0.5)


def test_sda_modes_fix_gamma() -> None:
    assert mode_gamma(ACT, "sda-sun") == 0.0
    assert mode_gamma(ACT, "sda-ring") == 1.0
    with pytest.raises(ValueError, match="gamma: applies to mode dma only"):
        bench_case(ACT, LINK, "sda-sun", gamma=0.2)
    with pytest.raises(ValueError, match=r"gamma: must be within \[0, 1\], got 1.5"):
        bench_case(ACT, LINK, "dma", gamma=1.5)


def test_payload_adds_at_the_tip() -> None:
    heavy = bench_case(ACT, LinkParams(payload_kg=2.0), "dma")
    assert heavy.robot_mass_kg == pytest.approx(bench_case(ACT, LINK, "dma").robot_mass_kg + 2.0)


def test_bench_gravity_is_the_payload_weight() -> None:
    case = bench_case(ACT, LinkParams(payload_kg=3.0), "dma", gravity=True)
    assert case.gravity and case.weight_n == pytest.approx(3.0 * 9.80665)
    assert bench_case(ACT, LINK, "dma").weight_n is None
    assert falling_mass_case(5.0).weight_n is None  # the whole mass falls


def test_single_drive() -> None:
    case = single_drive_case(LINK, 2e-5, 100.0, viscous_nms=1e-4, coulomb_nm=0.01)
    assert case.robot_mass_kg == pytest.approx(_m_r(2e-5 * 100**2))
    assert case.damping_n_s_per_m == pytest.approx(1e-4 * 100**2 / LINK.length_m**2)
    assert case.coulomb_n == pytest.approx(0.01 * 100 / LINK.length_m)
    assert single_drive_case(LINK, 2e-5, 100.0).coulomb_n == 0.0
    with pytest.raises(ValueError, match="gear ratio: must be > 0"):
        single_drive_case(LINK, 2e-5, 0.0)


def test_falling_mass() -> None:
    case = falling_mass_case(12.0)
    assert (case.robot_mass_kg, case.gravity, case.damping_n_s_per_m, case.coulomb_n) == (12.0, True, 0.0, 0.0)
    with pytest.raises(ValueError, match="mass: must be > 0, got -1"):
        falling_mass_case(-1.0)


def test_run_case_uses_the_case() -> None:
    target = TargetParams(k_h=50e3)
    case = bench_case(ACT, LINK, "sda-sun")
    sim = run_case(case, target, 0.5)
    cf = run_case(case, target, 0.5, model="closed-form")
    free = run_case(bench_case(ACT, LINK, "sda-sun", friction=False), target, 0.5)
    assert sim.model == "simulation" and cf.model == "closed-form"
    assert sim.peak_force_n < free.peak_force_n  # friction takes energy out
    assert cf.peak_force_n == pytest.approx(sim.peak_force_n, rel=0.05)
    with pytest.raises(ValueError, match="model: must be one of"):
        run_case(case, target, 0.5, model="fem")
