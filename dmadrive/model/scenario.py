"""The one-degree-of-freedom robot for a collision: a falling mass, or the bench's link
driven by the DMA in a mode (MODEL.md §1).

A :class:`CollisionCase` is what the collision models need of the robot: its effective
mass at the contact point m_r, the actuator friction reduced to the tip (damping c_act
and Coulomb force F_c,act) and whether gravity acts along the contact normal.

For the bench modes this is the 1-DOF reduction of MODEL.md §1: m_r from the mode's
reflected inertia (J_out for DMA, independent of γ), c_act(γ) and F_c,act(γ) for a fixed
internal ratio γ. A passive DMA collision lets γ drift (the contact torque reaches each
motor through M⁻¹); the reduction holds γ at its initial value.
"""

from __future__ import annotations

from dataclasses import dataclass

from .collision import CollisionResult, closed_form_collision, simulate_collision
from .friction import TipFriction, single_drive_tip_friction, tip_friction
from .inertia import effective_mass_kg, gamma_opt, reflected_inertia_kgm2, sda_reflected_inertia_kgm2
from .params import STANDARD_GRAVITY_M_S2, ActuatorParams, LinkParams, Mode, PaddingParams, TargetParams

MODELS = ("closed-form", "simulation")


@dataclass(frozen=True)
class CollisionCase:
    """The robot at the contact point.

    ``robot_mass_kg`` m_r (kg); ``damping_n_s_per_m`` c_act (N·s/m) and ``coulomb_n``
    F_c,act (N) the actuator's friction at the tip; ``gravity`` whether g acts along the
    contact normal, on the whole m_r (``weight_n`` None: a falling mass) or as the force
    ``weight_n`` (N: on the bench link only the payload's weight M_pl g, MODEL.md eq. 2);
    ``mode`` "mass", a :class:`Mode` value or "sda"; ``gamma`` the internal speed ratio
    (None when it does not apply).
    """

    robot_mass_kg: float
    damping_n_s_per_m: float = 0.0
    coulomb_n: float = 0.0
    gravity: bool = False
    weight_n: float | None = None
    mode: str = "mass"
    gamma: float | None = None


def _check_positive(name: str, value: float) -> None:
    if not value > 0:
        raise ValueError(f"{name}: must be > 0, got {value}")


def check_gamma(gamma: float) -> None:
    if not 0.0 <= gamma <= 1.0:
        raise ValueError(f"gamma: must be within [0, 1], got {gamma}")


def falling_mass_case(mass_kg: float, *, gravity: bool = True) -> CollisionCase:
    """A free mass of ``mass_kg`` (its effective mass), falling onto the target by default."""
    _check_positive("mass", mass_kg)
    return CollisionCase(robot_mass_kg=mass_kg, gravity=gravity, mode="mass")


def mode_gamma(act: ActuatorParams, mode: Mode | str, gamma: float | None = None) -> float:
    """γ of a mode: the given one (or γ_opt) for DMA, 0 for SDA-sun, 1 for SDA-ring."""
    mode = Mode(mode)
    if mode is Mode.DMA:
        g = gamma_opt(act) if gamma is None else gamma
        check_gamma(g)
        return g
    if gamma is not None:
        raise ValueError(f"gamma: applies to mode dma only (mode {mode.value} fixes it)")
    return 0.0 if mode is Mode.SDA_SUN else 1.0


def bench_case(
    act: ActuatorParams,
    link: LinkParams,
    mode: Mode | str,
    *,
    gamma: float | None = None,
    friction: bool = True,
    gravity: bool = False,
) -> CollisionCase:
    """The bench's link on the DMA in ``mode``: m_r = M_pl + (J_L + J_C + J_ref)/l², and the
    drive trains' friction at the tip for γ (``friction`` False: none). With ``gravity``
    the payload's weight M_pl g pushes along the contact (the link's inertia has none)."""
    _check_positive("link length", link.length_m)
    mode = Mode(mode)
    g = mode_gamma(act, mode, gamma)
    j_ref = reflected_inertia_kgm2(act, mode) + act.carrier_inertia_kgm2
    tip = tip_friction(act, link.length_m, g) if friction else TipFriction(0.0, 0.0)
    return CollisionCase(
        robot_mass_kg=effective_mass_kg(link, j_ref),
        damping_n_s_per_m=tip.damping_n_s_per_m,
        coulomb_n=tip.coulomb_n,
        gravity=gravity,
        weight_n=_payload_weight(link, gravity),
        mode=mode.value,
        gamma=g,
    )


def _payload_weight(link: LinkParams, gravity: bool) -> float | None:
    return link.payload_kg * STANDARD_GRAVITY_M_S2 if gravity else None


def single_drive_case(
    link: LinkParams,
    motor_inertia_kgm2: float,
    gear_ratio: float,
    *,
    viscous_nms: float = 0.0,
    coulomb_nm: float = 0.0,
    gravity: bool = False,
) -> CollisionCase:
    """A plain single-drive actuator on the same link: one motor of ``motor_inertia_kgm2``
    through gear ratio N, J_ref = N² J, with its friction (none unless given)."""
    _check_positive("link length", link.length_m)
    _check_positive("motor inertia", motor_inertia_kgm2)
    _check_positive("gear ratio", gear_ratio)
    if viscous_nms < 0 or coulomb_nm < 0:
        raise ValueError(f"motor friction: must be >= 0, got viscous {viscous_nms}, Coulomb {coulomb_nm}")
    tip = single_drive_tip_friction(viscous_nms, coulomb_nm, gear_ratio, link.length_m)
    return CollisionCase(
        robot_mass_kg=effective_mass_kg(link, sda_reflected_inertia_kgm2(motor_inertia_kgm2, gear_ratio)),
        damping_n_s_per_m=tip.damping_n_s_per_m,
        coulomb_n=tip.coulomb_n,
        gravity=gravity,
        weight_n=_payload_weight(link, gravity),
        mode="sda",
    )


def run_case(
    case: CollisionCase,
    target: TargetParams,
    speed_m_s: float,
    *,
    model: str = "simulation",
    padding: PaddingParams | None = None,
    duration_s: float | None = None,
) -> CollisionResult:
    """One collision of ``case`` at ``speed_m_s`` with the closed form or the simulation."""
    if model == "closed-form":
        return closed_form_collision(
            case.robot_mass_kg,
            target,
            speed_m_s,
            gravity=case.gravity,
            c_extra_n_s_per_m=case.damping_n_s_per_m,
            coulomb_n=case.coulomb_n,
            padding=padding,
            weight_n=case.weight_n,
        )
    if model == "simulation":
        return simulate_collision(
            case.robot_mass_kg,
            target,
            speed_m_s,
            gravity=case.gravity,
            c_act_n_s_per_m=case.damping_n_s_per_m,
            coulomb_n=case.coulomb_n,
            padding=padding,
            duration_s=duration_s,
            weight_n=case.weight_n,
        )
    raise ValueError(f"model: must be one of {', '.join(MODELS)}, got {model!r}")
