"""The physics of the study (MODEL.md), pure: no I/O, no imports from the rest of the project."""

from .collision import CollisionResult, closed_form_collision, simulate_collision
from .friction import TipFriction, tip_friction
from .inertia import (
    effective_mass_kg,
    gamma_of,
    gamma_opt,
    mass_matrix,
    motor_speeds_rad_s,
    output_inertia_kgm2,
    reflected_inertia_kgm2,
    sda_reflected_inertia_kgm2,
)
from .params import (
    STANDARD_GRAVITY_M_S2,
    ActuatorParams,
    LinkParams,
    Mode,
    MotorParams,
    PaddingParams,
    TargetParams,
)
from .scenario import CollisionCase, bench_case, falling_mass_case, run_case, single_drive_case
from .sweep import SweepResult, closed_form_sweep, sweep_collisions

__all__ = [
    "STANDARD_GRAVITY_M_S2",
    "ActuatorParams",
    "CollisionCase",
    "CollisionResult",
    "LinkParams",
    "Mode",
    "MotorParams",
    "PaddingParams",
    "SweepResult",
    "TargetParams",
    "TipFriction",
    "bench_case",
    "closed_form_collision",
    "closed_form_sweep",
    "effective_mass_kg",
    "falling_mass_case",
    "gamma_of",
    "gamma_opt",
    "mass_matrix",
    "motor_speeds_rad_s",
    "output_inertia_kgm2",
    "reflected_inertia_kgm2",
    "run_case",
    "sda_reflected_inertia_kgm2",
    "simulate_collision",
    "single_drive_case",
    "sweep_collisions",
    "tip_friction",
]
