"""The motor-side DMA collision model (dmadrive.model.dynamics) against the study's physics
and against independent references (a 1-DOF tip model integrated by scipy's solve_ivp)."""

from __future__ import annotations

import dataclasses as dc
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from dmadrive.model import (
    STANDARD_GRAVITY_M_S2,
    ActuatorParams,
    LinkParams,
    Mode,
    TargetParams,
    gamma_opt,
    mass_matrix,
    motor_speeds_rad_s,
)
from dmadrive.model.dynamics import DmaDynamics, DmaState, simulate_passive_collision

ACT, LINK, TARGET = ActuatorParams(), LinkParams(), TargetParams()
V0 = 0.4


def frictionless(act: ActuatorParams = ACT) -> ActuatorParams:
    return ActuatorParams(
        dc.replace(act.sun, coulomb_nm=0.0, viscous_nms=0.0),
        dc.replace(act.ring, coulomb_nm=0.0, viscous_nms=0.0),
        act.carrier_inertia_kgm2,
    )


def peak(
    mode: str,
    gamma0: float | None = None,
    act: ActuatorParams = ACT,
    target: TargetParams = TARGET,
    v0: float = V0,
    link: LinkParams = LINK,
    gravity: bool = False,
) -> float:
    return simulate_passive_collision(
        act, link, target, mode=Mode(mode), v0_m_s=v0, gamma0=gamma0, gravity=gravity
    ).peak_force_n


# ---------------------------------------------------------------- an independent 1-DOF reference
def one_dof_peak(
    m_r: float, c_act: float, f_c: float, target: TargetParams, v0: float, f_g: float = 0.0, t_end: float = 0.3
) -> tuple[float, float, int]:
    """Tip mass m_r with damping c_act and Coulomb force f_c at the tip, against the target;
    switching by solve_ivp's terminal events. Returns (peak F_s, its time, contact phases)."""
    k_d, c_d, k_h, m_h = target.k_d, target.c_d, target.k_h, target.m_h
    y = np.array([0.0, v0, 0.0, 0.0, 0.0])  # x_mr, v, x_h, v_h, layer compression
    t, contact, slip, phases = 0.0, True, 1, 1
    best = (0.0, 0.0)

    def f_env(y: np.ndarray) -> float:
        return k_d * (y[0] - y[2]) + c_d * (y[1] - y[3]) if contact else 0.0

    while t < t_end:
        # rhs and the events are used by this iteration's solve_ivp only, with its slip and contact.
        def rhs(_t: float, y: np.ndarray) -> list[float]:
            f = f_env(y)
            a = 0.0 if slip == 0 else (f_g - f - c_act * y[1] - f_c * slip) / m_r  # noqa: B023
            dl = (y[1] - y[3]) if contact else (-k_d / c_d * y[4] if c_d > 0 else 0.0)  # noqa: B023
            return [y[1] if slip else 0.0, a, y[3], (f - k_h * y[2]) / m_h, dl]  # noqa: B023

        events = []
        if contact:
            events.append(("separate", lambda _t, y: f_env(y), -1))
        else:
            events.append(("touch", lambda _t, y: y[0] - y[2] - y[4], 1))
        if slip:
            events.append(("stop", lambda _t, y: y[1], -slip))
        else:
            events.append(("break+", lambda _t, y: f_g - f_env(y) - f_c, 1))
            events.append(("break-", lambda _t, y: f_g - f_env(y) + f_c, -1))
        fns = []
        for _name, fn, direction in events:
            fn.terminal, fn.direction = True, direction
            fns.append(fn)
        peak_fn = lambda _t, y: y[3]  # noqa: E731
        peak_fn.direction = -1
        sol = solve_ivp(rhs, (t, t_end), y, method="DOP853", rtol=1e-12, atol=1e-15, events=[*fns, peak_fn])
        for tp, yp in zip(sol.t_events[-1], sol.y_events[-1], strict=True):
            if k_h * yp[2] > best[0]:
                best = (k_h * yp[2], tp)
        if sol.status != 1:
            break
        k = min((i for i in range(len(fns)) if len(sol.t_events[i])), key=lambda i: sol.t_events[i][0])
        t, y = float(sol.t_events[k][0]), sol.y_events[k][0].copy()
        name = events[k][0]
        if name == "separate":
            contact, y[4] = False, y[0] - y[2]
        elif name == "touch":
            contact, phases = True, phases + 1
        else:
            y[1] = 0.0
            net = f_g - f_env(y)
            slip = 0 if (name == "stop" and abs(net) <= f_c) else (1 if net > 0 else -1)
    return best[0], best[1], phases


