"""The host's torque, current and velocity limits, in one place.

:class:`MotorLimits` holds one motor's limits (also written to its controller at start);
:func:`torque_limits_nm` gives the torque each motor may get from a config, so that the
control code (``control.py``) and the actuator clip against the same figure;
:func:`clamp_torque_nm` and :func:`limit_torques` are the limit step itself.

Safety rule: a torque that is not a finite number (NaN from a lost measurement, ±inf from
a division by a vanishing term) is applied as **zero**, never as a limit: ``min(L, max(-L,
nan))`` is −L in Python, full reverse torque. Every path from a NaN leads to zero torque.

Sign convention: torques are N·m at the motor shafts, positive as the controllers apply
them; limits are magnitudes (> 0) and apply symmetrically.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from .events import CycleEvent, LimitClipped, MotorFeedback, VelocityLimitExceeded

if TYPE_CHECKING:
    from .config import Config, MotorConfig

_INF = math.inf
_NINF = -math.inf

__all__ = [
    "ActuatorLimits",
    "MotorLimits",
    "clamp_torque_nm",
    "clip_torque_nm",
    "limit_torques",
    "torque_limits_nm",
]


@dataclass(frozen=True, slots=True)
class MotorLimits:
    """One motor's limits and the parameters written to its controller at start.

    ``torque_nm`` is the host's torque limit, N·m; the torque actually allowed is also
    capped by ``current_a · torque_constant_nm_per_a`` (see :attr:`max_torque_nm`).
    ``velocity_rad_s``: above it (measured at the motor) both motors get zero torque.
    """

    torque_nm: float
    current_a: float
    velocity_rad_s: float
    torque_constant_nm_per_a: float
    #: The torque this motor may get, N·m: the torque limit or what the current limit gives
    #: through the torque constant, whichever is lower. Computed once from the fields above
    #: (not an argument, not compared, not shown): the limit step reads it every cycle.
    max_torque_nm: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in ("torque_nm", "current_a", "velocity_rad_s", "torque_constant_nm_per_a"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name}: must be a finite number > 0, got {v!r}")
        object.__setattr__(self, "max_torque_nm", min(self.torque_nm, self.current_a * self.torque_constant_nm_per_a))

    @classmethod
    def from_config(cls, m: MotorConfig) -> MotorLimits:
        return cls(m.torque_limit_nm, m.current_limit_a, m.velocity_limit_rad_s, m.torque_constant_nm_per_a)


@dataclass(frozen=True, slots=True)
class ActuatorLimits:
    """Both motors' limits."""

    sun: MotorLimits
    ring: MotorLimits

    @classmethod
    def from_config(cls, cfg: Config) -> ActuatorLimits:
        return cls(MotorLimits.from_config(cfg.actuator.sun), MotorLimits.from_config(cfg.actuator.ring))


def torque_limits_nm(cfg: Config) -> tuple[float, float]:
    """(sun, ring) torque the host may command, N·m (:attr:`MotorLimits.max_torque_nm`).

    The one definition of the limit: ``control.py`` can import it instead of computing it
    a second time."""
    lim = ActuatorLimits.from_config(cfg)
    return lim.sun.max_torque_nm, lim.ring.max_torque_nm


def clamp_torque_nm(value: float, limit_nm: float) -> float:
    """``value`` limited to ±``limit_nm``; a non-finite value (NaN, ±inf) gives 0.0.

    For code that clips without reporting (the control law); the actuator's limit step is
    :func:`clip_torque_nm`, which reports what it changed."""
    if not math.isfinite(value):
        return 0.0
    if value > limit_nm:
        return limit_nm
    if value < -limit_nm:
        return -limit_nm
    return float(value)


def clip_torque_nm(signal: str, value: float, limit_nm: float, events: list[CycleEvent]) -> float:
    """:func:`clamp_torque_nm`, appending a :class:`LimitClipped` to ``events`` when the
    value changed (``signal`` names it, e.g. ``"tau_sun_nm"``)."""
    # clamp_torque_nm inlined: this runs twice per cycle
    if value != value or value in (_INF, _NINF):
        applied = 0.0
    elif value > limit_nm:
        applied = limit_nm
    elif value < -limit_nm:
        applied = -limit_nm
    else:
        return float(value)
    events.append(LimitClipped(signal, value, applied))
    return applied


def limit_torques(
    tau_sun_nm: float,
    tau_ring_nm: float,
    limits: ActuatorLimits,
    feedback: Sequence[tuple[str, MotorFeedback | None, MotorLimits]],
    events: list[CycleEvent],
) -> tuple[tuple[float, float], bool]:
    """The limit step of one COMMAND: both torques clipped (non-finite → 0), then both
    zeroed if a motor's last measured speed is above its limit (they drive one output, so
    one over-speed motor stops the drive of both).

    ``feedback``: ``(role, last feedback or None, that motor's limits)`` per motor. Returns
    the torques to send and whether the velocity limit zeroed them; every change is an
    event in ``events``."""
    tau_sun = clip_torque_nm("tau_sun_nm", tau_sun_nm, limits.sun.max_torque_nm, events)
    tau_ring = clip_torque_nm("tau_ring_nm", tau_ring_nm, limits.ring.max_torque_nm, events)
    over = False
    for role, fb, ml in feedback:
        if fb is not None and not abs(fb.velocity_rad_s) <= ml.velocity_rad_s:
            # ``not <=``: a NaN velocity is not a speed under the limit either
            events.append(VelocityLimitExceeded(fb.node_id, role, fb.velocity_rad_s, ml.velocity_rad_s))
            over = True
    if over:
        if tau_sun != 0.0:
            events.append(LimitClipped("tau_sun_nm", tau_sun, 0.0))
        if tau_ring != 0.0:
            events.append(LimitClipped("tau_ring_nm", tau_ring, 0.0))
        tau_sun = tau_ring = 0.0
    return (tau_sun, tau_ring), over
