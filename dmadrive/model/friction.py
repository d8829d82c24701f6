"""Drive-train friction reduced to the contact point (MODEL.md §1).

By power balance a motor torque T at motor speed θ̇ does work T θ̇. With the internal
speed ratio γ the motor speeds are θ̇_S = (1 − γ) θ̇_L / R_S and θ̇_R = γ θ̇_L / R_R, and the
tip speed is ẋ = l θ̇_L, so the two drive trains' viscous and Coulomb friction appear at
the tip as

    c_act(γ)   = ( v_S (1 − γ)² / R_S² + v_R γ² / R_R² ) / l²        N·s/m
    F_c,act(γ) = ( T_cS |1 − γ| / R_S + T_cR |γ| / R_R ) / l          N, opposing ẋ

A locked drive train (SDA modes) is γ = 0 (ring locked, sun drives) or γ = 1 (sun
locked, ring drives). γ outside [0, 1] means one motor turns against the output; the
forms stay valid (hence the absolute values) but the bench never runs there.
"""

from __future__ import annotations

from dataclasses import dataclass

from .params import ActuatorParams


@dataclass(frozen=True)
class TipFriction:
    """Friction seen at the contact point: viscous ``damping_n_s_per_m`` on the tip speed
    and a Coulomb force ``coulomb_n`` opposing the tip's motion (both ≥ 0)."""

    damping_n_s_per_m: float
    coulomb_n: float


def _check_length(link_length_m: float) -> None:
    if not link_length_m > 0:
        raise ValueError(f"link length: must be > 0, got {link_length_m}")


def tip_damping_n_s_per_m(act: ActuatorParams, link_length_m: float, gamma: float) -> float:
    """c_act(γ): the motors' viscous friction as a damper on the tip speed, N·s/m."""
    _check_length(link_length_m)
    rs, rr = act.sun.r, act.ring.r
    per_rad = act.sun.viscous_nms * (1.0 - gamma) ** 2 / rs**2 + act.ring.viscous_nms * gamma**2 / rr**2
    return per_rad / link_length_m**2


def tip_coulomb_n(act: ActuatorParams, link_length_m: float, gamma: float) -> float:
    """F_c,act(γ): the motors' Coulomb friction as a force at the tip, N (magnitude)."""
    _check_length(link_length_m)
    rs, rr = act.sun.r, act.ring.r
    torque = act.sun.coulomb_nm * abs(1.0 - gamma) / rs + act.ring.coulomb_nm * abs(gamma) / rr
    return torque / link_length_m


def tip_friction(act: ActuatorParams, link_length_m: float, gamma: float) -> TipFriction:
    """Both terms of the actuator's friction at the tip for internal speed ratio γ."""
    return TipFriction(
        tip_damping_n_s_per_m(act, link_length_m, gamma),
        tip_coulomb_n(act, link_length_m, gamma),
    )


def single_drive_tip_friction(
    viscous_nms: float, coulomb_nm: float, gear_ratio: float, link_length_m: float
) -> TipFriction:
    """A plain single-drive actuator: one motor through gear ratio N (motor turns per
    output turn), c = v N² / l², F_c = T_c N / l."""
    _check_length(link_length_m)
    return TipFriction(viscous_nms * gear_ratio**2 / link_length_m**2, coulomb_nm * gear_ratio / link_length_m)