@pytest.mark.parametrize("mode", ["sda-sun", "sda-ring"])
@pytest.mark.parametrize("gravity", [False, True])
def test_locked_modes_agree_with_the_one_dof_reduction(mode: str, gravity: bool) -> None:
    link = dc.replace(LINK, payload_kg=2.0)
    motor = ACT.sun if mode == "sda-sun" else ACT.ring
    l, r = link.length_m, motor.r
    m_r = link.payload_kg + (link.inertia_kgm2 + motor.inertia_kgm2 / r**2) / l**2
    c_act = motor.viscous_nms / r**2 / l**2
    f_c = motor.coulomb_nm / r / l
    f_g = link.payload_kg * STANDARD_GRAVITY_M_S2 if gravity else 0.0
    ref_peak, ref_t, ref_phases = one_dof_peak(m_r, c_act, f_c, TARGET, V0, f_g)
    got = simulate_passive_collision(ACT, link, TARGET, mode=Mode(mode), v0_m_s=V0, gravity=gravity, duration_s=0.3)
    assert got.robot_mass_kg == pytest.approx(m_r, rel=1e-12)
    assert got.peak_force_n == pytest.approx(ref_peak, rel=1e-7)
    assert got.time_to_peak_s == pytest.approx(ref_t, abs=1e-7)
    assert got.contacts == ref_phases > 1  # micro-detachments before the main peak, as in the study


def test_bench_tip_friction_is_the_study_figure() -> None:
    # MODEL.md: SDA-sun friction seen at the tip is about 57 N·s/m and 17 N.
    l, sun = LINK.length_m, ACT.sun
    assert sun.viscous_nms / sun.r**2 / l**2 == pytest.approx(57, abs=1)
    assert sun.coulomb_nm / sun.r / l == pytest.approx(17, abs=0.5)


# ---------------------------------------------------------------- what the study found
def test_effective_masses_match_the_study() -> None:
    for mode, m in (("sda-sun", 14.9), ("sda-ring", 39.7), ("dma", 11.1)):
        r = simulate_passive_collision(ACT, LINK, TARGET, mode=Mode(mode), v0_m_s=V0)
        assert r.robot_mass_kg == pytest.approx(m, abs=0.05)


def test_dma_lower_than_sda_sun_lower_than_sda_ring() -> None:
    dma, sun, ring = peak("dma"), peak("sda-sun"), peak("sda-ring")
    assert dma < sun < ring
    assert peak("dma", 0.1) < sun


def test_gamma_changes_the_peak_through_friction_with_a_shallow_minimum_at_small_gamma() -> None:
    gammas = np.linspace(0.0, 1.0, 11)
    peaks = np.array([peak("dma", g) for g in gammas])
    k = int(np.argmin(peaks))
    assert 0.0 < gammas[k] <= 0.4  # an interior minimum at a small gamma
    assert (peaks.max() - peaks.min()) / peaks.min() < 0.35  # shallow next to SDA-ring's +100 %
    assert np.all(np.diff(peaks[k:]) > 0.0)  # rising toward gamma = 1
    assert peaks[-1] > peaks[0]
    # At gamma = 1 the sun starts at rest and is held by its Coulomb friction at first.
    r = simulate_passive_collision(ACT, LINK, TARGET, mode=Mode.DMA, v0_m_s=V0, gamma0=1.0)
    assert r.sun_speed_rad_s[0] == 0.0 and r.sun_speed_rad_s[1] == 0.0


def test_without_friction_gamma_does_not_change_the_peak() -> None:
    act = frictionless()
    ref = peak("dma", 0.0, act)
    for g in (0.1, gamma_opt(ACT), 0.6, 1.0):
        assert peak("dma", g, act) == pytest.approx(ref, rel=1e-9)
    # ... and it is the collision of the reflected inertia J_out, i.e. SDA-like with that mass.
    assert ref != pytest.approx(peak("sda-sun", act=act), rel=1e-3)


