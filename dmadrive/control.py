"""Approach control of the DMA link: trajectory, torque allocation by mode and γ, cut-off.

Pure computation, no I/O; one :meth:`Controller.update` per control cycle, a few µs of plain
float arithmetic (numpy only at construction).

Conventions (shared with :mod:`dmadrive.observer` and the plant):

- Motor angles, speeds and torques are at the motor shafts, positive driving the output
  positively: θ̇_L = R_S θ̇_S + R_R θ̇_R (MODEL.md eq. 1), R = 1/N.
- The approach runs in +θ_L, from ``bench.start_angle_rad`` (at rest) to
  ``bench.contact_angle_rad`` where the tip touches the target; config guarantees start < contact.
- Gravity (``bench.tilt_deg`` > 0): the link turns in a plane tilted from horizontal, whose
  downhill direction is the tip's direction of motion at the contact angle θ_c, so at 90° the
  collision is in line with gravity (MODEL.md's falling-mass case, T_L = (F_env − M_pl g) l).
  The gravity torque on the link is τ_g = (m_link l_com + M_pl l) g sin(tilt) cos(θ_L − θ_c)
  (N·m, positive along +θ_L, toward the target); it reaches the motors as the generalised
  force R_SR τ_g = [R_S, R_R] τ_g (power balance). The simulated plant uses the same form.
- The payload M_pl at the tip adds M_pl l² to the output inertia J_o = J_C + J_L.

The controller is a computed-torque law in two output coordinates: the link angle θ_L and
the internal coordinate φ = R_R θ_R − γ θ_L (the ring's share of the output beyond γ; φ̇ = 0
exactly when the motors keep the ratio γ). q = T⁻¹[θ_L, φ] with T = [[R_S, R_R],
[−γ R_S, (1−γ) R_R]], det T = R_S R_R ≠ 0 for every γ, so both coordinates can be
regulated at any γ, including 0 and 1.
"""

from __future__ import annotations

import math
from bisect import bisect_right as _bisect_right
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple, Protocol

from .config import Config
from .errors import UserError
from .model.inertia import gamma_opt, mass_matrix, output_inertia_kgm2, reflected_inertia_kgm2
from .model.padding import series
from .model.params import STANDARD_GRAVITY_M_S2, Mode

__all__ = [
    "ApproachTrajectory",
    "Controller",
    "Measurement",
    "MotorMeasurement",
    "PdGains",
    "SoftLimits",
    "TorqueAllocator",
    "TorqueCutoff",
    "cycle_data_complete",
    "friction_torque_nm",
    "gains_for_period",
    "gravity_torque_fn",
    "gravity_torque_nm",
    "loaded_output_inertia_kgm2",
    "mode_gamma",
    "parse_mode",
    "torque_limit_nm",
]

# Coulomb friction is modelled with tanh(v / ε) instead of sign(v) so that neither the
# feedforward nor the observer chatters around zero speed. ε at the motor shaft: motor
# speeds during an approach are hundreds of rad/s, so 1 rad/s is sharp where it matters.
SIGN_SMOOTHING_RAD_S = 1.0


class MotorMeasurement(NamedTuple):
    """One motor's feedback of one cycle, at the motor shaft.

    ``position_rad`` unwrapped, ``velocity_rad_s``, ``current_a`` (torque = k_t · current).
    Any object with these three attributes is accepted where a measurement is expected.
    A tuple, not a dataclass: two are made every cycle, and a tuple is built in a third of
    the time of a frozen dataclass.
    """

    position_rad: float
    velocity_rad_s: float
    current_a: float


class Measurement(Protocol):
    """What the control reads of one motor's sample: a :class:`MotorMeasurement`, or the
    actuator's ``MotorFeedback`` itself (the trial hands that on as it is, rather than
    copy its three numbers into a new tuple twice a cycle)."""

    @property
    def position_rad(self) -> float: ...

    @property
    def velocity_rad_s(self) -> float: ...

    @property
    def current_a(self) -> float: ...


def cycle_data_complete(t_s: float, sun_meas: Measurement | None, ring_meas: Measurement | None) -> bool:
    """True when a cycle has everything the control needs: both measurements, and all
    seven numbers (the time and each motor's position, velocity, current) finite."""
    if sun_meas is None or ring_meas is None:
        return False
    # One test for all seven: NaN and ±inf propagate through the sum (a sum that overflows
    # from finite values is refused too, on the safe side).
    return (
        t_s
        + sun_meas.position_rad
        + sun_meas.velocity_rad_s
        + sun_meas.current_a
        + ring_meas.position_rad
        + ring_meas.velocity_rad_s
        + ring_meas.current_a
    ) * 0.0 == 0.0


