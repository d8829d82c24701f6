"""The physics of the study (MODEL.md), pure: no I/O, no imports from the rest of the project."""

from .params import (
    STANDARD_GRAVITY_M_S2,
    ActuatorParams,
    LinkParams,
    Mode,
    MotorParams,
    PaddingParams,
    TargetParams,
)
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
from .friction import TipFriction, tip_friction
from .collision import CollisionResult, closed_form_collision, simulate_collision
from .sweep import SweepResult, closed_form_sweep, sweep_collisions
from .scenario import CollisionCase, bench_case, falling_mass_case, run_case, single_drive_case

__all__ = [
    "STANDARD_GRAVITY_M_S2",
    "ActuatorParams",
    "LinkParams",
    "Mode",
    "MotorParams",
    "PaddingParams",
    "TargetParams",
    "effective_mass_kg",
    "gamma_of",
    "gamma_opt",
    "mass_matrix",
    "motor_speeds_rad_s",
    "output_inertia_kgm2",
    "reflected_inertia_kgm2",
    "sda_reflected_inertia_kgm2",
    "TipFriction",
    "tip_friction",
    "CollisionResult",
    "closed_form_collision",
    "simulate_collision",
    "SweepResult",
    "closed_form_sweep",
    "sweep_collisions",
    "CollisionCase",
    "bench_case",
    "falling_mass_case",
    "run_case",
    "single_drive_case",
]