def test_gamma_drifts_during_a_dma_collision() -> None:
    r = simulate_passive_collision(ACT, LINK, TARGET, mode=Mode.DMA, v0_m_s=V0, gamma0=0.6)
    assert r.gamma_s[0] == pytest.approx(0.6)
    moving = np.isfinite(r.gamma_s) & (np.abs(r.tip_speed_m_s) > 0.05)
    assert np.ptp(r.gamma_s[moving]) > 0.1


# ---------------------------------------------------------------- conservation and exactness
def test_energy_is_conserved_without_damping_or_friction_through_separations() -> None:
    act, target = frictionless(), dc.replace(TARGET, c_d=0.0)
    ws, wr = motor_speeds_rad_s(act, V0 / LINK.length_m, 0.3)
    dyn = DmaDynamics(act, LINK, target, initial_state=DmaState(sun_speed_rad_s=ws, ring_speed_rad_s=wr))
    e0 = dyn.energy_j()
    energies = []
    for _ in range(2500):
        dyn.step(1e-4, 0.0, 0.0)
        energies.append(dyn.energy_j())
    assert dyn.contact_phases > 2  # the contact was lost and regained on the way
    assert np.max(np.abs(np.array(energies) - e0)) < 1e-9 * e0


@settings(max_examples=8, deadline=None)
@given(gamma0=st.floats(0.0, 1.0), v0=st.floats(0.05, 1.0))
def test_passive_energy_never_grows(gamma0: float, v0: float) -> None:
    ws, wr = motor_speeds_rad_s(ACT, v0 / LINK.length_m, gamma0)
    dyn = DmaDynamics(ACT, LINK, TARGET, initial_state=DmaState(sun_speed_rad_s=ws, ring_speed_rad_s=wr))
    e = [dyn.energy_j()]
    for _ in range(100):
        dyn.step(2e-3, 0.0, 0.0)
        e.append(dyn.energy_j())
    assert np.all(np.diff(e) <= 1e-12 * e[0])


@settings(max_examples=5, deadline=None)
@given(scale=st.floats(0.2, 3.0), gamma0=st.floats(0.0, 1.0))
def test_without_friction_and_gravity_the_peak_scales_with_speed(scale: float, gamma0: float) -> None:
    act = frictionless()
    assert peak("dma", gamma0, act, v0=scale * V0) == pytest.approx(scale * peak("dma", gamma0, act), rel=1e-8)


def test_step_size_does_not_change_the_trajectory() -> None:
    """The pieces are solved exactly: 1 ms steps, 0.1 ms steps, odd sub-step counts agree."""
    ws, wr = motor_speeds_rad_s(ACT, V0 / LINK.length_m, 0.2)
    start = DmaState(sun_speed_rad_s=ws, ring_speed_rad_s=wr, sun_angle_rad=-0.3, ring_angle_rad=-0.5)
    finals = []
    # 0.12 / 87 s is not a whole number of 0.1 ms sub-steps: it exercises the remainder.
    for dt, substeps in ((1e-3, None), (1e-4, None), (2.5e-3, 7), (1e-3, 1), (0.12 / 87, None)):
        dyn = DmaDynamics(ACT, LINK, TARGET, contact_angle_rad=-0.0025, initial_state=start)
        for _ in range(round(0.12 / dt)):
            dyn.step(dt, 0.0, 0.0, substeps=substeps)
        assert dyn.contact_phases > 1
        s = dyn.state
        finals.append([s.sun_speed_rad_s, s.ring_speed_rad_s, s.plate_position_m * 1e3, s.plate_speed_m_s])
    finals = np.array(finals)
    assert np.max(np.abs(finals - finals[0])) < 1e-8 * np.max(np.abs(finals[0]))


def test_samples_inside_a_step_equal_the_state_at_those_instants() -> None:
    ws, wr = motor_speeds_rad_s(ACT, V0 / LINK.length_m, 0.3)
    start = DmaState(sun_speed_rad_s=ws, ring_speed_rad_s=wr)
    a = DmaDynamics(ACT, LINK, TARGET, initial_state=start)
    b = DmaDynamics(ACT, LINK, TARGET, initial_state=start)
    times = [0.00013, 0.0011, 0.0036, 0.0036001, 0.005]
    got = a.step(5e-3, 0.0, 0.0, sample_times_s=times)
    want, t = [], 0.0
    for ts in times:
        b.step(ts - t, 0.0, 0.0)
        t = ts
        want.append(b.prms_force_n)
    assert any(w > 0 for w in want)
    assert got == pytest.approx(want, rel=1e-9, abs=1e-12)


