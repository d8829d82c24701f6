"""The collision observer: free-motion band, detection after contact, delay against T, exactness."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dmadrive.config import Config
from dmadrive.control import MotorMeasurement, friction_torque_nm
from dmadrive.errors import UserError
from dmadrive.observer import CollisionObserver, detection_report

from .test_control_synthetic import run_trial

PERIODS_S = (1e-3, 2e-3, 5e-3)
MODES = (("sda-sun", None), ("sda-ring", None), ("dma", 0.0), ("dma", 0.2), ("dma", 0.5), ("dma", 0.8), ("dma", 1.0))
# What the simulated bench measures: current noise and a 14-bit encoder whose speed is the
# count difference over a period (the crudest a controller could report).
NOISY = dict(current_noise_a=0.01, encoder_counts_per_rev=16384)


@pytest.mark.parametrize("period_s", PERIODS_S)
@pytest.mark.parametrize("mode, gamma", MODES)
def test_free_motion_stays_within_10_n_through_the_cutoff_and_coasting(
    mode: str, gamma: float | None, period_s: float
) -> None:
    """No target: approach, torque cut-off (a step), coasting under friction to rest or on."""
    trial = run_trial(Config(), mode, gamma, period_s, contact=False, after_contact_s=0.3, **NOISY)
    est = np.abs(np.array(trial.estimate_n))
    assert trial.controller.cutoff.active
    assert est.max() <= 10.0
    assert trial.observer.detected_at_s is None


def test_free_motion_band_holds_on_a_tilted_bench_with_payload() -> None:
    cfg = Config(bench=dict(tilt_deg=30.0, payload_kg=1.0))
    for mode, gamma in (("sda-sun", None), ("dma", 0.2), ("sda-ring", None)):
        trial = run_trial(cfg, mode, gamma, 1e-3, contact=False, after_contact_s=0.3, **NOISY)
        assert np.abs(np.array(trial.estimate_n)).max() <= 10.0
        assert trial.observer.detected_at_s is None


@pytest.mark.parametrize("mode, gamma", MODES)
def test_detects_after_first_contact_and_not_before(mode: str, gamma: float | None) -> None:
    trial = run_trial(Config(), mode, gamma, 1e-3, **NOISY)
    t_contact = trial.bench.first_contact_s
    assert t_contact is not None and trial.observer.detected_at_s is not None
    assert trial.observer.detected_at_s > t_contact
    assert trial.delay_s < 0.015
    t = np.array(trial.t_s)
    before = np.array(trial.estimate_n)[t <= t_contact]
    assert np.abs(before).max() <= 10.0
    # positive: the target pushes against the motion
    assert max(trial.estimate_n) > trial.observer.band_n


@pytest.mark.parametrize("mode, gamma", [("sda-sun", None), ("sda-ring", None), ("dma", 0.2), ("dma", 0.8)])
def test_detection_delay_grows_with_the_period(mode: str, gamma: float | None) -> None:
    delays = [run_trial(Config(), mode, gamma, t, **NOISY).delay_s for t in PERIODS_S]
    assert 0.0 < delays[0] < delays[1] < delays[2]


@pytest.mark.parametrize(
    "mode, gamma, tol_n",
    [
        ("sda-sun", None, 1.5),
        ("sda-ring", None, 1.5),
        ("dma", 0.5, 1.5),
        # γ = 1: the sun starts at rest and stuck; it breaks away backwards once the contact
        # torque beats its static friction, and its channel, dead-zoned while stuck, lags
        # the truth by a few N until it has caught up.
        ("dma", 1.0, 5.0),
    ],
)
@pytest.mark.parametrize("period_s", [1e-3, 5e-3])
def test_estimate_is_the_low_passed_contact_force(
    mode: str, gamma: float | None, tol_n: float, period_s: float
) -> None:
    """With an exact model the estimate is the first-order low-pass (pole e^(−1/n) per cycle)
    of the true tip force averaged over each interval."""
    trial = run_trial(Config(), mode, gamma, period_s, after_contact_s=0.1)
    bench, obs = trial.bench, trial.observer
    t_log = np.array(bench.log_t)
    f_log = np.array(bench.log_force)
    expected, r = [], 0.0
    for k, t in enumerate(trial.t_s):
        if k > 0:
            in_interval = (t_log > t - period_s + 1e-12) & (t_log <= t + 1e-12)
            r = obs.pole * r + (1.0 - obs.pole) * f_log[in_interval].mean()
        expected.append(r)
    t = np.array(trial.t_s)
    during = t > bench.first_contact_s
    err = np.abs(np.array(trial.estimate_n) - np.array(expected))[during]
    assert np.array(expected)[during].max() > 50.0
    assert err.max() < tol_n


def test_current_and_command_torque_sources_agree_with_an_ideal_current_loop() -> None:
    a = run_trial(Config(), "dma", 0.3, 2e-3)
    b = run_trial(Config(), "dma", 0.3, 2e-3, observer_kw=dict(torque_source="command"))
    assert np.allclose(a.estimate_n, b.estimate_n, atol=1e-9)
    assert a.observer.detected_at_s == b.observer.detected_at_s


@pytest.mark.parametrize("period_s", PERIODS_S)
def test_constant_external_force_is_recovered_with_the_discrete_pole(period_s: float) -> None:
    """A sun motor at constant speed while its torque exceeds friction by R_S l F0: a force
    F0 holds it. The estimate rises as F0 (1 − a^k), a = e^(−1/n)."""
    cfg = Config()
    sun = cfg.actuator.sun
    f0, speed = 40.0, 300.0
    tau = friction_torque_nm(sun.coulomb_nm, sun.viscous_nms, speed) + f0 * cfg.bench.link_length_m / sun.reduction
    current = tau / sun.torque_constant_nm_per_a
    obs = CollisionObserver(cfg, "sda-sun", period_s, time_constant_cycles=8.0)
    ring = MotorMeasurement(0.0, 0.0, 0.0)
    assert obs.pole == pytest.approx(math.exp(-1 / 8))
    assert obs.gain_per_s == pytest.approx(1 / (8 * period_s))
    for k in range(40):
        t = k * period_s
        est = obs.update(t, MotorMeasurement(speed * t, speed, current), ring, tau, 0.0)
        assert est == pytest.approx(f0 * (1.0 - obs.pole**k), rel=1e-9, abs=1e-9)
    assert obs.detected_at_s == pytest.approx(period_s * math.ceil(math.log(1 - 15 / f0) / math.log(obs.pole)))


def test_motor_at_rest_under_static_friction_is_not_a_collision() -> None:
    """Torque below Coulomb and no motion: static friction holds it, estimate 0. Torque
    beyond Coulomb and still no motion: only the excess is an external force."""
    cfg = Config()
    sun = cfg.actuator.sun
    ring = MotorMeasurement(0.0, 0.0, 0.0)
    at_rest = MotorMeasurement(1.0, 0.0, 0.9 * sun.coulomb_nm / sun.torque_constant_nm_per_a)
    obs = CollisionObserver(cfg, "sda-sun", 1e-3)
    for k in range(50):
        assert obs.update(k * 1e-3, at_rest, ring) == 0.0
    held = MotorMeasurement(1.0, 0.0, 1.5 * sun.coulomb_nm / sun.torque_constant_nm_per_a)
    obs = CollisionObserver(cfg, "sda-sun", 1e-3)
    for k in range(200):
        est = obs.update(k * 1e-3, held, ring)
    assert est == pytest.approx(0.5 * sun.coulomb_nm * sun.reduction / cfg.bench.link_length_m, rel=1e-6)


def test_the_locked_motor_channel_is_ignored_in_sda_modes() -> None:
    """SDA-sun: the ring's lock takes reaction torques; whatever the ring current reads, the
    estimate comes from the sun alone."""
    cfg = Config()
    a = CollisionObserver(cfg, "sda-sun", 1e-3)
    b = CollisionObserver(cfg, "sda-sun", 1e-3)
    sun = MotorMeasurement(0.0, 300.0, 1.0)
    for k in range(20):
        ea = a.update(k * 1e-3, sun, MotorMeasurement(0.0, 0.0, 0.0))
        eb = b.update(k * 1e-3, sun, MotorMeasurement(0.0, 0.0, 5.0))
        assert ea == eb


def test_detection_report() -> None:
    ts = [0.0, 0.001, 0.002, 0.003]
    fs = [0.0, 10.0, 30.0, 60.0]
    rep = detection_report(0.0025, 0.0008, ts, fs)
    assert rep.detected and not rep.false_alarm
    assert rep.delay_s == pytest.approx(0.0017)
    assert rep.force_at_detection_n == pytest.approx(45.0)
    early = detection_report(0.0005, 0.0008, ts, fs)
    assert early.false_alarm and early.delay_s < 0
    none = detection_report(None, 0.0008, ts, fs)
    assert not none.detected and math.isnan(none.delay_s) and math.isnan(none.force_at_detection_n)
    with pytest.raises(ValueError, match="force trace"):
        detection_report(0.001, 0.0, ts, fs[:2])


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(mode="sda-moon"), "mode"),
        (dict(period_s=0.0), "period_s"),
        (dict(band_n=-1.0), "band_n"),
        (dict(time_constant_cycles=math.nan), "time_constant_cycles"),
        (dict(torque_source="voltage"), "torque_source"),
    ],
)
def test_observer_refuses_bad_settings(kwargs: dict, match: str) -> None:
    args = dict(cfg=Config(), mode="dma", period_s=1e-3)
    args.update(kwargs)
    with pytest.raises(UserError, match=match):
        CollisionObserver(**args)


def test_observer_refuses_a_missing_current_naming_it() -> None:
    obs = CollisionObserver(Config(), "dma", 1e-3)
    with pytest.raises(ValueError, match="current"):
        obs.update(0.0, MotorMeasurement(0.0, 0.0, math.nan), MotorMeasurement(0.0, 0.0, 0.0))
