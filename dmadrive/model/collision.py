"""The robot–target collision (MODEL.md §2): the one-mass closed form and the switching
simulation.

Sign convention: one axis along the contact normal, positive into the target (and along
gravity when ``gravity`` is on). x_r is the robot's contact point, x_h the PRMS plate, both
0 at first contact (t = 0), the robot arriving at ẋ_r = v₀ ≥ 0, the plate at rest. δ = x_r −
x_h is the compression of the contact layer (soft layer, and padding if any, MODEL.md §2).

    F_env = k_c δ + c_c δ̇       while the robot touches the layer (δ > 0 and F_env > 0)
    F_s   = k_h x_h             the force the PRMS spring measures (the "peak force")

    m_r ẍ_r = m_r g − F_env − c_act ẋ_r − F_c sign(ẋ_r)
    m_h ẍ_h = F_env − F_s

c_act and F_c are the actuator's friction at the tip (:mod:`.friction`); the Coulomb term
is handled as stick–slip (the robot sticks when its velocity reaches zero and the other
forces on it stay within ±F_c), so it never chatters. Gravity acts on the robot only: the
plate's weight is carried by the preloaded PRMS spring, so x_h is measured from its rest.

Every phase (touching or not × sliding forward, sliding back or stuck) is a linear system
with a constant input. :class:`LinearContactModel` writes each phase as one 5×5 matrix on
the augmented state z = [x_r, ẋ_r, x_h, ẋ_h, 1] and holds the switching rules; the adaptive
simulation here and the vectorised sweep (:mod:`.sweep`) share it.

The closed form is the continuous-contact, one-mass reduction of MODEL.md §2 with ζ < 1
(and the overdamped/critically damped solutions for ζ ≥ 1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import solve_ivp

from .padding import contact_layer, one_mass_spring_damper
from .params import STANDARD_GRAVITY_M_S2, PaddingParams, TargetParams

# Phase index p = 3 * touching + friction state.
SLIDE_FORWARD, SLIDE_BACK, STUCK = 0, 1, 2
N_PHASES = 6
CONTACT_EVENT, FRICTION_EVENT = 0, 1


@dataclass(frozen=True, eq=False)
class CollisionResult:
    """One collision.

    ``peak_force_n`` is the peak of F_s = k_h x_h (N), the force the PRMS spring measures;
    ``time_to_peak_s`` counts from first contact (inf when an overdamped closed form only
    approaches its static force). ``contacts`` is the number of contact phases (1 without
    micro-detachments). The simulation also returns its trace at the solver's points:
    ``t_s``, ``force_n`` (F_s), ``contact_force_n`` (F_env) and the states; the closed form
    gives its own one-mass trace up to twice the time to peak.
    """

    peak_force_n: float
    time_to_peak_s: float
    model: str
    robot_mass_kg: float
    contacts: int = 1
    peak_contact_force_n: float = math.nan
    duration_s: float = math.nan
    t_s: np.ndarray | None = field(default=None, repr=False)
    force_n: np.ndarray | None = field(default=None, repr=False)
    contact_force_n: np.ndarray | None = field(default=None, repr=False)
    robot_position_m: np.ndarray | None = field(default=None, repr=False)
    robot_velocity_m_s: np.ndarray | None = field(default=None, repr=False)
    plate_position_m: np.ndarray | None = field(default=None, repr=False)
    plate_velocity_m_s: np.ndarray | None = field(default=None, repr=False)


# --------------------------------------------------------------------------- checks


def check_case(
    m_r_kg: float,
    target: TargetParams,
    v0_m_s: float,
    *,
    c_act_n_s_per_m: float = 0.0,
    coulomb_n: float = 0.0,
    duration_s: float | None = None,
    weight_n: float | None = None,
) -> None:
    """Raise ValueError naming the first bad input (physics stays free of project errors;
    :class:`dmadrive.errors.UserError` is a ValueError, the CLI re-raises as one)."""
    checks = [
        ("robot mass m_r", m_r_kg, "> 0"),
        ("target k_h", target.k_h, "> 0"),
        ("target m_h", target.m_h, "> 0"),
        ("target k_d", target.k_d, "> 0"),
        ("target c_d", target.c_d, ">= 0"),
        ("speed v0", v0_m_s, ">= 0"),
        ("actuator damping c_act", c_act_n_s_per_m, ">= 0"),
        ("actuator Coulomb force", coulomb_n, ">= 0"),
    ]
    if duration_s is not None:
        checks.append(("duration", duration_s, "> 0"))
    if weight_n is not None and not math.isfinite(weight_n):
        raise ValueError(f"weight along the contact: must be finite, got {weight_n}")
    for name, value, rule in checks:
        ok = value > 0 if rule == "> 0" else value >= 0
        if not (ok and math.isfinite(value)):
            raise ValueError(f"{name}: must be {rule}, got {value}")


def gravity_m_s2(gravity: bool) -> float:
    return STANDARD_GRAVITY_M_S2 if gravity else 0.0


def robot_acceleration_m_s2(m_r_kg, gravity: bool, weight_n=None):
    """The constant acceleration gravity gives the robot along the contact, m/s²: g for a
    falling mass (``gravity``), or ``weight_n``/m_r when only part of the robot's effective
    mass has weight along the contact (the payload on the bench link, MODEL.md eq. 2's
    T_L). Floats or arrays."""
    if weight_n is None:
        return gravity_m_s2(gravity) * np.ones_like(np.asarray(m_r_kg, dtype=float))
    return np.asarray(weight_n, dtype=float) / np.asarray(m_r_kg, dtype=float)


def default_duration_s(
    m_r_kg: float,
    target: TargetParams,
    v0_m_s: float,
    *,
    gravity: bool = False,
    padding: PaddingParams | None = None,
    weight_n: float | None = None,
) -> float:
    """How long the simulation runs by default, s: :func:`default_window_s` of the case."""
    k_eff, _ = one_mass_spring_damper(target, padding)
    accel = robot_acceleration_m_s2(m_r_kg, gravity, weight_n)
    return float(default_window_s(m_r_kg + target.m_h, k_eff, v0_m_s, accel_m_s2=accel))


def default_window_s(m_eff_kg, k_eff_n_per_m, v0_m_s, *, accel_m_s2=0.0):
    """Two periods of the one-mass oscillation (the first impact and its
    micro-detachments, with margin) plus, when gravity pulls the robot back with
    ``accel_m_s2``, the flight of a rebound at the arrival speed (at most eight periods),
    so that a second impact after a bounce is seen too. s; numpy arrays broadcast."""
    period = 2.0 * np.pi / np.sqrt(np.asarray(k_eff_n_per_m, dtype=float) / np.asarray(m_eff_kg, dtype=float))
    accel = np.asarray(accel_m_s2, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        flight = np.where(accel > 0.0, np.minimum(2.0 * np.asarray(v0_m_s, dtype=float) / accel, 8.0 * period), 0.0)
    return 2.0 * period + flight


# --------------------------------------------------------------------------- closed form


def one_mass_peak(
    m_kg: float, k_n_per_m: float, c_n_s_per_m: float, v0_m_s: float, x_g_m: float
) -> tuple[float, float]:
    """First maximum of x for m ẍ + c ẋ + k x = k x_g, x(0) = 0, ẋ(0) = v₀ ≥ 0.

    Returns (x_max m, t_max s). For 0 ≤ ζ < 1 this is MODEL.md's form (the maxima are the
    zeros of ẏ at even multiples of π, hence 2kπ with k = 0 or 1); for ζ ≥ 1 the overdamped
    or critically damped solution. When x only creeps up to x_g (overdamped, no
    overshoot) the supremum x_g is returned with t = inf. Never NaN.
    """
    omega_n = math.sqrt(k_n_per_m / m_kg)
    zeta = c_n_s_per_m / (2.0 * math.sqrt(k_n_per_m * m_kg))
    y0 = -x_g_m
    if v0_m_s == 0.0 and x_g_m <= 0.0:
        return 0.0, 0.0  # nothing pushes: the contact never builds up
    if zeta < 1.0 - 1e-9:
        s = math.sqrt(1.0 - zeta * zeta)
        omega_d = omega_n * s
        amp = math.hypot(y0, (v0_m_s + zeta * omega_n * y0) / omega_d)
        phi = math.atan2(-v0_m_s - zeta * omega_n * y0, omega_d * y0)
        base = -math.atan(zeta / s) - phi
        t = min(tt for tt in (base + 2.0 * np.pi * k for k in (-1, 0, 1, 2)) if tt > 0.0) / omega_d
        return x_g_m + amp * math.exp(-zeta * omega_n * t) * s, t
    if zeta <= 1.0 + 1e-9:  # critically damped: y = (C1 + C2 t) e^(−ω t)
        c1, c2 = y0, v0_m_s + omega_n * y0
        t = 1.0 / omega_n - c1 / c2 if c2 > 0.0 else -1.0
        if t > 0.0:
            return x_g_m + (c1 + c2 * t) * math.exp(-omega_n * t), t
        return max(x_g_m, 0.0), math.inf
    root = math.sqrt(zeta * zeta - 1.0)
    r1, r2 = -omega_n * (zeta - root), -omega_n * (zeta + root)  # slow, fast
    c1 = (v0_m_s - r2 * y0) / (r1 - r2)
    c2 = y0 - c1
    ratio = -c2 * r2 / (c1 * r1) if c1 != 0.0 else math.inf
    if ratio > 1.0 and math.isfinite(ratio):
        t = math.log(ratio) / (r1 - r2)
        return x_g_m + c1 * math.exp(r1 * t) + c2 * math.exp(r2 * t), t
    return max(x_g_m, 0.0), math.inf


def one_mass_trace(m_kg: float, k: float, c: float, v0_m_s: float, x_g_m: float, t_s: np.ndarray) -> np.ndarray:
    """x(t) of the same one-mass system (continuous contact), m."""
    omega_n = math.sqrt(k / m_kg)
    zeta = c / (2.0 * math.sqrt(k * m_kg))
    y0 = -x_g_m
    if zeta < 1.0 - 1e-9:
        omega_d = omega_n * math.sqrt(1.0 - zeta * zeta)
        b = (v0_m_s + zeta * omega_n * y0) / omega_d
        y = np.exp(-zeta * omega_n * t_s) * (y0 * np.cos(omega_d * t_s) + b * np.sin(omega_d * t_s))
    elif zeta <= 1.0 + 1e-9:
        y = (y0 + (v0_m_s + omega_n * y0) * t_s) * np.exp(-omega_n * t_s)
    else:
        root = math.sqrt(zeta * zeta - 1.0)
        r1, r2 = -omega_n * (zeta - root), -omega_n * (zeta + root)
        c1 = (v0_m_s - r2 * y0) / (r1 - r2)
        y = c1 * np.exp(r1 * t_s) + (y0 - c1) * np.exp(r2 * t_s)
    return x_g_m + y


def closed_form_collision(
    m_r_kg: float,
    target: TargetParams,
    v0_m_s: float,
    *,
    gravity: bool = False,
    c_extra_n_s_per_m: float = 0.0,
    coulomb_n: float = 0.0,
    padding: PaddingParams | None = None,
    weight_n: float | None = None,
) -> CollisionResult:
    """The one-mass closed form of MODEL.md §2 (continuous contact).

    m_eff = m_r + m_h, k_eff = (1/k_c + 1/k_h)⁻¹, c_eff = c_c + ``c_extra`` (the actuator's
    damping at the tip), x_g = (W − F_c)/k_eff with W = m_eff g (``gravity``, MODEL.md's
    form) or ``weight_n``: the Coulomb force opposes the motion, and the motion is forward
    up to the first maximum, so it acts like a constant force there. Peak force
    F_max = k_eff x_max (N).
    """
    check_case(m_r_kg, target, v0_m_s, c_act_n_s_per_m=c_extra_n_s_per_m, coulomb_n=coulomb_n, weight_n=weight_n)
    k_eff, c_eff = one_mass_spring_damper(target, padding)
    c_eff += c_extra_n_s_per_m
    m_eff = m_r_kg + target.m_h
    push = m_eff * gravity_m_s2(gravity) if weight_n is None else weight_n
    x_g = (push - coulomb_n) / k_eff
    x_max, t_max = one_mass_peak(m_eff, k_eff, c_eff, v0_m_s, x_g)
    t_end = 2.0 * t_max if math.isfinite(t_max) and t_max > 0 else 2.0 * math.pi * math.sqrt(m_eff / k_eff)
    t = np.linspace(0.0, t_end, 401)
    x = one_mass_trace(m_eff, k_eff, c_eff, v0_m_s, x_g, t)
    force = k_eff * x
    return CollisionResult(
        peak_force_n=k_eff * x_max,
        time_to_peak_s=t_max,
        model="closed-form",
        robot_mass_kg=m_r_kg,
        contacts=1,
        peak_contact_force_n=k_eff * x_max,
        duration_s=t_end,
        t_s=t,
        force_n=force,
        contact_force_n=np.maximum(force, 0.0),
    )


# --------------------------------------------------------------------------- the switching model


class LinearContactModel:
    """The switching two-mass model as linear phases, for one case or many (numpy arrays
    of shape (n,) for every parameter).

    Phase p = 3 · touching + friction state (SLIDE_FORWARD, SLIDE_BACK, STUCK). Without a
    Coulomb force the friction state stays SLIDE_FORWARD, whose Coulomb term is then zero.
    A phase ends when its event function crosses from negative to ≥ 0:

    - touching: −F_env (the layer would pull: separation);
    - apart: min(δ, F_env) (the gap closes, or the layer recovers while still compressed);
    - sliding with sign s: −s ẋ_r (the robot comes to rest);
    - stuck: |f| − F_c, f = m_r g − F_env the force that friction has to hold.
    """

    def __init__(self, m_r_kg, k_h, m_h, k_c, c_c, c_act, g_m_s2, coulomb_n) -> None:
        arrays = np.broadcast_arrays(
            *(np.asarray(v, dtype=float) for v in (m_r_kg, k_h, m_h, k_c, c_c, c_act, g_m_s2, coulomb_n))
        )
        self.m_r, self.k_h, self.m_h, self.k_c, self.c_c, self.c_act, self.g, self.coulomb = (
            np.atleast_1d(a) for a in arrays
        )
        self.n = self.m_r.shape[0]
        self.has_coulomb = self.coulomb > 0.0

    @classmethod
    def for_case(
        cls,
        m_r_kg,
        target: TargetParams,
        *,
        gravity: bool,
        c_act_n_s_per_m=0.0,
        coulomb_n=0.0,
        padding: PaddingParams | None = None,
        weight_n=None,
    ) -> LinearContactModel:
        k_c, c_c = contact_layer(target, padding)
        accel = robot_acceleration_m_s2(m_r_kg, gravity, weight_n)
        return cls(m_r_kg, target.k_h, target.m_h, k_c, c_c, c_act_n_s_per_m, accel, coulomb_n)

    def matrices(self) -> np.ndarray:
        """Ā for every phase, shape (n, 6, 5, 5): ż = Ā z on z = [x_r, ẋ_r, x_h, ẋ_h, 1]."""
        a = np.zeros((self.n, N_PHASES, 5, 5))
        for touching in (0, 1):
            kc, cc = touching * self.k_c, touching * self.c_c
            for fric, sign in ((SLIDE_FORWARD, 1.0), (SLIDE_BACK, -1.0), (STUCK, 0.0)):
                m = a[:, 3 * touching + fric]
                if fric != STUCK:
                    m[:, 0, 1] = 1.0
                    m[:, 1, 0] = -kc / self.m_r
                    m[:, 1, 1] = -(cc + self.c_act) / self.m_r
                    m[:, 1, 2] = kc / self.m_r
                    m[:, 1, 3] = cc / self.m_r
                    m[:, 1, 4] = self.g - sign * self.coulomb / self.m_r
                m[:, 2, 3] = 1.0
                m[:, 3, 0] = kc / self.m_h
                m[:, 3, 1] = cc / self.m_h
                m[:, 3, 2] = -(kc + self.k_h) / self.m_h
                m[:, 3, 3] = -cc / self.m_h
        return a

    # Linear functionals of z, shape (n, 5).
    def layer_force_vector(self) -> np.ndarray:
        return np.stack([self.k_c, self.c_c, -self.k_c, -self.c_c, np.zeros(self.n)], axis=-1)

    def compression_vector(self) -> np.ndarray:
        return np.tile(np.array([1.0, 0.0, -1.0, 0.0, 0.0]), (self.n, 1))

    def fastest_omega_rad_s(self) -> np.ndarray:
        """Largest |eigenvalue| of the touching phase: the plate on the contact layer."""
        a = self.matrices()[:, 3 + SLIDE_FORWARD, :4, :4]
        return np.max(np.abs(np.linalg.eigvals(a)), axis=-1)

    def event_values(self, touching: np.ndarray, fric: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Both event functions at states z (shape (n, 5) or (n, m, 5) for m points each),
        shape (..., 2): [contact event, friction event]; −inf where no friction event."""
        force = np.einsum("nk,n...k->n...", self.layer_force_vector(), z)
        return self.events_from(touching, fric, force, z[..., 0] - z[..., 2], z[..., 1])

    def events_from(
        self, touching: np.ndarray, fric: np.ndarray, force: np.ndarray, delta: np.ndarray, v_r: np.ndarray
    ) -> np.ndarray:
        """The event functions from the layer force F_env (as if touching), the
        compression δ and the robot speed ẋ_r, each of shape (n,) or (n, m)."""
        return np.stack(
            [self.contact_event(touching, force, delta), self.friction_event(touching, fric, force, v_r)], axis=-1
        )

    def contact_event(self, touching: np.ndarray, force: np.ndarray, delta: np.ndarray) -> np.ndarray:
        """−F_env while touching (separation), min(δ, F_env) while apart (touching again)."""
        t = touching.reshape(force.shape[:1] + (1,) * (force.ndim - 1))
        return np.where(t == 1, -force, np.minimum(delta, force))

    def friction_event(self, touching: np.ndarray, fric: np.ndarray, force: np.ndarray, v_r: np.ndarray) -> np.ndarray:
        """−s ẋ_r while sliding with sign s (coming to rest), |m_r g − F_env| − F_c while
        stuck (slipping); −inf without a Coulomb force."""
        if not self.has_coulomb.any():
            return np.full(force.shape, -np.inf)
        shape = (self.n,) + (1,) * (force.ndim - 1)
        t, f_mode = touching.reshape(shape), fric.reshape(shape)
        held = (self.m_r * self.g).reshape(shape) - t * force
        sign = np.where(f_mode == SLIDE_BACK, -1.0, 1.0)
        friction = np.where(f_mode == STUCK, np.abs(held) - self.coulomb.reshape(shape), -sign * v_r)
        return np.where(self.has_coulomb.reshape(shape), friction, -np.inf)

    def initial_state(self, v0_m_s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(touching, friction state, z) at first contact: touching, the robot arriving at v₀."""
        z = np.zeros((self.n, 5))
        z[:, 1] = np.broadcast_to(np.asarray(v0_m_s, dtype=float), (self.n,))
        z[:, 4] = 1.0
        touching = np.ones(self.n, dtype=np.int64)
        fric = np.full(self.n, SLIDE_FORWARD, dtype=np.int64)
        at_rest = self.has_coulomb & (z[:, 1] == 0.0)
        fric = np.where(at_rest, self._rest_state(touching, z, force_slide=np.zeros(self.n, bool)), fric)
        return touching, fric, z

    def _held_force(self, touching: np.ndarray, z: np.ndarray) -> np.ndarray:
        force = np.einsum("nk,nk->n", self.layer_force_vector(), z)
        return self.m_r * self.g - touching * force

    def _rest_state(self, touching: np.ndarray, z: np.ndarray, force_slide: np.ndarray) -> np.ndarray:
        held = self._held_force(touching, z)
        stick = (np.abs(held) <= self.coulomb) & ~force_slide
        return np.where(stick, STUCK, np.where(held > 0.0, SLIDE_FORWARD, SLIDE_BACK))

    def switch(self, touching: np.ndarray, fric: np.ndarray, z: np.ndarray, event: np.ndarray):
        """Apply the events ``event`` (CONTACT_EVENT or FRICTION_EVENT per case) at states z.

        Returns the new (touching, friction state, z). A contact event toggles touching; a
        robot that comes to rest gets ẋ_r = 0 exactly and sticks if friction can hold it;
        a stuck robot slips in the direction of the force once it exceeds F_c, and is
        re-examined whenever the contact changes (touching again makes F_env jump).
        """
        z = z.copy()
        touching = np.where(event == CONTACT_EVENT, 1 - touching, touching)
        came_to_rest = (event == FRICTION_EVENT) & (fric != STUCK)
        z[came_to_rest, 1] = 0.0
        slips = (event == FRICTION_EVENT) & (fric == STUCK)
        at_rest = self.has_coulomb & (came_to_rest | (fric == STUCK))
        fric = np.where(at_rest, self._rest_state(touching, z, force_slide=slips), fric)
        return touching, fric, z


def collision_energy_j(
    m_r_kg: float,
    target: TargetParams,
    result: CollisionResult,
    *,
    gravity: bool = False,
    padding: PaddingParams | None = None,
    weight_n: float | None = None,
) -> np.ndarray:
    """Mechanical energy along a simulated trace, J: kinetic energy of both masses, the
    PRMS spring, the contact layer while compressed, and gravity on the robot (zero at
    first contact). Without damping and friction it stays constant."""
    x_r, v_r = result.robot_position_m, result.robot_velocity_m_s
    x_h, v_h = result.plate_position_m, result.plate_velocity_m_s
    if result.t_s is None or x_r is None or v_r is None or x_h is None or v_h is None:
        raise ValueError("energy needs a simulated trace")
    k_c, _ = contact_layer(target, padding)
    delta = np.maximum(x_r - x_h, 0.0)
    return (
        0.5 * m_r_kg * v_r**2
        + 0.5 * target.m_h * v_h**2
        + 0.5 * target.k_h * x_h**2
        + 0.5 * k_c * delta**2
        - m_r_kg * float(robot_acceleration_m_s2(m_r_kg, gravity, weight_n)) * x_r
    )


# --------------------------------------------------------------------------- adaptive simulation


def simulate_collision(
    m_r_kg: float,
    target: TargetParams,
    v0_m_s: float,
    *,
    gravity: bool = False,
    c_act_n_s_per_m: float = 0.0,
    coulomb_n: float = 0.0,
    padding: PaddingParams | None = None,
    duration_s: float | None = None,
    weight_n: float | None = None,
    rtol: float = 1e-9,
    max_phases: int = 100_000,
) -> CollisionResult:
    """The switching simulation: scipy ``solve_ivp`` (DOP853) phase by phase, each phase
    ended by a terminal event (separation, touching again, coming to rest, slipping) and
    the plate's turning points located by a non-terminal event, so the peak of F_s and its
    time are exact to the solver's tolerance ``rtol``.

    ``gravity`` puts g on the whole robot (a falling mass); ``weight_n`` instead is the
    constant force gravity puts on it along the contact, N (the payload's weight on the
    bench link). ``duration_s`` None: :func:`default_duration_s`. Returns the trace at the
    solver's points (plus the event points).
    """
    check_case(
        m_r_kg,
        target,
        v0_m_s,
        c_act_n_s_per_m=c_act_n_s_per_m,
        coulomb_n=coulomb_n,
        duration_s=duration_s,
        weight_n=weight_n,
    )
    model = LinearContactModel.for_case(
        m_r_kg,
        target,
        gravity=gravity,
        c_act_n_s_per_m=c_act_n_s_per_m,
        coulomb_n=coulomb_n,
        padding=padding,
        weight_n=weight_n,
    )
    if duration_s is None:
        t_end = default_duration_s(m_r_kg, target, v0_m_s, gravity=gravity, padding=padding, weight_n=weight_n)
    else:
        t_end = float(duration_s)
    mats = model.matrices()[0]
    fast_period = 2.0 * math.pi / float(model.fastest_omega_rad_s()[0])
    max_step = fast_period / 16.0  # events are found from sign changes between steps
    touching, fric, z = model.initial_state(v0_m_s)
    scale = max(v0_m_s, abs(float(model.g[0])) * fast_period, 1e-6)
    atol = np.array([scale * fast_period, scale, scale * fast_period, scale]) * rtol * 1e-2

    times: list[np.ndarray] = []
    states: list[np.ndarray] = []
    touch_flags: list[np.ndarray] = []
    peak, t_peak = 0.0, 0.0
    contacts = 1
    t = 0.0
    for _ in range(max_phases):
        p = 3 * int(touching[0]) + int(fric[0])
        a = mats[p]
        events = _phase_events(model, touching, fric, t)
        sol = solve_ivp(
            lambda _t, y, a=a: a[:4, :4] @ y + a[:4, 4],
            (t, t_end),
            z[0, :4],
            method="DOP853",
            rtol=rtol,
            atol=atol,
            max_step=max_step,
            events=events,
        )
        times.append(sol.t)
        states.append(sol.y.T)
        touch_flags.append(np.full(sol.t.shape, int(touching[0])))
        for t_ev, y_ev in zip(sol.t_events[-1], sol.y_events[-1], strict=True):  # the plate turning forward → back
            if target.k_h * y_ev[2] > peak:
                peak, t_peak = target.k_h * y_ev[2], float(t_ev)
        if sol.status == -1:
            raise RuntimeError(f"collision simulation failed at t = {t:.6g} s: {sol.message}")
        if sol.status != 1:
            break
        ended = [(ts[0], i) for i, ts in enumerate(sol.t_events[:-1]) if len(ts)]
        t_ev, which = min(ended)
        y_ev = sol.y_events[which][0]
        t = float(t_ev)
        z = np.append(y_ev, 1.0)[None, :]
        was_touching = int(touching[0])
        touching, fric, z = model.switch(touching, fric, z, np.array([which]))
        contacts += int(touching[0] == 1 and was_touching == 0)
        if t >= t_end:
            break
    else:
        raise RuntimeError(f"collision simulation did not finish within {max_phases} phases")

    t_s = np.concatenate(times)
    y = np.concatenate(states)
    touch = np.concatenate(touch_flags)
    force = target.k_h * y[:, 2]
    i = int(np.argmax(force))
    if force[i] > peak:  # a maximum at the end of the window, not a turning point
        peak, t_peak = float(force[i]), float(t_s[i])
    k_c, c_c = contact_layer(target, padding)
    contact_force = np.where(touch == 1, np.maximum(k_c * (y[:, 0] - y[:, 2]) + c_c * (y[:, 1] - y[:, 3]), 0.0), 0.0)
    return CollisionResult(
        peak_force_n=peak,
        time_to_peak_s=t_peak,
        model="simulation",
        robot_mass_kg=m_r_kg,
        contacts=contacts,
        peak_contact_force_n=float(contact_force.max()),
        duration_s=t_end,
        t_s=t_s,
        force_n=force,
        contact_force_n=contact_force,
        robot_position_m=y[:, 0],
        robot_velocity_m_s=y[:, 1],
        plate_position_m=y[:, 2],
        plate_velocity_m_s=y[:, 3],
    )


def _phase_events(model: LinearContactModel, touching: np.ndarray, fric: np.ndarray, t0: float) -> list:
    """solve_ivp events of the current phase: the switching events (terminal, rising
    through zero) and, last, the plate's turning point ẋ_h = 0 going back (non-terminal).

    Each switching event reads −1 at the phase's start t0. A phase begins where the
    previous one's event function crossed zero, so the new phase's function starts at
    about zero with either sign; were it a hair positive and a short dip back missed, the
    phase could run on inconsistent (the robot apart from a layer it compresses). Pinned
    to −1 at t0, a function that is ≥ 0 at the end of any step fires: an event is seen
    when its function has changed sign at a step's end, as in the vectorised sweep.

    Plain-float versions of :meth:`LinearContactModel.event_values` (one case), because
    the solver calls them at every step.
    """
    k_c, c_c = float(model.k_c[0]), float(model.c_c[0])
    weight, coulomb = float(model.m_r[0] * model.g[0]), float(model.coulomb[0])
    is_touching, mode = int(touching[0]) == 1, int(fric[0])
    sign = -1.0 if mode == SLIDE_BACK else 1.0

    def contact(t: float, y: np.ndarray) -> float:
        if t <= t0:
            return -1.0
        force = k_c * (y[0] - y[2]) + c_c * (y[1] - y[3])
        return -force if is_touching else min(y[0] - y[2], force)

    def friction(t: float, y: np.ndarray) -> float:
        if t <= t0:
            return -1.0
        if mode != STUCK:
            return -sign * y[1]
        force = k_c * (y[0] - y[2]) + c_c * (y[1] - y[3]) if is_touching else 0.0
        return abs(weight - force) - coulomb

    def turning(_t: float, y: np.ndarray) -> float:
        return y[3]

    events = [contact]
    if model.has_coulomb[0]:
        events.append(friction)
    # solve_ivp reads an event's options from attributes of the function itself, which a
    # Callable type cannot declare.
    for ev in events:
        ev.terminal, ev.direction = True, 1.0  # type: ignore[attr-defined]
    turning.terminal, turning.direction = False, -1.0  # type: ignore[attr-defined]
    return [*events, turning]