# ---------------------------------------------------------------- free motion and friction
def test_free_motion_under_constant_torque_follows_the_mass_matrix() -> None:
    act = frictionless()
    dyn = DmaDynamics(act, LINK, TARGET, contact_angle_rad=10.0)
    tau = np.array([0.01, -0.004])
    t = 0.05
    dyn.step(t, *tau)
    acc = np.linalg.solve(mass_matrix(act, LINK.inertia_kgm2), tau)
    s = dyn.state
    assert [s.sun_speed_rad_s, s.ring_speed_rad_s] == pytest.approx(acc * t, rel=1e-10)
    assert [s.sun_angle_rad, s.ring_angle_rad] == pytest.approx(0.5 * acc * t * t, rel=1e-10)


def test_coulomb_friction_holds_below_its_limit_without_chattering() -> None:
    dyn = DmaDynamics(ACT, LINK, TARGET, contact_angle_rad=10.0, record_events=True)
    for _ in range(50):
        dyn.step(1e-3, 0.5 * ACT.sun.coulomb_nm, 0.0)
    s = dyn.state
    assert (s.sun_speed_rad_s, s.ring_speed_rad_s, s.sun_angle_rad, s.ring_angle_rad) == (0.0, 0.0, 0.0, 0.0)
    assert dyn.sun_mode == dyn.ring_mode == "stuck"
    # Above the limit the sun turns; the ring stays held by its own friction (exactly at rest).
    dyn.step(0.05, 2.0 * ACT.sun.coulomb_nm, 0.0)
    assert dyn.state.sun_speed_rad_s > 0.0 and dyn.state.ring_speed_rad_s == 0.0


def test_a_coasting_motor_stops_at_the_analytic_instant_and_stays_stopped() -> None:
    # SDA-sun coasting: J ω̇ = −v ω − T_c, stops at t* = (J / v) ln(1 + v ω0 / T_c).
    sun = ACT.sun
    j = sun.inertia_kgm2 + sun.r**2 * LINK.inertia_kgm2
    w0 = 50.0
    t_stop = j / sun.viscous_nms * math.log(1.0 + sun.viscous_nms * w0 / sun.coulomb_nm)
    dyn = DmaDynamics(
        ACT,
        LINK,
        TARGET,
        locked="ring",
        contact_angle_rad=10.0,
        record_events=True,
        initial_state=DmaState(sun_speed_rad_s=w0),
    )
    for _ in range(100):
        dyn.step(1e-3, 0.0, 0.0)
    assert dyn.state.sun_speed_rad_s == 0.0
    assert dyn.events == [(pytest.approx(t_stop, abs=1e-12), "sun stuck")]


def test_a_stuck_motor_breaks_away_when_the_torque_exceeds_coulomb() -> None:
    dyn = DmaDynamics(ACT, LINK, TARGET, locked="ring", contact_angle_rad=10.0, torque_lag_s=1e-3, record_events=True)
    # Torque rises as T_c·2·(1 − e^(−t/τ)): it reaches T_c at t = τ ln 2.
    dyn.step(0.01, 2.0 * ACT.sun.coulomb_nm, 0.0)
    assert dyn.events == [(pytest.approx(1e-3 * math.log(2.0), abs=1e-12), "sun slip+")]


def test_torque_lag_is_first_order() -> None:
    dyn = DmaDynamics(ACT, LINK, TARGET, locked="ring", contact_angle_rad=10.0, torque_lag_s=2e-4)
    dyn.step(3e-4, 0.1, 0.0)
    assert dyn.torques_nm[0] == pytest.approx(0.1 * (1.0 - math.exp(-1.5)), rel=1e-10)


