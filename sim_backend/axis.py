"""A single motor shaft: a free inertia with Coulomb and viscous friction (no link, no gear).

The stand-in plant behind one :class:`~sim_backend.controller.SimController` for tests of
the CAN side; the coupled DMA plant of the simulated bench implements the same
:class:`~sim_backend.controller.MotorAxis` interface. The current loop is ideal: the
measured current is the setpoint, and the motor torque is ``k_t · i`` from the moment it is
commanded. Units: rad, rad/s, A, N·m at the motor shaft; positive = positive motor direction.
"""

from __future__ import annotations

from dataclasses import dataclass

from dmadrive.errors import UserError
from dmadrive.model.params import MotorParams


@dataclass
class FreeAxis:
    """J·dω/dt = k_t·i + τ_load − c·ω − F_c·sign(ω), sticking at ω = 0 while |k_t·i + τ_load| ≤ F_c."""

    inertia_kgm2: float
    coulomb_nm: float = 0.0
    viscous_nms: float = 0.0
    torque_constant_nm_per_a: float = 0.0302
    position_rad: float = 0.0
    velocity_rad_s: float = 0.0
    current_a: float = 0.0
    #: external torque on the shaft, N·m (e.g. a test pushing the motor)
    load_torque_nm: float = 0.0
    t_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("inertia_kgm2", "torque_constant_nm_per_a"):
            if not getattr(self, name) > 0:
                raise UserError(f"{name}: must be > 0, got {getattr(self, name)!r}")
        for name in ("coulomb_nm", "viscous_nms"):
            if not getattr(self, name) >= 0:
                raise UserError(f"{name}: must be >= 0, got {getattr(self, name)!r}")

    @classmethod
    def from_motor(cls, motor: MotorParams, torque_constant_nm_per_a: float = 0.0302) -> FreeAxis:
        """The motor of ``motor`` alone on its shaft (its reduction plays no part here)."""
        return cls(motor.inertia_kgm2, motor.coulomb_nm, motor.viscous_nms, torque_constant_nm_per_a)

    # -- MotorAxis -------------------------------------------------------------------
    def measure(self) -> tuple[float, float, float]:
        return self.position_rad, self.velocity_rad_s, self.current_a

    def command_current(self, current_a: float) -> None:
        self.current_a = current_a

    # -- plant -----------------------------------------------------------------------
    @property
    def motor_torque_nm(self) -> float:
        return self.torque_constant_nm_per_a * self.current_a

    def step(self, dt_s: float, substeps: int = 1) -> None:
        """Advance by ``dt_s`` seconds in ``substeps`` backward-Euler steps.

        Friction is implicit: viscous damping cannot overshoot, and Coulomb friction stops
        the shaft exactly when it can (the set-valued law at ω = 0), so there is no
        chattering around zero speed at any step size.
        """
        if dt_s < 0:
            raise ValueError(f"dt_s must be >= 0, got {dt_s!r}")
        if dt_s == 0:
            return
        h = dt_s / substeps
        j, c, fc = self.inertia_kgm2, self.viscous_nms, self.coulomb_nm
        drive = self.motor_torque_nm + self.load_torque_nm
        v, x = self.velocity_rad_s, self.position_rad
        for _ in range(substeps):
            momentum = j * v + h * drive
            if abs(momentum) <= fc * h:
                v = 0.0
            else:
                friction = fc if momentum > 0 else -fc
                v = (momentum - h * friction) / (j + c * h)
            x += h * v
        self.velocity_rad_s, self.position_rad = v, x
        self.t_s += dt_s