def friction_torque_nm(
    coulomb_nm: float, viscous_nms: float, speed_rad_s: float, eps_rad_s: float = SIGN_SMOOTHING_RAD_S
) -> float:
    """Friction of one drive train at the motor shaft (N·m, opposing +speed when positive):
    viscous v·θ̇ plus Coulomb T_c·tanh(θ̇/ε)."""
    return viscous_nms * speed_rad_s + coulomb_nm * math.tanh(speed_rad_s / eps_rad_s)


def gravity_torque_nm(cfg: Config, theta_l_rad: float) -> float:
    """Gravity torque on the link and payload about the joint, N·m, positive along +θ_L
    (toward the target).

    τ_g = (m_link l_com + M_pl l) g sin(tilt) cos(θ_L − θ_c): largest, and driving the link
    into the target, at the contact angle θ_c; zero on the horizontal bench
    (``bench.tilt_deg`` = 0). See the module docstring for the convention.
    """
    b = cfg.bench
    if b.tilt_deg == 0.0:
        return 0.0
    moment_kgm = b.link_mass_kg * b.link_com_m + b.payload_kg * b.link_length_m
    return (
        moment_kgm
        * STANDARD_GRAVITY_M_S2
        * math.sin(math.radians(b.tilt_deg))
        * math.cos(theta_l_rad - b.contact_angle_rad)
    )


def gravity_torque_fn(cfg: Config) -> Callable[[float], float]:
    """:func:`gravity_torque_nm` for this config as a function of θ_L alone, with the config
    read once (the per-cycle callers: controller and observer). Same floats, same order."""
    b = cfg.bench
    if b.tilt_deg == 0.0:
        return lambda theta_l_rad: 0.0
    amplitude_nm = b.link_mass_kg * b.link_com_m + b.payload_kg * b.link_length_m
    amplitude_nm = amplitude_nm * STANDARD_GRAVITY_M_S2 * math.sin(math.radians(b.tilt_deg))
    contact_rad = b.contact_angle_rad
    cos = math.cos
    return lambda theta_l_rad: amplitude_nm * cos(theta_l_rad - contact_rad)


def loaded_output_inertia_kgm2(cfg: Config) -> float:
    """J_o with the payload: J_C + J_L + M_pl l², kg·m²."""
    b = cfg.bench
    return output_inertia_kgm2(cfg.actuator.params(), b.link()) + b.payload_kg * b.link_length_m**2


def torque_limit_nm(cfg: Config) -> tuple[float, float]:
    """Per-motor torque limits (sun, ring), N·m: the host limit, and no more than the
    controller's current limit allows (k_t · i_max)."""
    s, r = cfg.actuator.sun, cfg.actuator.ring
    return (
        min(s.torque_limit_nm, s.current_limit_a * s.torque_constant_nm_per_a),
        min(r.torque_limit_nm, r.current_limit_a * r.torque_constant_nm_per_a),
    )


def parse_mode(mode: Mode | str) -> Mode:
    """The :class:`Mode` named by ``mode``; :class:`UserError` listing the modes otherwise."""
    try:
        return Mode(mode)
    except ValueError:
        raise UserError(f"mode: must be one of {', '.join(m.value for m in Mode)}, got {mode!r}") from None


def mode_gamma(cfg: Config, mode: Mode | str, gamma: float | None) -> float:
    """The internal speed ratio a mode runs at: 0 for SDA-sun, 1 for SDA-ring, the given γ
    (or γ_opt when None) for DMA. Raises :class:`UserError` for a γ outside [0, 1] or one
    that contradicts an SDA mode."""
    mode = parse_mode(mode)
    fixed = {Mode.SDA_SUN: 0.0, Mode.SDA_RING: 1.0}.get(mode)
    if gamma is not None and not (0.0 <= gamma <= 1.0):
        raise UserError(f"gamma: must be within [0, 1], got {gamma!r}")
    if fixed is not None:
        if gamma is not None and gamma != fixed:
            raise UserError(f"gamma: mode {mode.value} runs at γ = {fixed:g}, got {gamma!r}")
        return fixed
    return gamma_opt(cfg.actuator.params()) if gamma is None else float(gamma)


