"""Plain parameter records of the physics (MODEL.md §3), SI units.

These are frozen dataclasses so that `dmadrive.model` needs nothing from the rest of the
project; `dmadrive.config` builds them from the validated configuration.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum


class Mode(str, Enum):
    """Actuation mode of the DMA.

    ``DMA``: both motors free, internal speed ratio γ. ``SDA_SUN``: ring drive train
    locked, the sun motor drives (γ = 0). ``SDA_RING``: sun locked, the ring drives (γ = 1).
    """

    DMA = "dma"
    SDA_SUN = "sda-sun"
    SDA_RING = "sda-ring"


@dataclass(frozen=True)
class MotorParams:
    """One motor and its drive train up to the differential.

    ``inertia_kgm2`` is motor rotor plus gear as seen at the motor shaft; ``reduction`` is
    N (motor turns per output turn through this path), R = 1/N. Friction acts at the motor
    shaft: ``coulomb_nm`` (N·m, opposing motion) and ``viscous_nms`` (N·m·s/rad).
    """

    inertia_kgm2: float
    reduction: float
    coulomb_nm: float
    viscous_nms: float

    @property
    def r(self) -> float:
        """Inverse reduction R = 1/N (output rad per motor rad)."""
        return 1.0 / self.reduction


@dataclass(frozen=True)
class ActuatorParams:
    """The DMA: sun and ring motors meeting in a planetary differential.

    Output (link) speed θ̇_L = R_S θ̇_S + R_R θ̇_R (MODEL.md eq. 1).
    ``carrier_inertia_kgm2`` is J_C, at the output.
    """

    sun: MotorParams = field(default_factory=lambda: MotorParams(1.85e-5, 297.0, 0.019, 7.5e-5))
    ring: MotorParams = field(default_factory=lambda: MotorParams(9.5e-6, 688.0, 0.0058, 2.0e-5))
    carrier_inertia_kgm2: float = 0.0


@dataclass(frozen=True)
class LinkParams:
    """The rigid output link. ``length_m`` is l, the distance from the joint to the
    contact point; ``inertia_kgm2`` is J_L about the joint; ``payload_kg`` is M_pl at the tip."""

    length_m: float = 0.34
    inertia_kgm2: float = 0.087
    payload_kg: float = 0.0


@dataclass(frozen=True)
class TargetParams:
    """The PRMS impact target (MODEL.md §2): plate mass m_h on spring k_h, behind a soft
    layer k_d, c_d. Stiffness in N/m, damping in N·s/m, mass in kg."""

    k_h: float = 10_000.0
    m_h: float = 0.46
    k_d: float = 330_000.0
    c_d: float = 34.0


@dataclass(frozen=True)
class PaddingParams:
    """Soft padding on the robot, in series with the target's soft layer.
    ``c_r`` None means the padding adds no damping of its own (c = c_d)."""

    k_r: float
    c_r: float | None = None


STANDARD_GRAVITY_M_S2 = 9.80665
