"""Collision observer: the external force at the link tip from motor currents and speeds.

A generalised-momentum observer on the motor side (MODEL.md eq. 2), discretised for the
sampling period T. Pure computation, no I/O, a few µs per :meth:`CollisionObserver.update`.

Per motor channel i, with p = M q̇ (M with the payload in J_o, as in
:mod:`dmadrive.control`), the momentum balance over the interval [t_{k−1}, t_k] is

    (p_k − p_{k−1}) / T = τ_i − f_i + R_i τ_g + d_i

where τ_i = k_t · i_i is the motor torque (the current sampled at t_k, i.e. the command held
over the interval), f_i the drive train's friction (viscous + Coulomb with smoothed sign,
the trapezoid of its values at both ends), R_i τ_g gravity, and d_i the external torque the
observer looks for. Solving for d_i gives one disturbance sample per interval; the residual
is its first-order low-pass, ṙ = K (d − r), discretised *exactly* for a disturbance held
over the interval: r_k = a r_{k−1} + (1 − a) d_k with a = e^(−K T). This is the usual
momentum observer r = K (p − ∫(τ − f + R τ_g + r)) with the integral taken per interval.

The gain is set in cycles: K = 1 / (n T) with ``time_constant_cycles`` n (default 10), the
same pole a = e^(−1/n) at every T. A one-interval error (the torque step at the cut-off, a
current-loop lag, an encoder count) then moves the residual by the same fraction at any T,
so the free-motion band holds at 5 ms as at 1 ms; the price is a detection delay that
scales with T, as the study found (several ms at 1 ms, much later at 5 ms).

A motor at rest (|θ̇| below ``stick_speed_rad_s`` at both ends of the interval) is held by
static friction of unknown value within ±T_c: its channel reports only the part of the
unbalanced torque beyond T_c (a dead zone), so starting from rest or a stalled motor is not
a collision.

Contact enters the motors as the generalised force −R_SR F l, F the force at the tip,
positive pushing against the motion (against +θ_L). The force estimate is the weighted
least-squares fit over the channels, F = −Σ w_i R_i r_i / (l Σ w_i R_i²): in SDA modes only
the driving motor (the locked one's channel carries the lock's reaction); in DMA both,
each weighted by how freely it moves (1 − e^(−(θ̇/v_m)²)) since a motor at rest under
stiction tells nothing about the force below its friction.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

from .config import Config
from .control import (
    Measurement,
    MotorMeasurement,
    friction_torque_nm,
    gravity_torque_fn,
    loaded_output_inertia_kgm2,
    parse_mode,
)
from .errors import UserError
from .model.inertia import mass_matrix
from .model.params import Mode

__all__ = ["CollisionObserver", "DetectionReport", "MotorMeasurement", "detection_report"]

TorqueSource = Literal["current", "command"]


def _dead_zone(x: float, width: float) -> float:
    if x > width:
        return x - width
    if x < -width:
        return x + width
    return 0.0


class CollisionObserver:
    """Momentum observer with a detection band; see the module docstring for the method.

    ``update(t_s, sun_meas, ring_meas, tau_sun_nm, tau_ring_nm)`` once per cycle returns the
    force estimate at the tip in N (positive = pushing against the motion). ``tau_*`` are the
    torques the controller commands this cycle (held over the next interval); with
    ``torque_source="current"`` (default) the observer uses the measured currents instead
    and the commands are only kept for reference, with ``"command"`` it uses the previous
    cycle's commands. ``detected_at_s`` is the time of the first cycle whose |estimate|
    exceeds ``band_n`` (None until then; it latches).
    """

    def __init__(
        self,
        cfg: Config,
        mode: Mode | str,
        period_s: float,
        band_n: float = 15.0,
        *,
        time_constant_cycles: float = 10.0,
        torque_source: TorqueSource = "current",
        stick_speed_rad_s: float = 1.0,
        mobility_speed_rad_s: float = 5.0,
    ) -> None:
        self.mode = parse_mode(mode)
        for name, value in (
            ("period_s", period_s),
            ("band_n", band_n),
            ("time_constant_cycles", time_constant_cycles),
            ("stick_speed_rad_s", stick_speed_rad_s),
            ("mobility_speed_rad_s", mobility_speed_rad_s),
        ):
            if not (math.isfinite(value) and value > 0):
                raise UserError(f"{name}: must be > 0, got {value!r}")
        if torque_source not in ("current", "command"):
            raise UserError(f"torque_source: must be 'current' or 'command', got {torque_source!r}")
        self.cfg = cfg
        self.period_s = float(period_s)
        self.band_n = float(band_n)
        self.torque_source = torque_source
        self.gain_per_s = 1.0 / (time_constant_cycles * period_s)
        self.pole = math.exp(-1.0 / time_constant_cycles)
        self.stick_speed_rad_s = stick_speed_rad_s
        self.mobility_speed_rad_s = mobility_speed_rad_s
        act = cfg.actuator.params()
        m = mass_matrix(act, loaded_output_inertia_kgm2(cfg))
        self._m_ss, self._m_sr, self._m_rr = float(m[0, 0]), float(m[0, 1]), float(m[1, 1])
        self._r_s, self._r_r = act.sun.r, act.ring.r
        self._sun, self._ring = act.sun, act.ring
        self._kt_s = cfg.actuator.sun.torque_constant_nm_per_a
        self._kt_r = cfg.actuator.ring.torque_constant_nm_per_a
        self._l = cfg.bench.link_length_m
        self._use_sun = self.mode is not Mode.SDA_RING
        self._use_ring = self.mode is not Mode.SDA_SUN
        # What update() needs, as plain floats and bools: no config or enum reads per cycle.
        self._start_angle_rad = cfg.bench.start_angle_rad
        self._gravity_nm = gravity_torque_fn(cfg)
        self._weighted = self.mode is Mode.DMA  # DMA: each channel weighted by its mobility
        self._from_current = torque_source == "current"
        self._coulomb_s, self._viscous_s = self._sun.coulomb_nm, self._sun.viscous_nms
        self._coulomb_r, self._viscous_r = self._ring.coulomb_nm, self._ring.viscous_nms
        self.reset()

    def reset(self) -> None:
        """Forget the history: the next update starts the observer afresh."""
        self._started = False
        self._sun0_rad = self._ring0_rad = 0.0
        # (p_sun, p_ring, ω_sun, ω_ring, τ_g, t) at the previous sample
        self._prev: tuple[float, ...] = (0.0,) * 6
        self._cmd_prev = (0.0, 0.0)
        self.residual_sun_nm = self.residual_ring_nm = 0.0
        self.estimate_n = 0.0
        self.detected_at_s: float | None = None
        self._resume = False

    def gap(self) -> None:
        """This cycle's data is missing (a lost FEEDBACK or SYNC, a skipped cycle): the next
        update only starts a new interval from its sample and keeps the estimate. Feeding a
        held measurement, or a momentum change over two periods as if it were one, would
        read the commanded torque as a collision (a false detection before contact)."""
        self._resume = True

    @property
    def detected(self) -> bool:
        return self.detected_at_s is not None

    def _channel(
        self, dp: float, tau: float, w0: float, w1: float, coulomb: float, viscous: float, gravity: float
    ) -> float:
        """Disturbance torque of one channel over the interval (N·m, at the motor shaft)."""
        t = self.period_s
        raw = dp / t - tau - gravity
        stick = self.stick_speed_rad_s
        if abs(w0) < stick and abs(w1) < stick:
            return _dead_zone(raw + 0.5 * viscous * (w0 + w1), coulomb)
        f = 0.5 * (friction_torque_nm(coulomb, viscous, w0) + friction_torque_nm(coulomb, viscous, w1))
        return raw + f

    def update(
        self,
        t_s: float,
        sun_meas: Measurement,
        ring_meas: Measurement,
        tau_sun_nm: float = 0.0,
        tau_ring_nm: float = 0.0,
    ) -> float:
        """One cycle; returns the force estimate at the tip, N (positive against the motion)."""
        ws, wr = sun_meas.velocity_rad_s, ring_meas.velocity_rad_s
        first = not self._started
        if first:
            self._started = True
            self._sun0_rad, self._ring0_rad = sun_meas.position_rad, ring_meas.position_rad
        theta_l = (
            self._start_angle_rad
            + self._r_s * (sun_meas.position_rad - self._sun0_rad)
            + self._r_r * (ring_meas.position_rad - self._ring0_rad)
        )
        p_s = self._m_ss * ws + self._m_sr * wr
        p_r = self._m_sr * ws + self._m_rr * wr
        tau_g = self._gravity_nm(theta_l)
        if self._from_current:
            tau_s, tau_r = self._kt_s * sun_meas.current_a, self._kt_r * ring_meas.current_a
            if (self._use_sun and not math.isfinite(tau_s)) or (self._use_ring and not math.isfinite(tau_r)):
                raise ValueError(
                    f"observer: motor current is not a number (sun {sun_meas.current_a!r}, "
                    f"ring {ring_meas.current_a!r}); use torque_source='command'"
                )
        else:
            tau_s, tau_r = self._cmd_prev
        self._cmd_prev = (tau_sun_nm, tau_ring_nm)
        prev = self._prev
        self._prev = (p_s, p_r, ws, wr, tau_g, t_s)
        if first or self._resume:
            self._resume = False
            return self.estimate_n
        a = self.pole
        g_mid = 0.5 * (prev[4] + tau_g)
        num = den = 0.0
        l = self._l
        if self._use_sun:
            d = self._channel(p_s - prev[0], tau_s, prev[2], ws, self._coulomb_s, self._viscous_s, self._r_s * g_mid)
            self.residual_sun_nm = a * self.residual_sun_nm + (1.0 - a) * d
            w = self._mobility(ws) if self._weighted else 1.0
            num += w * self._r_s * self.residual_sun_nm
            den += w * self._r_s * self._r_s
        if self._use_ring:
            d = self._channel(p_r - prev[1], tau_r, prev[3], wr, self._coulomb_r, self._viscous_r, self._r_r * g_mid)
            self.residual_ring_nm = a * self.residual_ring_nm + (1.0 - a) * d
            w = self._mobility(wr) if self._weighted else 1.0
            num += w * self._r_r * self.residual_ring_nm
            den += w * self._r_r * self._r_r
        self.estimate_n = -num / (l * den)
        if self.detected_at_s is None and abs(self.estimate_n) > self.band_n:
            self.detected_at_s = t_s
        return self.estimate_n

    def _mobility(self, w: float) -> float:
        # Floor: with both motors at rest the fit falls back to plain least squares.
        x = w / self.mobility_speed_rad_s
        return max(1e-3, 1.0 - math.exp(-x * x))


@dataclass(frozen=True, slots=True)
class DetectionReport:
    """What a trial reports about detection.

    ``delay_s`` = detection − first contact (negative: a false alarm before contact);
    ``force_at_detection_n`` = the target's measured force at the detection instant
    (linear interpolation of the caller's trace). NaN where there was no detection.
    """

    detected_at_s: float | None
    first_contact_s: float
    delay_s: float
    force_at_detection_n: float

    @property
    def detected(self) -> bool:
        return self.detected_at_s is not None

    @property
    def false_alarm(self) -> bool:
        return self.detected_at_s is not None and self.detected_at_s < self.first_contact_s


def detection_report(
    detected_at_s: float | None, first_contact_s: float, force_time_s: Sequence[float], force_n: Sequence[float]
) -> DetectionReport:
    """Detection time, delay after first contact and target force at that moment.

    ``force_time_s`` (increasing) and ``force_n`` are the target's force trace on the same
    clock as the observer's ``t_s``.
    """
    if len(force_time_s) != len(force_n):
        raise ValueError(f"force trace: {len(force_time_s)} times but {len(force_n)} forces")
    if detected_at_s is None:
        return DetectionReport(None, first_contact_s, math.nan, math.nan)
    force = _interp(detected_at_s, force_time_s, force_n)
    return DetectionReport(detected_at_s, first_contact_s, detected_at_s - first_contact_s, force)


def _interp(t: float, ts: Sequence[float], fs: Sequence[float]) -> float:
    import numpy as np

    if len(ts) == 0:
        return math.nan
    return float(np.interp(t, np.asarray(ts, dtype=float), np.asarray(fs, dtype=float)))