class ApproachTrajectory:
    """The link's approach: at rest at the start angle, accelerate smoothly to the impact
    speed, cruise at that speed over a final stretch, reach the contact angle at
    ``t_contact_s``. Time 0 is the start of the motion.

    The speed rises as a quintic smoothstep, θ̇(t) = V s(t/T_a), s(x) = 10x³ − 15x⁴ + 6x⁵:
    acceleration and jerk are zero at both ends, the speed is monotonic and never exceeds V,
    and the peak acceleration is 1.875 V / T_a. T_a is chosen as long as the travel allows
    (the gentlest acceleration that leaves the cruise stretch); a speed that would need more
    than ``max_accel_rad_s2`` raises :class:`UserError`. Past the contact the trajectory
    continues at V (the torques are cut by then).

    ``speed_m_s`` is the tip speed v at contact (θ̇ = v / l); ``cruise_distance_m`` and
    ``cutoff_distance_m`` are tip arc lengths before the contact.
    """

    def __init__(
        self,
        start_angle_rad: float,
        contact_angle_rad: float,
        link_length_m: float,
        speed_m_s: float,
        *,
        cruise_distance_m: float = 0.05,
        cutoff_distance_m: float = 0.002,
        max_accel_rad_s2: float = 20.0,
    ) -> None:
        if (
            not (math.isfinite(start_angle_rad) and math.isfinite(contact_angle_rad))
            or contact_angle_rad <= start_angle_rad
        ):
            raise UserError(
                f"bench.contact_angle_rad ({contact_angle_rad!r}) must be greater than "
                f"bench.start_angle_rad ({start_angle_rad!r}): the approach runs in +θ_L"
            )
        for name, value in (
            ("bench.link_length_m", link_length_m),
            ("experiment.speed_m_s", speed_m_s),
            ("max_accel_rad_s2", max_accel_rad_s2),
        ):
            if not (math.isfinite(value) and value > 0):
                raise UserError(f"{name}: must be > 0, got {value!r}")
        if not (0 <= cutoff_distance_m < cruise_distance_m):
            raise UserError(
                f"experiment.cutoff_distance_m: must be >= 0 and shorter than the cruise stretch "
                f"({cruise_distance_m} m), got {cutoff_distance_m!r}"
            )
        self.start_angle_rad = float(start_angle_rad)
        self.contact_angle_rad = float(contact_angle_rad)
        self.link_length_m = float(link_length_m)
        self.speed_m_s = float(speed_m_s)
        self.link_speed_rad_s = speed_m_s / link_length_m
        travel_rad = contact_angle_rad - start_angle_rad
        cruise_rad = cruise_distance_m / link_length_m
        if cruise_rad >= travel_rad:
            raise UserError(
                f"cruise stretch {cruise_distance_m} m is longer than the approach "
                f"({travel_rad * link_length_m:.3f} m of tip travel)"
            )
        v = self.link_speed_rad_s
        # The smoothstep covers V T_a / 2 while accelerating; give it all the travel before the cruise.
        self.accel_time_s = 2.0 * (travel_rad - cruise_rad) / v
        self.peak_accel_rad_s2 = 1.875 * v / self.accel_time_s
        if self.peak_accel_rad_s2 > max_accel_rad_s2:
            raise UserError(
                f"experiment.speed_m_s: {speed_m_s} m/s needs a peak link acceleration of "
                f"{self.peak_accel_rad_s2:.1f} rad/s² over this approach, above the limit {max_accel_rad_s2} rad/s²"
            )
        self._accel_end_rad = start_angle_rad + 0.5 * v * self.accel_time_s
        self.t_contact_s = self.accel_time_s + cruise_rad / v
        self.cutoff_angle_rad = contact_angle_rad - cutoff_distance_m / link_length_m
        self.t_cutoff_s = self.t_contact_s - cutoff_distance_m / self.speed_m_s

    def sample(self, t_s: float) -> tuple[float, float, float]:
        """(θ_L rad, θ̇_L rad/s, θ̈_L rad/s²) desired at time ``t_s`` after the start."""
        v = self.link_speed_rad_s
        ta = self.accel_time_s
        if t_s <= 0.0:
            return self.start_angle_rad, 0.0, 0.0
        if t_s >= ta:
            return self._accel_end_rad + v * (t_s - ta), v, 0.0
        x = t_s / ta
        x2 = x * x
        x3 = x2 * x
        speed = v * x3 * (10.0 - 15.0 * x + 6.0 * x2)
        accel = v / ta * 30.0 * x2 * (1.0 - 2.0 * x + x2)
        # ∫ s = ta (2.5x⁴ − 3x⁵ + x⁶)
        angle = self.start_angle_rad + v * ta * x2 * x2 * (2.5 - 3.0 * x + x2)
        return angle, speed, accel


