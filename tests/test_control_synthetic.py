"""A tiny synthetic bench for the control and observer tests, and checks of the bench itself.

The bench integrates the motor-side model of MODEL.md eq. (2) with semi-implicit Euler at
0.1 ms: mass matrix with the link, viscous and Coulomb friction with sticking at rest, a
locked drive train in the SDA modes, gravity (same convention as
``dmadrive.control.gravity_torque_nm``) and a spring-damper contact at the tip from the
contact angle on. The torques are held over each control period (zero-order hold) and the
measured current is the held command (ideal current loop) plus optional noise.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field

import numpy as np

from dmadrive.config import Config
from dmadrive.control import (
    Controller,
    MotorMeasurement,
    gravity_torque_nm,
    loaded_output_inertia_kgm2,
)
from dmadrive.model.inertia import mass_matrix
from dmadrive.model.params import Mode
from dmadrive.observer import CollisionObserver

STICK_SPEED_RAD_S = 1e-3


def _sign(x: float) -> float:
    return 1.0 if x > 0.0 else -1.0 if x < 0.0 else 0.0


class SyntheticBench:
    """The DMA link with a spring-damper target (k_contact, c_contact at the tip)."""

    def __init__(
        self,
        cfg: Config,
        mode: Mode | str,
        *,
        contact: bool = True,
        k_contact_n_per_m: float = 9_700.0,
        c_contact_n_s_per_m: float = 34.0,
        current_noise_a: float = 0.0,
        encoder_counts_per_rev: int = 0,
        seed: int = 0,
    ) -> None:
        self.cfg = cfg
        self.mode = Mode(mode)
        act = cfg.actuator.params()
        self.m = mass_matrix(act, loaded_output_inertia_kgm2(cfg))
        self.u = np.array([act.sun.r, act.ring.r])
        self.coulomb = np.array([act.sun.coulomb_nm, act.ring.coulomb_nm])
        self.viscous = np.array([act.sun.viscous_nms, act.ring.viscous_nms])
        self.kt = np.array([cfg.actuator.sun.torque_constant_nm_per_a, cfg.actuator.ring.torque_constant_nm_per_a])
        self.free = np.array([self.mode is not Mode.SDA_RING, self.mode is not Mode.SDA_SUN])
        self.q = np.zeros(2)
        self.w = np.zeros(2)
        self.t_s = 0.0
        self.contact = contact
        self.k_c, self.c_c = k_contact_n_per_m, c_contact_n_s_per_m
        self.noise = current_noise_a
        # With an encoder, positions are whole counts and the speed is their difference over
        # the last period (the crudest speed a controller could report).
        self.count_rad = 2.0 * math.pi / encoder_counts_per_rev if encoder_counts_per_rev else 0.0
        self._q_meas_prev = np.zeros(2)
        self._last_period_s = 0.0
        self.rng = random.Random(seed)
        self.tau_held = np.zeros(2)
        self.first_contact_s: float | None = None
        self.contact_speed_m_s = math.nan
        self.force_n = 0.0
        # Per substep: time, applied torques, tip distance before contact (m), force, tip speed
        self.log_t: list[float] = []
        self.log_tau: list[tuple[float, float]] = []
        self.log_gap_m: list[float] = []
        self.log_force: list[float] = []

    @property
    def link_angle_rad(self) -> float:
        return self.cfg.bench.start_angle_rad + float(self.u @ self.q)

    @property
    def link_speed_rad_s(self) -> float:
        return float(self.u @ self.w)

    def measure(self) -> tuple[MotorMeasurement, MotorMeasurement]:
        cur = self.tau_held / self.kt
        n = [self.rng.gauss(0.0, self.noise) if self.noise else 0.0 for _ in range(2)]
        q, w = self.q, self.w
        if self.count_rad:
            q = np.floor(self.q / self.count_rad) * self.count_rad
            w = (q - self._q_meas_prev) / self._last_period_s if self._last_period_s else np.zeros(2)
            self._q_meas_prev = q
        return (MotorMeasurement(q[0], w[0], cur[0] + n[0]), MotorMeasurement(q[1], w[1], cur[1] + n[1]))

    def step(self, period_s: float, tau_sun_nm: float, tau_ring_nm: float) -> None:
        self.tau_held = np.array([tau_sun_nm, tau_ring_nm]) * self.free
        self._last_period_s = period_s
        n = max(1, round(period_s / 1e-4))
        dt = period_s / n
        l = self.cfg.bench.link_length_m
        (m00, m01), (m10, m11) = self.m.tolist()
        us, ur = self.u.tolist()
        tcs, tcr = self.coulomb.tolist()
        vs, vr = self.viscous.tolist()
        free_s, free_r = bool(self.free[0]), bool(self.free[1])
        ts, tr = self.tau_held.tolist()
        qs, qr = self.q.tolist()
        ws, wr = self.w.tolist()
        b = self.cfg.bench
        for _ in range(n):
            theta = b.start_angle_rad + us * qs + ur * qr
            speed = us * ws + ur * wr
            gap_m = (b.contact_angle_rad - theta) * l
            force = 0.0
            if self.contact and gap_m < 0.0:
                if self.first_contact_s is None:
                    self.first_contact_s = self.t_s
                    self.contact_speed_m_s = speed * l
                force = max(0.0, self.k_c * (-gap_m) + self.c_c * speed * l)
            self.force_n = force
            ext = gravity_torque_nm(self.cfg, theta) - force * l
            hs = ts - vs * ws + us * ext
            hr = tr - vr * wr + ur * ext
            # A motor moves if it is already moving or the torque on it beats static friction.
            mov_s = free_s and (abs(ws) > STICK_SPEED_RAD_S or abs(hs) > tcs)
            mov_r = free_r and (abs(wr) > STICK_SPEED_RAD_S or abs(hr) > tcr)
            fs = tcs * _sign(ws if abs(ws) > STICK_SPEED_RAD_S else hs)
            fr = tcr * _sign(wr if abs(wr) > STICK_SPEED_RAD_S else hr)
            a_s = a_r = 0.0
            if mov_s and mov_r:
                det = m00 * m11 - m01 * m10
                a_s = (m11 * (hs - fs) - m01 * (hr - fr)) / det
                a_r = (m00 * (hr - fr) - m10 * (hs - fs)) / det
            elif mov_s:
                a_s = (hs - fs) / m00
            elif mov_r:
                a_r = (hr - fr) / m11
            ws_new, wr_new = ws + a_s * dt, wr + a_r * dt
            # Coulomb friction stops a motor; it does not reverse it within a step.
            if not mov_s or (abs(ws) > STICK_SPEED_RAD_S and ws_new * ws < 0.0):
                ws_new = 0.0
            if not mov_r or (abs(wr) > STICK_SPEED_RAD_S and wr_new * wr < 0.0):
                wr_new = 0.0
            ws, wr = ws_new, wr_new
            qs += ws * dt
            qr += wr * dt
            self.t_s += dt
            self.log_t.append(self.t_s)
            self.log_tau.append((ts, tr))
            self.log_gap_m.append(gap_m)
            self.log_force.append(force)
        self.q = np.array([qs, qr])
        self.w = np.array([ws, wr])


@dataclass
class Trial:
    """Per control cycle: time, estimate, torques, link speed, γ measured; and the bench."""

    bench: SyntheticBench
    controller: Controller
    observer: CollisionObserver
    t_s: list[float] = field(default_factory=list)
    estimate_n: list[float] = field(default_factory=list)
    tau: list[tuple[float, float]] = field(default_factory=list)
    link_speed_rad_s: list[float] = field(default_factory=list)
    gamma: list[float] = field(default_factory=list)
    force_n: list[float] = field(default_factory=list)

    @property
    def contact_speed_m_s(self) -> float:
        return self.bench.contact_speed_m_s

    @property
    def delay_s(self) -> float:
        assert self.observer.detected_at_s is not None and self.bench.first_contact_s is not None
        return self.observer.detected_at_s - self.bench.first_contact_s


def run_trial(
    cfg: Config,
    mode: Mode | str,
    gamma: float | None,
    period_s: float,
    *,
    contact: bool = True,
    after_contact_s: float = 0.06,
    current_noise_a: float = 0.0,
    encoder_counts_per_rev: int = 0,
    t_offset_s: float = 0.0,
    seed: int = 0,
    observer_kw: dict | None = None,
    **controller_kw: object,
) -> Trial:
    """Controller + observer in closed loop with the synthetic bench."""
    bench = SyntheticBench(
        cfg,
        mode,
        contact=contact,
        current_noise_a=current_noise_a,
        encoder_counts_per_rev=encoder_counts_per_rev,
        seed=seed,
    )
    ctl = Controller(cfg, mode, gamma, period_s, **controller_kw)  # type: ignore[arg-type]
    obs = CollisionObserver(cfg, mode, period_s, **(observer_kw or {}))
    trial = Trial(bench, ctl, obs)
    r_r = cfg.actuator.ring.params().r
    t_end = ctl.trajectory.t_contact_s + after_contact_s
    k = 0
    while k * period_s < t_end:
        t = t_offset_s + k * period_s
        sun, ring = bench.measure()
        tau = ctl.update(t, sun, ring)
        est = obs.update(t, sun, ring, *tau)
        bench.step(period_s, *tau)
        trial.t_s.append(t - t_offset_s)
        trial.estimate_n.append(est)
        trial.tau.append(tau)
        v = bench.link_speed_rad_s
        trial.link_speed_rad_s.append(v)
        trial.gamma.append(r_r * bench.w[1] / v if abs(v) > 1e-9 else math.nan)
        trial.force_n.append(bench.force_n)
        k += 1
    if obs.detected_at_s is not None:
        obs.detected_at_s -= t_offset_s
    return trial


# ---- checks of the synthetic bench itself, so that the other tests rest on something sound


def test_bench_friction_holds_a_motor_below_coulomb_and_moves_it_above() -> None:
    cfg = Config()
    bench = SyntheticBench(cfg, Mode.SDA_SUN, contact=False)
    for _ in range(50):
        bench.step(1e-3, 0.9 * cfg.actuator.sun.coulomb_nm, 0.0)
    assert bench.w[0] == 0.0 and bench.q[0] == 0.0
    for _ in range(50):
        bench.step(1e-3, 2.0 * cfg.actuator.sun.coulomb_nm, 0.0)
    assert bench.w[0] > 0.0
    assert bench.w[1] == 0.0  # the ring is locked in SDA-sun


def test_bench_coasting_motor_stops_under_friction_without_reversing() -> None:
    cfg = Config()
    bench = SyntheticBench(cfg, Mode.SDA_RING, contact=False)
    bench.w = np.array([0.0, 200.0])
    speeds = []
    for _ in range(400):
        bench.step(1e-3, 0.0, 0.0)
        speeds.append(bench.w[1])
    assert min(speeds) >= 0.0 and speeds[-1] == 0.0
    assert np.all(np.diff(speeds) <= 0.0)


def test_bench_contact_force_pushes_back_and_slows_the_link() -> None:
    cfg = Config()
    bench = SyntheticBench(cfg, Mode.SDA_SUN)
    l = cfg.bench.link_length_m
    w_link = 0.4 / l
    bench.q = np.array([(cfg.bench.contact_angle_rad - cfg.bench.start_angle_rad) * 297.0 - 1e-3, 0.0])
    bench.w = np.array([w_link * 297.0, 0.0])
    for _ in range(80):
        bench.step(1e-3, 0.0, 0.0)
    assert bench.first_contact_s is not None
    assert max(bench.log_force) > 50.0
    assert bench.link_speed_rad_s < 0.5 * w_link
