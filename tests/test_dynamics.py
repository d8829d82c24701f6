"""The motor-side DMA collision model (dmadrive.model.dynamics) against the study's physics."""

from __future__ import annotations

import dataclasses as dc

import numpy as np
import pytest

from dmadrive.model import ActuatorParams, LinkParams, Mode, TargetParams, gamma_opt, motor_speeds_rad_s
from dmadrive.model.dynamics import DmaDynamics, DmaState, simulate_passive_collision

ACT, LINK, TARGET = ActuatorParams(), LinkParams(), TargetParams()
V0 = 0.4


def frictionless(act: ActuatorParams) -> ActuatorParams:
    return ActuatorParams(
        dc.replace(act.sun, coulomb_nm=0.0, viscous_nms=0.0),
        dc.replace(act.ring, coulomb_nm=0.0, viscous_nms=0.0),
        act.carrier_inertia_kgm2,
    )


def peak(mode: str, gamma0: float | None = None, act: ActuatorParams = ACT, target: TargetParams = TARGET) -> float:
    return simulate_passive_collision(act, LINK, target, mode=Mode(mode), v0_m_s=V0, gamma0=gamma0).peak_force_n


def test_effective_masses_match_the_study() -> None:
    for mode, m in (("sda-sun", 14.9), ("sda-ring", 39.7), ("dma", 11.1)):
        r = simulate_passive_collision(ACT, LINK, TARGET, mode=Mode(mode), v0_m_s=V0)
        assert r.robot_mass_kg == pytest.approx(m, abs=0.05)


def test_dma_lower_than_sda_sun_lower_than_sda_ring() -> None:
    dma, sun, ring = peak("dma", 0.2), peak("sda-sun"), peak("sda-ring")
    assert dma < sun < ring


def test_gamma_changes_the_peak_through_friction_with_a_shallow_minimum_at_small_gamma() -> None:
    gammas = np.linspace(0.0, 1.0, 11)
    peaks = np.array([peak("dma", g) for g in gammas])
    k = int(np.argmin(peaks))
    assert 0.0 < gammas[k] <= 0.4  # interior minimum at a small gamma
    assert (peaks.max() - peaks.min()) / peaks.min() < 0.35  # shallow compared with SDA-ring's +100 %
    assert np.all(np.diff(peaks[k:]) > 0.0)  # rising toward gamma = 1
    assert peaks[-1] > peaks[0]


def test_without_friction_gamma_does_not_change_the_peak() -> None:
    act = frictionless(ACT)
    ref = peak("dma", 0.0, act)
    for g in (0.1, gamma_opt(ACT), 0.6, 1.0):
        assert peak("dma", g, act) == pytest.approx(ref, rel=1e-9)


def test_energy_is_conserved_without_damping_or_friction_through_separations() -> None:
    act, target = frictionless(ACT), dc.replace(TARGET, c_d=0.0)
    ws, wr = motor_speeds_rad_s(act, V0 / LINK.length_m, 0.3)
    dyn = DmaDynamics(act, LINK, target, initial_state=DmaState(sun_speed_rad_s=ws, ring_speed_rad_s=wr))
    e0 = dyn.energy_j()
    energies = []
    for _ in range(2500):
        dyn.step(1e-4, 0.0, 0.0)
        energies.append(dyn.energy_j())
    assert dyn.contact_phases > 2  # the contact was lost and regained on the way
    assert np.max(np.abs(np.array(energies) - e0)) < 1e-9 * e0