class TorqueCutoff:
    """Latch that zeroes the torques before contact and keeps them zero to the end of the
    trial, so that the collision itself is passive.

    By distance (default): cut when the link, measured θ_L plus θ̇_L · T (where it will be at
    the next sample, since a torque is held for one period), reaches the cut-off angle
    ``contact − d / l``; the planned contact time is a backstop. By time
    (``before_contact_s``): cut when the next sample would be later than
    ``t_contact − before_contact_s``; reaching the contact angle is the backstop.
    Either way the torque is zero at and after the cut-off point.
    """

    def __init__(
        self, trajectory: ApproachTrajectory, period_s: float, *, before_contact_s: float | None = None
    ) -> None:
        if before_contact_s is not None and not (0.0 <= before_contact_s < trajectory.t_contact_s):
            raise UserError(
                f"cutoff time before contact: must be within [0, {trajectory.t_contact_s:.3f}) s, "
                f"got {before_contact_s!r}"
            )
        self.period_s = period_s
        if before_contact_s is None:
            self.cutoff_angle_rad = trajectory.cutoff_angle_rad
            self.cutoff_time_s = trajectory.t_contact_s
        else:
            self.cutoff_angle_rad = trajectory.contact_angle_rad
            self.cutoff_time_s = trajectory.t_contact_s - before_contact_s
        self.active = False
        self.cut_at_s: float | None = None

    def update(self, t_s: float, theta_l_rad: float, theta_l_dot_rad_s: float) -> bool:
        """True from the cycle whose torque would reach past the cut-off point on, for good."""
        if not self.active:
            t_next = t_s + self.period_s
            if (
                theta_l_rad + max(theta_l_dot_rad_s, 0.0) * self.period_s >= self.cutoff_angle_rad
                or t_next > self.cutoff_time_s
            ):
                self.active = True
                self.cut_at_s = t_s
        return self.active


@dataclass(frozen=True, slots=True)
class PdGains:
    """PD gains on an output coordinate, as a bandwidth: ë_cmd = −kp e − kd ė (1/s², 1/s)."""

    kp_per_s2: float
    kd_per_s: float


def gains_for_period(
    period_s: float, *, max_bandwidth_rad_s: float = 40.0, bandwidth_per_sample: float = 0.1
) -> PdGains:
    """Critically damped PD (kp = ω², kd = 2ω) with ω = min(ω_max, 0.1 / T).

    With the computed-torque law each coordinate is a double integrator, so ω is the closed
    loop's bandwidth. The torque computed at a sample is held for one period, a delay of
    about 1.5 T; ω T ≤ 0.1 keeps that delay's phase loss at the crossover (≈ 2.2 ω) under
    20°, so the loop stays well damped at T = 5 ms (ω = 20 rad/s) as at 1 ms (ω = 40).
    """
    if not (math.isfinite(period_s) and period_s > 0):
        raise UserError(f"period_s: must be > 0, got {period_s!r}")
    w = min(max_bandwidth_rad_s, bandwidth_per_sample / period_s)
    return PdGains(w * w, 2.0 * w)


