"""Trajectory, allocation by mode and γ, gains, cut-off and the closed loop on the synthetic bench."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dmadrive.config import Config
from dmadrive.control import (
    ApproachTrajectory,
    Controller,
    MotorMeasurement,
    TorqueAllocator,
    TorqueCutoff,
    friction_torque_nm,
    gains_for_period,
    gravity_torque_nm,
    mode_gamma,
    torque_limit_nm,
)
from dmadrive.errors import UserError
from dmadrive.model.inertia import gamma_opt, mass_matrix
from dmadrive.model.params import STANDARD_GRAVITY_M_S2, Mode

from .test_control_synthetic import run_trial

PERIODS_S = (1e-3, 2e-3, 5e-3)
MODES = (("sda-sun", None), ("sda-ring", None), ("dma", 0.0), ("dma", 0.2), ("dma", 0.5), ("dma", 0.8), ("dma", 1.0))


# ---------------------------------------------------------------- trajectory


@settings(max_examples=60, deadline=None)
@given(
    speed=st.floats(0.05, 1.0),
    start=st.floats(-1.5, -0.2),
    cruise=st.floats(0.01, 0.05),
)
def test_trajectory_reaches_speed_at_contact_and_never_exceeds_it(speed: float, start: float, cruise: float) -> None:
    l = 0.34
    traj = ApproachTrajectory(
        start, 0.0, l, speed, cruise_distance_m=cruise, cutoff_distance_m=0.002, max_accel_rad_s2=1e3
    )
    v = speed / l
    assert traj.sample(0.0) == (start, 0.0, 0.0)
    assert traj.sample(-1.0) == (start, 0.0, 0.0)
    theta_c, speed_c, accel_c = traj.sample(traj.t_contact_s)
    assert theta_c == pytest.approx(0.0, abs=1e-12)
    assert speed_c == pytest.approx(v, rel=1e-12) and accel_c == 0.0
    ts = np.linspace(0.0, traj.t_contact_s + 0.05, 4001)
    samples = np.array([traj.sample(t) for t in ts])
    assert np.all(samples[:, 1] <= v * (1 + 1e-12))
    assert np.all(samples[:, 1] >= 0.0)
    assert np.all(np.diff(samples[:, 1]) >= -1e-12)  # monotonic speed
    assert np.all(np.abs(samples[:, 2]) <= traj.peak_accel_rad_s2 * (1 + 1e-9))
    # constant speed over the whole cruise stretch before contact
    cruise_start = traj.t_contact_s - cruise / speed
    assert np.all(np.abs(samples[ts >= cruise_start + 1e-9, 1] - v) < 1e-12)
    # the three are consistent: θ̇ = dθ/dt, θ̈ = dθ̇/dt (central differences)
    h = 1e-6
    for t in np.linspace(1e-4, traj.t_contact_s, 17):
        (a0, s0, _), (a1, s1, _) = traj.sample(t - h), traj.sample(t + h)
        _, s, acc = traj.sample(t)
        assert (a1 - a0) / (2 * h) == pytest.approx(s, rel=1e-5, abs=1e-8)
        assert (s1 - s0) / (2 * h) == pytest.approx(acc, rel=1e-4, abs=1e-6)


def test_trajectory_cutoff_point_lies_on_the_cruise() -> None:
    traj = ApproachTrajectory(-0.6, 0.0, 0.34, 0.4, cutoff_distance_m=0.002)
    theta, speed, _ = traj.sample(traj.t_cutoff_s)
    assert theta == pytest.approx(traj.cutoff_angle_rad, abs=1e-12)
    assert traj.cutoff_angle_rad == pytest.approx(-0.002 / 0.34)
    assert speed == pytest.approx(0.4 / 0.34)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(start_angle_rad=0.1), "bench.contact_angle_rad"),
        (dict(speed_m_s=0.0), "experiment.speed_m_s"),
        (dict(speed_m_s=1.5), "experiment.speed_m_s"),  # needs too much acceleration
        (dict(cutoff_distance_m=0.06), "experiment.cutoff_distance_m"),
        (dict(link_length_m=-1.0), "bench.link_length_m"),
    ],
)
def test_trajectory_refuses_bad_input_naming_it(kwargs: dict, field: str) -> None:
    args = dict(start_angle_rad=-0.6, contact_angle_rad=0.0, link_length_m=0.34, speed_m_s=0.4)
    args.update(kwargs)
    with pytest.raises(UserError, match=field.replace(".", r"\.")):
        ApproachTrajectory(**args)


# ---------------------------------------------------------------- modes, gains, gravity


def test_mode_gamma() -> None:
    cfg = Config()
    assert mode_gamma(cfg, "sda-sun", None) == 0.0
    assert mode_gamma(cfg, Mode.SDA_RING, 1.0) == 1.0
    assert mode_gamma(cfg, "dma", None) == pytest.approx(gamma_opt(cfg.actuator.params()))
    assert mode_gamma(cfg, "dma", 0.3) == 0.3
    with pytest.raises(UserError, match="gamma"):
        mode_gamma(cfg, "dma", 1.2)
    with pytest.raises(UserError, match="sda-sun"):
        mode_gamma(cfg, "sda-sun", 0.5)
    with pytest.raises(UserError, match="mode"):
        mode_gamma(cfg, "sda-moon", None)


@pytest.mark.parametrize("period_s", PERIODS_S)
def test_pd_gains_give_a_stable_sampled_loop(period_s: float) -> None:
    """A double integrator under the PD computed at each sample and held for one period
    (plus the one-period hold delay the bench adds): all closed-loop poles inside the unit
    circle with margin."""
    g = gains_for_period(period_s)
    t = period_s
    # state [e, ė, u_prev]: the acceleration applied over a period is the one computed a period earlier
    a = np.array([[1.0, t, 0.5 * t * t], [0.0, 1.0, t], [-g.kp_per_s2, -g.kd_per_s, 0.0]])
    rho = max(abs(np.linalg.eigvals(a)))
    assert rho < 0.999
    # continuous equivalent damping stays near critical: the dominant pole's angle per sample is small
    assert g.kp_per_s2 == pytest.approx((g.kd_per_s / 2) ** 2)
    with pytest.raises(UserError, match="period_s"):
        gains_for_period(0.0)


def test_gravity_torque_sign_convention() -> None:
    """Downhill is the direction of motion at the contact angle: at 90° tilt the collision
    is in line with gravity, which then drives the link into the target."""
    assert gravity_torque_nm(Config(), 0.0) == 0.0  # horizontal bench
    cfg = Config(bench=dict(tilt_deg=90.0, payload_kg=2.0, contact_angle_rad=0.1))
    b = cfg.bench
    moment = b.link_mass_kg * b.link_com_m + b.payload_kg * b.link_length_m
    assert gravity_torque_nm(cfg, 0.1) == pytest.approx(moment * STANDARD_GRAVITY_M_S2)
    assert gravity_torque_nm(cfg, 0.1 - math.pi / 2) == pytest.approx(0.0, abs=1e-12)
    half = Config(bench=dict(tilt_deg=30.0, payload_kg=2.0))
    assert gravity_torque_nm(half, -0.3) == pytest.approx(moment * STANDARD_GRAVITY_M_S2 * 0.5 * math.cos(0.3))


# ---------------------------------------------------------------- allocation


@settings(max_examples=80, deadline=None)
@given(
    gamma=st.floats(0.0, 1.0),
    link_accel=st.floats(-5.0, 5.0),
    internal_accel=st.floats(-2.0, 2.0),
    link_speed=st.floats(0.05, 1.2),
)
def test_dma_allocation_inverts_the_model(
    gamma: float, link_accel: float, internal_accel: float, link_speed: float
) -> None:
    """Applied to the model of eq. (2) at the desired speeds, the allocated torques give
    exactly the requested θ̈_L and φ̈; with φ̈ = 0 the motors accelerate in the ratio γ."""
    cfg = Config()
    alloc = TorqueAllocator(cfg, "dma", gamma)
    tau = np.array(alloc.allocate(link_accel, internal_accel, link_speed, 0.0))
    limits = np.array(torque_limit_nm(cfg))
    if np.any(np.abs(tau) >= limits):
        return  # clipped: the model is no longer inverted (checked elsewhere)
    act = cfg.actuator.params()
    w = np.array(alloc.motor_speeds_rad_s(link_speed))
    f = np.array(
        [
            friction_torque_nm(act.sun.coulomb_nm, act.sun.viscous_nms, w[0]),
            friction_torque_nm(act.ring.coulomb_nm, act.ring.viscous_nms, w[1]),
        ]
    )
    qdd = np.linalg.solve(mass_matrix(act, cfg.bench.link_inertia_kgm2), tau - f)
    rs, rr = act.sun.r, act.ring.r
    assert rs * qdd[0] + rr * qdd[1] == pytest.approx(link_accel, abs=1e-9)
    assert rr * qdd[1] - gamma * (rs * qdd[0] + rr * qdd[1]) == pytest.approx(internal_accel, abs=1e-9)
    assert w[1] * rr == pytest.approx(gamma * link_speed)


@pytest.mark.parametrize("mode, driven", [("sda-sun", 0), ("sda-ring", 1)])
def test_sda_allocation_drives_one_motor_and_leaves_the_locked_one_at_zero(mode: str, driven: int) -> None:
    cfg = Config(bench=dict(tilt_deg=20.0))
    alloc = TorqueAllocator(cfg, mode)
    tau = alloc.allocate(3.0, 0.7, 1.0, -0.2)
    assert tau[1 - driven] == 0.0
    act = cfg.actuator.params()
    motor = (act.sun, act.ring)[driven]
    m = mass_matrix(act, cfg.bench.link_inertia_kgm2)[driven, driven]
    expected = (
        m * 3.0 * motor.reduction
        + friction_torque_nm(motor.coulomb_nm, motor.viscous_nms, motor.reduction * 1.0)
        - motor.r * gravity_torque_nm(cfg, -0.2)
    )
    assert tau[driven] == pytest.approx(expected)


def test_gravity_compensation_adds_minus_r_times_gravity_torque() -> None:
    # the same payload (so the same inertia) on a flat and on a tilted bench
    flat, tilted = Config(bench=dict(payload_kg=1.5)), Config(bench=dict(tilt_deg=30.0, payload_kg=1.5))
    for gamma in (0.0, 0.3, 1.0):
        a0 = TorqueAllocator(flat, "dma", gamma).allocate(1.0, 0.0, 0.8, -0.3)
        a1 = TorqueAllocator(tilted, "dma", gamma).allocate(1.0, 0.0, 0.8, -0.3)
        tau_g = gravity_torque_nm(tilted, -0.3)
        assert tau_g > 0.0
        act = tilted.actuator.params()
        assert a1[0] - a0[0] == pytest.approx(-act.sun.r * tau_g)
        assert a1[1] - a0[1] == pytest.approx(-act.ring.r * tau_g)


_finite = st.floats(-1e6, 1e6)


@settings(max_examples=100, deadline=None)
@given(
    mode=st.sampled_from(["sda-sun", "sda-ring", "dma"]),
    times=st.lists(st.floats(0.0, 2.0), min_size=1, max_size=8),
    meas=st.lists(st.tuples(_finite, _finite, _finite, _finite), min_size=8, max_size=8),
)
def test_torques_stay_within_limits_whatever_the_measurements(mode: str, times: list[float], meas: list) -> None:
    cfg = Config()
    ctl = Controller(cfg, mode, None, 1e-3)
    lim_s, lim_r = torque_limit_nm(cfg)
    for t, (ps, vs, pr, vr) in zip(sorted(times), meas, strict=False):  # two independent draws
        ts, tr = ctl.update(t, MotorMeasurement(ps, vs, 0.0), MotorMeasurement(pr, vr, 0.0))
        assert abs(ts) <= lim_s and abs(tr) <= lim_r


def test_torque_limit_respects_the_current_limit() -> None:
    cfg = Config(
        actuator=dict(
            sun=dict(
                inertia_kgm2=1.85e-5,
                reduction=297,
                coulomb_nm=0.019,
                viscous_nms=7.5e-5,
                node_id=1,
                current_limit_a=2.0,
            )
        )
    )
    assert torque_limit_nm(cfg)[0] == pytest.approx(2.0 * 0.0302)


# ---------------------------------------------------------------- cut-off


def test_cutoff_by_distance_latches_and_looks_one_period_ahead() -> None:
    traj = ApproachTrajectory(-0.6, 0.0, 0.34, 0.4, cutoff_distance_m=0.002)
    cut = TorqueCutoff(traj, 1e-3)
    v = traj.link_speed_rad_s
    assert not cut.update(0.1, traj.cutoff_angle_rad - 2 * v * 1e-3, v)
    assert cut.update(0.1, traj.cutoff_angle_rad - 0.5 * v * 1e-3, v)
    assert cut.update(0.2, -0.6, 0.0)  # stays cut whatever comes next
    assert cut.cut_at_s == 0.1


def test_cutoff_by_time_and_planned_contact_as_backstop() -> None:
    traj = ApproachTrajectory(-0.6, 0.0, 0.34, 0.4)
    cut = TorqueCutoff(traj, 1e-3, before_contact_s=0.01)
    t_cut = traj.t_contact_s - 0.01
    assert not cut.update(t_cut - 2e-3, -0.5, 1.0)
    assert cut.update(t_cut - 0.5e-3, -0.5, 1.0)
    lagging = TorqueCutoff(traj, 1e-3)  # by distance, but the link lags far behind
    assert lagging.update(traj.t_contact_s - 0.5e-3, -0.3, 0.0)
    with pytest.raises(UserError, match="cutoff time"):
        TorqueCutoff(traj, 1e-3, before_contact_s=-1.0)


@pytest.mark.parametrize("period_s", PERIODS_S)
@pytest.mark.parametrize("mode, gamma", [("sda-sun", None), ("sda-ring", None), ("dma", 0.2)])
def test_torques_are_zero_from_the_cutoff_distance_to_the_end(mode: str, gamma: float | None, period_s: float) -> None:
    cfg = Config()
    trial = run_trial(cfg, mode, gamma, period_s)
    bench = trial.bench
    gap = np.array(bench.log_gap_m)
    tau = np.abs(np.array(bench.log_tau)).sum(axis=1)
    inside = np.flatnonzero(gap <= cfg.experiment.cutoff_distance_m)
    assert inside.size > 0 and bench.first_contact_s is not None
    # zero from the first sub-step within the cut-off distance to the end of the trial
    assert np.all(tau[inside[0] :] == 0.0)
    assert tau[: inside[0]].max() > 0.0
    # and the cut happens within one period (plus the distance travelled in it) of the cut-off point
    first_zero = np.flatnonzero(tau == 0.0)
    first_zero = first_zero[first_zero > 100][0]
    v_tip = 0.4
    assert gap[first_zero] <= cfg.experiment.cutoff_distance_m + 1.5 * v_tip * period_s


# ---------------------------------------------------------------- closed loop


@pytest.mark.parametrize("mode, gamma", MODES)
def test_closed_loop_keeps_gamma_and_reaches_the_speed(mode: str, gamma: float | None) -> None:
    cfg = Config()
    trial = run_trial(cfg, mode, gamma, 1e-3, after_contact_s=0.02)
    t = np.array(trial.t_s)
    target_gamma = mode_gamma(cfg, mode, gamma)
    tc = trial.controller.trajectory.t_contact_s
    cruise = (t > tc - 0.1) & (t < tc - 0.01)
    measured = np.array(trial.gamma)[cruise]
    assert np.all(np.abs(measured - target_gamma) < 0.005)
    # everywhere in the motion (speed above a tenth of the target), not just in the cruise
    speed = np.array(trial.link_speed_rad_s)
    moving = (speed > 0.1 * 0.4 / 0.34) & (t < tc - 0.01)
    assert np.all(np.abs(np.array(trial.gamma)[moving] - target_gamma) < 0.02)
    # tracking: speed at the cut-off within 1 % of the commanded one; at contact the link has
    # coasted 2 mm under friction, a few percent slower, and never faster
    at_cut = np.flatnonzero(np.array(trial.tau).any(axis=1))[-1]
    assert speed[at_cut] == pytest.approx(0.4 / 0.34, rel=0.01)
    assert 0.94 * 0.4 < trial.contact_speed_m_s < 0.4
    if mode == "sda-sun":
        assert np.all(np.array(trial.tau)[:, 1] == 0.0)
    if mode == "sda-ring":
        assert np.all(np.array(trial.tau)[:, 0] == 0.0)


def test_closed_loop_with_gravity_tracks_as_well() -> None:
    cfg = Config(bench=dict(tilt_deg=40.0, payload_kg=2.0))
    trial = run_trial(cfg, "sda-sun", None, 2e-3, after_contact_s=0.02)
    speed = np.array(trial.link_speed_rad_s)
    at_cut = np.flatnonzero(np.array(trial.tau).any(axis=1))[-1]
    assert speed[at_cut] == pytest.approx(0.4 / 0.34, rel=0.01)
    assert trial.contact_speed_m_s < 0.4


def test_controller_uses_its_first_call_as_start_time_and_position() -> None:
    """Motor encoders need not read zero at the start, and the clock need not start at 0."""
    cfg = Config()
    a = run_trial(cfg, "dma", 0.3, 1e-3, after_contact_s=0.02)
    b = run_trial(cfg, "dma", 0.3, 1e-3, after_contact_s=0.02, t_offset_s=12.5)
    assert np.allclose(a.tau, b.tau)
    ctl = Controller(cfg, "dma", 0.3, 1e-3)
    ctl.update(3.0, MotorMeasurement(1000.0, 0.0, 0.0), MotorMeasurement(-50.0, 0.0, 0.0))
    assert ctl.link_angle_rad == pytest.approx(cfg.bench.start_angle_rad)
    assert ctl.t_contact_s == pytest.approx(3.0 + ctl.trajectory.t_contact_s)


def test_controller_refuses_a_speed_beyond_the_motor_velocity_limit() -> None:
    cfg = Config(experiment=dict(speed_m_s=0.7))
    with pytest.raises(UserError, match=r"velocity_limit_rad_s"):
        Controller(cfg, "sda-ring", None, 1e-3)
    Controller(cfg, "sda-sun", None, 1e-3)  # the sun path has the lower reduction: fine
