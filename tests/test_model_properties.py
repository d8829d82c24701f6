"""Properties of the physics (issue 2 §5), checked with hypothesis."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dmadrive.model import (
    ActuatorParams,
    MotorParams,
    PaddingParams,
    TargetParams,
    gamma_opt,
    mass_matrix,
    motor_speeds_rad_s,
)
from dmadrive.model.collision import closed_form_collision, collision_energy_j, simulate_collision
from dmadrive.model.inertia import reflected_inertia_kgm2
from dmadrive.model.params import Mode
from dmadrive.model.sweep import sweep_collisions

FAST = settings(max_examples=25, deadline=None)
SLOW = settings(max_examples=8, deadline=None)

masses = st.floats(5.0, 20.0)
stiffnesses = st.floats(10_000.0, 150_000.0)
speeds = st.floats(0.05, 1.5)


@st.composite
def actuators(draw) -> ActuatorParams:
    def motor() -> MotorParams:
        return MotorParams(draw(st.floats(1e-6, 1e-4)), draw(st.floats(20.0, 1000.0)), 0.0, 0.0)

    return ActuatorParams(motor(), motor(), draw(st.floats(0.0, 0.05)))


@SLOW
@given(mass=masses, k_h=stiffnesses, v0=speeds, m_h=st.floats(0.2, 1.0), k_d=st.floats(1e5, 1e6), gravity=st.booleans())
def test_contact_conserves_energy_without_damping_and_friction(mass, k_h, v0, m_h, k_d, gravity) -> None:
    target = TargetParams(k_h=k_h, m_h=m_h, k_d=k_d, c_d=0.0)
    r = simulate_collision(mass, target, v0, gravity=gravity)
    e = collision_energy_j(mass, target, r, gravity=gravity)
    scale = 0.5 * mass * v0**2 + mass * 9.81 * float(np.ptp(r.robot_position_m))
    assert np.max(np.abs(e - e[0])) <= 1e-6 * scale
    assert r.contacts >= 1


@FAST
@given(act=actuators(), gamma=st.floats(-0.5, 1.5), force_n=st.floats(-500.0, 500.0), length_m=st.floats(0.1, 1.0))
def test_output_inertia_does_not_depend_on_gamma(act, gamma, force_n, length_m) -> None:
    # With both motors free the output answers a contact torque through uᵀ M⁻¹ u whatever
    # the motors' speed split γ: J_out = J_o + (R_S²/J_S + R_R²/J_R)⁻¹.
    j_o = act.carrier_inertia_kgm2 + 0.087
    m = mass_matrix(act, j_o)
    u = np.array([act.sun.r, act.ring.r])
    q_dot = np.array(motor_speeds_rad_s(act, 1.0, gamma))
    torque = -force_n * length_m
    q_ddot = np.linalg.solve(m, u * torque)  # eq. (2) without friction or motor torque
    j_out = j_o + reflected_inertia_kgm2(act, Mode.DMA)
    assert u @ q_ddot == pytest.approx(torque / j_out, rel=1e-9, abs=1e-12)
    assert u @ q_dot == pytest.approx(1.0)  # the split γ only changes the internal motion


@FAST
@given(act=actuators(), gamma=st.floats(-1.0, 2.0), link_speed=st.floats(0.1, 10.0))
def test_gamma_opt_minimises_kinetic_energy(act, gamma, link_speed) -> None:
    m = mass_matrix(act, 0.087)

    def kinetic(g: float) -> float:
        q_dot = np.array(motor_speeds_rad_s(act, link_speed, g))
        return 0.5 * q_dot @ m @ q_dot

    best = kinetic(gamma_opt(act))
    assert best <= kinetic(gamma) * (1 + 1e-12)
    assert kinetic(gamma_opt(act) + 1e-3) >= best and kinetic(gamma_opt(act) - 1e-3) >= best


@FAST
@given(mass=masses, k_h=stiffnesses, v0=speeds, scale=st.floats(0.1, 10.0), c_act=st.floats(0.0, 100.0))
def test_peak_scales_exactly_with_speed_without_gravity_and_friction(mass, k_h, v0, scale, c_act) -> None:
    r = sweep_collisions(mass, k_h, np.array([v0, scale * v0]), c_act_n_s_per_m=c_act)
    assert r.peak_force_n[1] == pytest.approx(scale * r.peak_force_n[0], rel=1e-8)
    assert r.time_to_peak_s[1] == pytest.approx(r.time_to_peak_s[0], rel=1e-8)


@SLOW
@given(mass=masses, k_h=stiffnesses, v0=speeds, scale=st.floats(0.1, 10.0))
def test_simulation_peak_scales_with_speed(mass, k_h, v0, scale) -> None:
    target = TargetParams(k_h=k_h)
    a = simulate_collision(mass, target, v0)
    b = simulate_collision(mass, target, scale * v0)
    assert b.peak_force_n == pytest.approx(scale * a.peak_force_n, rel=1e-6)


@FAST
@given(
    mass=st.floats(5.0, 19.9),
    k_h=st.floats(10_000.0, 149_000.0),
    dm=st.floats(0.05, 15.0),
    dk=st.floats(500.0, 140_000.0),
    v0=speeds,
)
def test_more_mass_or_stiffness_raises_a_horizontal_peak(mass, k_h, dm, dk, v0) -> None:
    # Over the study's range (5-20 kg, 10-150 kN/m). The bases stop short of the top so
    # that the clamped step is always a real one (>= 0.05 kg, >= 500 N/m): a base of
    # 19.999999999999996 kg stepped to 20.0 gives peaks that differ only in rounding.
    m2, k2 = min(mass + dm, 20.0), min(k_h + dk, 150_000.0)
    assert m2 >= mass + 0.05 and k2 >= k_h + 500.0
    r = sweep_collisions(np.array([mass, m2, mass]), np.array([k_h, k_h, k2]), v0)
    assert r.peak_force_n[1] > r.peak_force_n[0]
    assert r.peak_force_n[2] > r.peak_force_n[0]


@FAST
@given(mass=masses, k_h=stiffnesses, v0=speeds, k_r=st.floats(1e3, 1e8), gravity=st.booleans())
def test_padding_never_raises_the_closed_form_peak(mass, k_h, v0, k_r, gravity) -> None:
    target = TargetParams(k_h=k_h)
    bare = closed_form_collision(mass, target, v0, gravity=gravity)
    padded = closed_form_collision(mass, target, v0, gravity=gravity, padding=PaddingParams(k_r))
    assert padded.peak_force_n <= bare.peak_force_n * (1 + 1e-12)


@FAST
@given(mass=masses, k_h=stiffnesses, v0=speeds, k_r=st.floats(1e3, 1.5e5))
def test_soft_padding_never_raises_a_horizontal_simulated_peak(mass, k_h, v0, k_r) -> None:
    # Soft: k_r up to about half of k_d. A stiffer padding can raise the two-mass peak by
    # ~1 %, a padding damping below c_d lowers c_c and raises it more, and a slow falling
    # mass (peak near 2 m g whatever the springs) by ~0.1 % (docs/model.md).
    r = sweep_collisions(mass, k_h, v0)
    p = sweep_collisions(mass, k_h, v0, padding=PaddingParams(k_r))
    assert float(p.peak_force_n) <= float(r.peak_force_n) * (1 + 1e-9)