class TorqueAllocator:
    """Motor torques for desired accelerations of (θ_L, φ), by mode and γ.

    τ = M q̈ + friction(q̇_desired) − R_SR τ_g(θ_L), with q̈ = T⁻¹[θ̈_L, φ̈]:
    q̈_S = ((1−γ) θ̈_L − φ̈) / R_S,  q̈_R = (γ θ̈_L + φ̈) / R_R. M is eq. (2)'s mass matrix with
    the payload in J_o. SDA-sun: the ring is locked, τ_R = 0 and τ_S = M_SS θ̈_L / R_S + ...;
    SDA-ring likewise. Friction is compensated at the desired motor speeds (noise-free and
    known ahead) with the smoothed sign. Each torque is clipped to :func:`torque_limit_nm`.
    """

    def __init__(self, cfg: Config, mode: Mode | str, gamma: float | None = None) -> None:
        self.cfg = cfg
        self.gamma = mode_gamma(cfg, mode, gamma)
        self.mode = Mode(mode)
        act = cfg.actuator.params()
        m = mass_matrix(act, loaded_output_inertia_kgm2(cfg))
        self.m_ss, self.m_sr, self.m_rr = float(m[0, 0]), float(m[0, 1]), float(m[1, 1])
        self.r_s, self.r_r = act.sun.r, act.ring.r
        self.sun, self.ring = act.sun, act.ring
        self.limit_sun_nm, self.limit_ring_nm = torque_limit_nm(cfg)
        self.drives_sun = self.mode is not Mode.SDA_RING
        self.drives_ring = self.mode is not Mode.SDA_SUN
        self._gravity_nm = gravity_torque_fn(cfg)  # per cycle: no config reads

    def motor_speeds_rad_s(self, link_speed_rad_s: float) -> tuple[float, float]:
        """Motor speeds (sun, ring) that give θ̇_L at this allocator's γ (eq. 6)."""
        g = self.gamma
        return (1.0 - g) * link_speed_rad_s / self.r_s, g * link_speed_rad_s / self.r_r

    def allocate(
        self, link_accel_rad_s2: float, internal_accel_rad_s2: float, link_speed_rad_s: float, theta_l_rad: float
    ) -> tuple[float, float]:
        """(τ_sun, τ_ring) N·m, clipped, for desired θ̈_L and φ̈, the desired θ̇_L (friction
        feedforward) and the link angle (gravity compensation).

        (0.0, 0.0) when any input, or either torque computed from them, is not a finite
        number: both motors get nothing rather than one a limit (or one a torque the other
        does not balance).
        """
        if (link_accel_rad_s2 + internal_accel_rad_s2 + link_speed_rad_s + theta_l_rad) * 0.0 != 0.0:
            return 0.0, 0.0
        g = self.gamma
        tau_g = self._gravity_nm(theta_l_rad)
        ws, wr = self.motor_speeds_rad_s(link_speed_rad_s)
        tau_s = tau_r = 0.0
        if self.mode is Mode.DMA:
            qdd_s = ((1.0 - g) * link_accel_rad_s2 - internal_accel_rad_s2) / self.r_s
            qdd_r = (g * link_accel_rad_s2 + internal_accel_rad_s2) / self.r_r
            tau_s = self.m_ss * qdd_s + self.m_sr * qdd_r
            tau_r = self.m_sr * qdd_s + self.m_rr * qdd_r
        elif self.mode is Mode.SDA_SUN:
            tau_s = self.m_ss * link_accel_rad_s2 / self.r_s
        else:
            tau_r = self.m_rr * link_accel_rad_s2 / self.r_r
        if self.drives_sun:
            tau_s += friction_torque_nm(self.sun.coulomb_nm, self.sun.viscous_nms, ws) - self.r_s * tau_g
        if self.drives_ring:
            tau_r += friction_torque_nm(self.ring.coulomb_nm, self.ring.viscous_nms, wr) - self.r_r * tau_g
        if (tau_s + tau_r) * 0.0 != 0.0:  # an overflow on the way: inf or NaN in either
            return 0.0, 0.0
        # Both finite here (a sum with an inf or NaN in it is not), so the plain clamp is safe.
        ls, lr = self.limit_sun_nm, self.limit_ring_nm
        return min(ls, max(-ls, tau_s)), min(lr, max(-lr, tau_r))