def test_gravity_torque_is_frozen_per_substep_and_converges() -> None:
    act = frictionless()
    j_out = LINK.inertia_kgm2 + act.sun.inertia_kgm2 / act.sun.r**2
    amp = 2.0

    def tau_g(theta: float) -> float:
        return amp * math.cos(theta)

    ref = solve_ivp(lambda _t, y: [y[1], tau_g(y[0]) / j_out], (0, 0.3), [-0.5, 0.0], rtol=1e-12, atol=1e-14)
    errors = []
    for h in (1e-3, 1e-4):
        dyn = DmaDynamics(
            act,
            LINK,
            TARGET,
            locked="ring",
            contact_angle_rad=10.0,
            gravity_torque_fn=tau_g,
            substep_s=h,
            initial_state=DmaState(sun_angle_rad=-0.5 / act.sun.r),
        )
        dyn.step(0.3, 0.0, 0.0)
        errors.append(abs(dyn.link_speed_rad_s - ref.y[1, -1]))
    assert errors[1] < 0.2 * errors[0] and errors[1] < 1e-3 * abs(ref.y[1, -1])
    const = DmaDynamics(act, LINK, TARGET, locked="ring", contact_angle_rad=10.0, gravity_torque_fn=0.7)
    const.step(0.1, 0.0, 0.0)
    assert const.link_speed_rad_s == pytest.approx(0.7 / j_out * 0.1, rel=1e-10)


# ---------------------------------------------------------------- contact switching
def test_separation_when_the_force_would_turn_negative_not_when_the_layer_is_relaxed() -> None:
    dyn = DmaDynamics(
        ACT,
        LINK,
        TARGET,
        locked="ring",
        record_events=True,
        initial_state=DmaState(sun_speed_rad_s=V0 / LINK.length_m / ACT.sun.r),
    )
    layer_at_separation = []
    while not any(e[1] == "separate" for e in dyn.events):
        was = dyn.in_contact
        dyn.step(1e-4, 0.0, 0.0)
        if was and not dyn.in_contact:
            layer_at_separation.append(dyn.state.layer_compression_m)
    assert dyn.contact_force_n == 0.0
    assert layer_at_separation and layer_at_separation[0] > 0.0  # still compressed when it lets go


def test_contact_force_trace_is_never_negative_and_sub_peaks_precede_the_main_peak() -> None:
    r = simulate_passive_collision(ACT, LINK, TARGET, mode=Mode.SDA_SUN, v0_m_s=V0)
    assert np.all(r.contact_force_n >= 0.0)
    assert r.contacts > 1
    first_separation = next(t for t, e in r.events if e == "separate")
    assert first_separation < r.time_to_peak_s
    assert r.peak_force_n == pytest.approx(r.force_n.max(), rel=1e-4)  # the trace is sampled
    assert r.peak_force_n >= r.force_n.max()


def test_first_contact_is_located_exactly() -> None:
    d, v = 2e-3, 0.3
    act = frictionless()
    dyn = DmaDynamics(
        act,
        LINK,
        TARGET,
        locked="ring",
        contact_angle_rad=0.0,
        initial_state=DmaState(
            sun_angle_rad=-d / LINK.length_m / act.sun.r, sun_speed_rad_s=v / LINK.length_m / act.sun.r
        ),
    )
    dyn.step(1e-3, 0.0, 0.0)
    assert dyn.first_contact_t_s is None and not dyn.in_contact
    dyn.step(1e-2, 0.0, 0.0)
    assert dyn.first_contact_t_s == pytest.approx(d / v, abs=1e-12)
    assert dyn.first_contact_state.sun_speed_rad_s == pytest.approx(v / LINK.length_m / act.sun.r)


# ---------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"mode": "dma", "v0_m_s": 0.0}, "v0_m_s"),
        ({"mode": "dma", "v0_m_s": 0.4, "gamma0": 1.5}, "gamma0"),
        ({"mode": "sda", "v0_m_s": 0.4}, "sda"),
        ({"mode": "dma", "v0_m_s": 0.4, "duration_s": -1.0}, "duration_s"),
    ],
)
def test_bad_collision_input_names_the_problem(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        simulate_passive_collision(ACT, LINK, TARGET, **kwargs)


def test_bad_dynamics_input_names_the_problem() -> None:
    with pytest.raises(ValueError, match="locked"):
        DmaDynamics(ACT, LINK, TARGET, locked="carrier")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"target\.k_h"):
        DmaDynamics(ACT, LINK, dc.replace(TARGET, k_h=-1.0))
    with pytest.raises(ValueError, match="torque_lag_s"):
        DmaDynamics(ACT, LINK, TARGET, torque_lag_s=-1.0)
    dyn = DmaDynamics(ACT, LINK, TARGET, contact_angle_rad=1.0)
    with pytest.raises(ValueError, match="outside the step"):
        dyn.step(1e-3, 0.0, 0.0, sample_times_s=[0.002])
    with pytest.raises(ValueError, match="dt_s"):
        dyn.step(0.0, 0.0, 0.0)
