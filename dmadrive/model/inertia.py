"""Inertias of the DMA (MODEL.md §1): mass matrix, reflected inertia, γ, effective mass.

Sign convention: positive motor angles and speeds drive the output positively through
θ̇_L = R_S θ̇_S + R_R θ̇_R. All inertias in kg·m², masses in kg, lengths in m.
"""

from __future__ import annotations

import numpy as np

from .params import ActuatorParams, LinkParams, Mode


def output_inertia_kgm2(act: ActuatorParams, link: LinkParams) -> float:
    """J_o = J_C + J_L, the inertia on the output side of the differential (payload excluded)."""
    return act.carrier_inertia_kgm2 + link.inertia_kgm2


def mass_matrix(act: ActuatorParams, j_o_kgm2: float) -> np.ndarray:
    """Motor-side mass matrix M of eq. (2) for q = [θ_S, θ_R], with J_o on the output."""
    rs, rr = act.sun.r, act.ring.r
    return np.array(
        [
            [act.sun.inertia_kgm2 + rs * rs * j_o_kgm2, rs * rr * j_o_kgm2],
            [rs * rr * j_o_kgm2, act.ring.inertia_kgm2 + rr * rr * j_o_kgm2],
        ]
    )


def reflected_inertia_kgm2(act: ActuatorParams, mode: Mode) -> float:
    """The actuator's reflected (impulsive) inertia at the output, J_ref, without J_o.

    DMA: (R_S²/J_S + R_R²/J_R)⁻¹ (independent of γ); SDA-sun: J_S/R_S²; SDA-ring: J_R/R_R².
    """
    js, jr = act.sun.inertia_kgm2, act.ring.inertia_kgm2
    rs, rr = act.sun.r, act.ring.r
    mode = Mode(mode)
    if mode is Mode.DMA:
        return 1.0 / (rs * rs / js + rr * rr / jr)
    if mode is Mode.SDA_SUN:
        return js / (rs * rs)
    return jr / (rr * rr)


def sda_reflected_inertia_kgm2(motor_inertia_kgm2: float, gear_ratio: float) -> float:
    """A plain single-drive actuator: J_ref = N² J_act."""
    return gear_ratio * gear_ratio * motor_inertia_kgm2


def gamma_opt(act: ActuatorParams) -> float:
    """γ that minimises kinetic energy at a given output speed (eq. 7)."""
    js, jr = act.sun.inertia_kgm2, act.ring.inertia_kgm2
    rs, rr = act.sun.r, act.ring.r
    return rr * rr * js / (rr * rr * js + rs * rs * jr)


def motor_speeds_rad_s(act: ActuatorParams, link_speed_rad_s: float, gamma: float) -> tuple[float, float]:
    """Motor speeds (sun, ring) for output speed θ̇_L and internal ratio γ (eq. 6)."""
    return (
        (1.0 - gamma) * link_speed_rad_s / act.sun.r,
        gamma * link_speed_rad_s / act.ring.r,
    )


def gamma_of(act: ActuatorParams, sun_speed_rad_s: float, ring_speed_rad_s: float) -> float:
    """γ = R_R θ̇_R / θ̇_L; NaN when the output is at rest."""
    out = act.sun.r * sun_speed_rad_s + act.ring.r * ring_speed_rad_s
    if out == 0.0:
        return float("nan")
    return act.ring.r * ring_speed_rad_s / out


def effective_mass_kg(link: LinkParams, reflected_inertia_kgm2_: float) -> float:
    """m_r = M_pl + (J_L + J_ref) / l², the robot's effective mass at the contact point."""
    return link.payload_kg + (link.inertia_kgm2 + reflected_inertia_kgm2_) / link.length_m**2