class Controller:
    """The approach controller an experiment calls once per cycle.

    ``Controller(cfg, mode, gamma, period_s)`` plans the approach from the config
    (``bench`` angles and link length, ``experiment.speed_m_s`` and ``cutoff_distance_m``,
    or the keyword overrides) and checks the planned motor speeds against
    ``actuator.*.velocity_limit_rad_s``.

    :meth:`update` takes the cycle's time (any clock; the first call is the start of the
    trajectory, and the link is taken to be at rest at ``bench.start_angle_rad`` then: the
    motor positions at that call define the link angle offset) and both motors'
    measurements, and returns (τ_sun, τ_ring) in N·m at the motor shafts. It tracks the
    trajectory with feedforward, friction and gravity compensation and a PD on the link
    angle/speed error and on the internal coordinate φ (DMA), and returns (0, 0) from the
    cut-off on; with ``track_through_contact`` it never cuts (the trajectory goes on at the
    impact speed past the contact angle) and the caller decides when the torques go to zero.
    """

    def __init__(
        self,
        cfg: Config,
        mode: Mode | str,
        gamma: float | None,
        period_s: float,
        *,
        speed_m_s: float | None = None,
        cutoff_distance_m: float | None = None,
        cutoff_before_contact_s: float | None = None,
        cruise_distance_m: float = 0.05,
        max_accel_rad_s2: float = 20.0,
        gains: PdGains | None = None,
        track_through_contact: bool = False,
    ) -> None:
        self.cfg = cfg
        # The sampling-rate trials' reaction: no cut-off, the caller zeroes the torques when its
        # observer detects the contact (the torque limits still apply).
        self.track_through_contact = bool(track_through_contact)
        self.allocator = TorqueAllocator(cfg, mode, gamma)
        self.mode = self.allocator.mode
        self.gamma = self.allocator.gamma
        self.gains = gains if gains is not None else gains_for_period(period_s)
        self.period_s = float(period_s)
        b, e = cfg.bench, cfg.experiment
        self.trajectory = ApproachTrajectory(
            b.start_angle_rad,
            b.contact_angle_rad,
            b.link_length_m,
            e.speed_m_s if speed_m_s is None else speed_m_s,
            cruise_distance_m=cruise_distance_m,
            cutoff_distance_m=e.cutoff_distance_m if cutoff_distance_m is None else cutoff_distance_m,
            max_accel_rad_s2=max_accel_rad_s2,
        )
        self.cutoff = TorqueCutoff(self.trajectory, self.period_s, before_contact_s=cutoff_before_contact_s)
        ws, wr = self.allocator.motor_speeds_rad_s(self.trajectory.link_speed_rad_s)
        for name, speed, motor in (("sun", ws, cfg.actuator.sun), ("ring", wr, cfg.actuator.ring)):
            if abs(speed) > motor.velocity_limit_rad_s:
                raise UserError(
                    f"experiment.speed_m_s: {self.trajectory.speed_m_s} m/s needs the {name} motor at "
                    f"{abs(speed):.0f} rad/s in {self.mode.value} (γ = {self.gamma:g}), above "
                    f"actuator.{name}.velocity_limit_rad_s = {motor.velocity_limit_rad_s:g}"
                )
        self._t0_s: float | None = None
        self._sun0_rad = self._ring0_rad = 0.0
        self._start_angle_rad = b.start_angle_rad  # per cycle: no config reads
        self.link_angle_rad = b.start_angle_rad
        self.link_speed_rad_s = 0.0
        self.tau_sun_nm = self.tau_ring_nm = 0.0

    @property
    def t_contact_s(self) -> float | None:
        """Planned contact time on the caller's clock (None before the first update)."""
        return None if self._t0_s is None else self._t0_s + self.trajectory.t_contact_s

    def update(self, t_s: float, sun_meas: Measurement | None, ring_meas: Measurement | None) -> tuple[float, float]:
        """One cycle: measurements in, (τ_sun, τ_ring) N·m out.

        A cycle whose data is incomplete gets exactly (0.0, 0.0) and changes nothing else
        (the start, the cut-off latch, the last link angle and speed stay as they were): a
        missing measurement (``None``, a lost FEEDBACK) or any field that is not a finite
        number, the time included (a lost SYNC gives NaN). Holding the previous cycle's
        measurement instead would drive the link on stale data, and a NaN reaching the clamp
        would command a limit; zero torque for one period costs a little tracking.
        """
        # cycle_data_complete(), inlined: this runs every cycle.
        if (
            sun_meas is None
            or ring_meas is None
            or (
                t_s
                + sun_meas.position_rad
                + sun_meas.velocity_rad_s
                + sun_meas.current_a
                + ring_meas.position_rad
                + ring_meas.velocity_rad_s
                + ring_meas.current_a
            )
            * 0.0
            != 0.0
        ):
            self.tau_sun_nm = self.tau_ring_nm = 0.0
            return 0.0, 0.0
        r_s, r_r = self.allocator.r_s, self.allocator.r_r
        if self._t0_s is None:
            self._t0_s = t_s
            self._sun0_rad = sun_meas.position_rad
            self._ring0_rad = ring_meas.position_rad
        t = t_s - self._t0_s
        ds = sun_meas.position_rad - self._sun0_rad
        dr = ring_meas.position_rad - self._ring0_rad
        theta_l = self._start_angle_rad + r_s * ds + r_r * dr
        theta_l_dot = r_s * sun_meas.velocity_rad_s + r_r * ring_meas.velocity_rad_s
        self.link_angle_rad, self.link_speed_rad_s = theta_l, theta_l_dot
        if not self.track_through_contact and self.cutoff.update(t, theta_l, theta_l_dot):
            self.tau_sun_nm = self.tau_ring_nm = 0.0
            return 0.0, 0.0
        g = self.gamma
        theta_d, speed_d, _ = self.trajectory.sample(t)
        # The torque is held over [t, t + T]: feed forward what the trajectory asks for in the
        # middle of that interval.
        _, speed_ff, accel_ff = self.trajectory.sample(t + 0.5 * self.period_s)
        kp, kd = self.gains.kp_per_s2, self.gains.kd_per_s
        link_accel = accel_ff + kp * (theta_d - theta_l) + kd * (speed_d - theta_l_dot)
        internal_accel = 0.0
        if self.mode is Mode.DMA:
            phi = r_r * dr - g * (theta_l - self._start_angle_rad)
            phi_dot = r_r * ring_meas.velocity_rad_s - g * theta_l_dot
            internal_accel = -kp * phi - kd * phi_dot
        tau = self.allocator.allocate(link_accel, internal_accel, speed_ff, theta_l)
        self.tau_sun_nm, self.tau_ring_nm = tau
        return tau


class SoftLimits:
    """The host's soft limits of one trial, derived from its plan: crossing one aborts the
    trial (the caller raises, so the motors get zero torque and are disabled), it is never
    a one-cycle clip.

    - Speed envelope around the planned approach: moving toward the target the link may
      go at most ``speed_factor`` × the planned speed *at its angle* plus ``speed_margin_m_s``
      (at the tip); the planned speed is read ``lag_m`` further along the approach, which
      allows the tracking lag during the acceleration (the planned speed only rises). Away
      from the target (a rebound), ``speed_factor`` × the planned contact speed + margin.
    - Angle limits: from ``start_margin_m`` behind the start angle to just past the target's
      maximum compression at the envelope's contact speed: the energy bound
      x = v √(m_r / k_eff) (all kinetic energy into the PRMS springs, no damping or friction,
      so larger than the real compression), × ``compression_factor`` + ``compression_margin_m``.
    - Never wider than the configured ``experiment`` limits (min/max_link_angle_rad,
      max_link_speed_rad_s).

    Angles rad, speeds rad/s on the link (θ_L, θ̇_L, positive toward the target); the
    margins are tip distances/speeds, m and m/s. :meth:`check` is cheap (a bisection on a
    table built here), for every cycle.
    """

    def __init__(
        self,
        min_angle_rad: float,
        max_angle_rad: float,
        angles_rad: list[float],
        speeds_rad_s: list[float],
        speed_factor: float,
        speed_margin_rad_s: float,
        lead_rad: float,
        reverse_speed_rad_s: float,
        max_speed_rad_s: float,
        why_max_angle: str,
        why_max_speed: str,
    ) -> None:
        self.min_angle_rad = min_angle_rad
        self.max_angle_rad = max_angle_rad
        self._angles = angles_rad
        self._speeds = speeds_rad_s
        self.speed_factor = speed_factor
        self.speed_margin_rad_s = speed_margin_rad_s
        self.lead_rad = lead_rad
        self.reverse_speed_rad_s = reverse_speed_rad_s
        self.max_speed_rad_s = max_speed_rad_s
        self._why_max_angle = why_max_angle
        self._why_max_speed = why_max_speed

    @classmethod
    def from_plan(
        cls,
        cfg: Config,
        trajectory: ApproachTrajectory,
        mode: Mode | str,
        *,
        speed_factor: float = 1.2,
        speed_margin_m_s: float = 0.05,
        lag_m: float = 0.01,
        start_margin_m: float = 0.02,
        compression_factor: float = 1.5,
        compression_margin_m: float = 0.005,
        table_points: int = 400,
    ) -> SoftLimits:
        """The limits for ``trajectory`` (the trial's plan) in ``mode``, on this bench."""
        e, tg = cfg.experiment, cfg.target
        length = trajectory.link_length_m
        # The planned speed as a function of the angle (monotonic: the speed never falls).
        ts = [trajectory.t_contact_s * k / (table_points - 1) for k in range(table_points)]
        angles: list[float] = []
        speeds: list[float] = []
        for t in ts:
            theta, speed, _ = trajectory.sample(t)
            if not angles or theta > angles[-1]:
                angles.append(theta)
                speeds.append(speed)
        v_env_m_s = speed_factor * trajectory.speed_m_s + speed_margin_m_s
        j_ref = reflected_inertia_kgm2(cfg.actuator.params(), parse_mode(mode))
        m_r_kg = (loaded_output_inertia_kgm2(cfg) + j_ref) / length**2
        k_eff = series(tg.k_d_n_per_m, tg.k_h_n_per_m)  # the contact layer in series with k_h
        compression_m = compression_factor * v_env_m_s * math.sqrt(m_r_kg / k_eff) + compression_margin_m
        plan_max_rad = trajectory.contact_angle_rad + compression_m / length
        plan_min_rad = trajectory.start_angle_rad - start_margin_m / length
        if plan_max_rad < e.max_link_angle_rad:
            max_angle, why_angle = (
                plan_max_rad,
                (f"the target's maximum compression at {v_env_m_s:.2f} m/s, {compression_m * 1e3:.0f} mm past contact"),
            )
        else:
            max_angle, why_angle = e.max_link_angle_rad, "experiment.max_link_angle_rad"
        if e.max_link_speed_rad_s < v_env_m_s / length:
            why_speed = "experiment.max_link_speed_rad_s"
        else:
            why_speed = "the trial's speed envelope"
        return cls(
            min_angle_rad=max(plan_min_rad, e.min_link_angle_rad),
            max_angle_rad=max_angle,
            angles_rad=angles,
            speeds_rad_s=speeds,
            speed_factor=speed_factor,
            speed_margin_rad_s=speed_margin_m_s / length,
            lead_rad=lag_m / length,
            reverse_speed_rad_s=min(v_env_m_s / length, e.max_link_speed_rad_s),
            max_speed_rad_s=e.max_link_speed_rad_s,
            why_max_angle=why_angle,
            why_max_speed=why_speed,
        )

    def planned_speed_rad_s(self, theta_l_rad: float) -> float:
        """The plan's link speed at this angle (0 before the start, the cruise speed past it)."""
        angles = self._angles
        i = _bisect_right(angles, theta_l_rad)
        if i == 0:
            return self._speeds[0]
        if i == len(angles):
            return self._speeds[-1]
        a0, a1 = angles[i - 1], angles[i]
        v0, v1 = self._speeds[i - 1], self._speeds[i]
        return v0 + (v1 - v0) * (theta_l_rad - a0) / (a1 - a0)

    def speed_limit_rad_s(self, theta_l_rad: float) -> float:
        """The highest link speed toward the target allowed at this angle, rad/s."""
        envelope = self.speed_factor * self.planned_speed_rad_s(theta_l_rad + self.lead_rad) + self.speed_margin_rad_s
        return min(envelope, self.max_speed_rad_s)

    def check(self, theta_l_rad: float, theta_l_dot_rad_s: float) -> str | None:
        """None within the limits; otherwise a sentence naming the limit and the value
        (a NaN is outside every limit)."""
        if not (self.min_angle_rad <= theta_l_rad <= self.max_angle_rad):
            if theta_l_rad != theta_l_rad:
                return "soft limit: link angle nan is not a number"
            which = self._why_max_angle if theta_l_rad > self.min_angle_rad else "behind the start of the approach"
            return (
                f"soft limit: link angle {theta_l_rad:.3f} rad outside [{self.min_angle_rad:.3f}, "
                f"{self.max_angle_rad:.3f}] rad ({which})"
            )
        if theta_l_dot_rad_s >= 0.0:
            limit = self.speed_limit_rad_s(theta_l_rad)
            if theta_l_dot_rad_s <= limit:
                return None
            planned = self.planned_speed_rad_s(theta_l_rad + self.lead_rad)
            why = (
                self._why_max_speed
                if limit == self.max_speed_rad_s
                else f"the trial's speed envelope: {self.speed_factor:g} × planned {planned:.2f} + "
                f"{self.speed_margin_rad_s:.2f} rad/s at this angle"
            )
            return (
                f"soft limit: link speed {theta_l_dot_rad_s:.2f} rad/s above {limit:.2f} rad/s at "
                f"{theta_l_rad:.3f} rad ({why})"
            )
        if -theta_l_dot_rad_s <= self.reverse_speed_rad_s:
            return None
        if theta_l_dot_rad_s != theta_l_dot_rad_s:
            return f"soft limit: link speed {theta_l_dot_rad_s} is not a number"
        return (
            f"soft limit: link speed {theta_l_dot_rad_s:.2f} rad/s away from the target, beyond "
            f"{self.reverse_speed_rad_s:.2f} rad/s"
        )
